//! Instruction counting under `qemu -icount`.
//!
//! With `-icount shift=0` qemu advances its virtual clock by exactly 1 ns per guest
//! instruction, and every device clocked from it follows. The mps2-an500's CMSDK APB timer 0
//! (0x4000_0000) runs from the 25 MHz SYSCLK, so one timer tick is 40 ns = 40 instructions.
//! (SysTick would do as well but is 24 bits wide and wraps every 0.67 s of virtual time; the
//! Cortex-M7's DWT cycle counter is not modelled by qemu; semihosting SYS_ELAPSED reads the
//! host's wall clock, not the virtual one.) [`calibrate`] checks the factor on a loop of a
//! known instruction count, so a run without `-icount` is detected rather than misreported.

use core::ptr::{read_volatile, write_volatile};

const TIMER0: usize = 0x4000_0000;
const CTRL: *mut u32 = TIMER0 as *mut u32;
const VALUE: *mut u32 = (TIMER0 + 0x04) as *mut u32;
const RELOAD: *mut u32 = (TIMER0 + 0x08) as *mut u32;

/// Instructions per timer tick under `-icount shift=0` (1 ns per instruction, 25 MHz timer).
pub const INSTRUCTIONS_PER_TICK: u64 = 40;

/// Start timer 0 as a free-running 32-bit down-counter (wraps after 2^32 ticks ≈ 172 G
/// instructions, far beyond one run).
pub fn start() {
    // SAFETY: fixed MMIO registers of the mps2-an500's CMSDK APB timer 0; nothing else uses it.
    unsafe {
        write_volatile(CTRL, 0);
        write_volatile(RELOAD, u32::MAX);
        write_volatile(VALUE, u32::MAX);
        write_volatile(CTRL, 1); // enable, no interrupt, internal clock
    }
}

/// Ticks elapsed since [`start`].
#[inline(always)]
pub fn ticks() -> u32 {
    // SAFETY: read of a fixed MMIO register.
    u32::MAX - unsafe { read_volatile(VALUE) }
}

/// Instructions between two [`ticks`] readings.
pub fn instructions(t0: u32, t1: u32) -> u64 {
    u64::from(t1.wrapping_sub(t0)) * INSTRUCTIONS_PER_TICK
}

/// Iterations of the calibration loop (2 instructions each).
pub const CALIBRATION_ITERATIONS: u32 = 2_000_000;

/// Run a loop of exactly `2 × CALIBRATION_ITERATIONS` instructions; returns its measured count.
pub fn calibrate() -> u64 {
    let t0 = ticks();
    let mut n = CALIBRATION_ITERATIONS;
    // SAFETY: a register-only countdown loop (`subs` + `bne`: two instructions per iteration).
    unsafe {
        core::arch::asm!("2:", "subs {n}, {n}, #1", "bne 2b", n = inout(reg) n, options(nomem, nostack));
    }
    let _ = n;
    instructions(t0, ticks())
}
