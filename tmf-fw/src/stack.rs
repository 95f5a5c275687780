//! Peak stack by stack painting: cortex-m-rt's `paint-stack` feature fills the stack region
//! (`_stack_end` .. `_stack_start`) with 0xCCCCCCCC at reset; the deepest word no longer
//! holding the paint marks the peak. (A word that happens to be written with 0xCCCCCCCC would
//! hide at most the words below it that were also untouched — the usual, accepted caveat.)

use core::ptr::{addr_of, read_volatile, write_volatile};

const PAINT: u32 = 0xCCCC_CCCC;

extern "C" {
    static _stack_start: u32;
    static _stack_end: u32;
}

/// `(top, bottom)` of the stack region; taking a linker symbol's address needs no `unsafe`.
fn bounds() -> (usize, usize) {
    (addr_of!(_stack_start) as usize, addr_of!(_stack_end) as usize)
}

/// Bytes reserved for the stack (top of DTCM down to the end of the statics).
pub fn reserved() -> usize {
    let (top, bottom) = bounds();
    top.saturating_sub(bottom)
}

/// Paint the unused part of the stack again (below the caller's frames), so that a later
/// [`peak`] measures only what runs after this call.
#[inline(never)]
pub fn repaint() {
    let (_, bottom) = bounds();
    // Stay 64 bytes below this function's own stack pointer: the loop below makes no calls
    // and keeps its state in registers, so nothing live is ever below that.
    let limit = (cortex_m::register::msp::read() as usize).saturating_sub(64) & !3;
    let mut p = bottom;
    while p < limit {
        // SAFETY: `p` is word-aligned, inside the stack region and below every live frame.
        unsafe { write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// Peak stack use since reset (or since the last [`repaint`]), in bytes.
pub fn peak() -> usize {
    let (top, bottom) = bounds();
    let mut p = bottom;
    while p < top {
        // SAFETY: `p` is a word-aligned address inside the stack region, below the live stack
        // (which is never reached before a non-paint word is found).
        if unsafe { read_volatile(p as *const u32) } != PAINT {
            break;
        }
        p += 4;
    }
    top.saturating_sub(p)
}
