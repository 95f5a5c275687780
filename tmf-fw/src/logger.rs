//! A `defmt` global logger writing the encoded frames to the semihosting console.
//!
//! Why not the `defmt-semihosting` crate: its logger calls `panic!` on re-entrant use, and a
//! reachable panic fails the panic-never release link. This one has no panic
//! path: the firmware logs from thread mode only (no interrupt handler logs), so re-entry
//! cannot happen, and if it ever did the run ends with a failure exit instead.

use core::ptr::addr_of_mut;
use core::sync::atomic::{AtomicBool, Ordering};
use cortex_m_semihosting::{debug, hio};

#[defmt::global_logger]
struct Logger;

static TAKEN: AtomicBool = AtomicBool::new(false);

/// Encoded bytes on their way to the host. Semihosting calls are traps into the debugger
/// (here qemu), so bytes are gathered and written once per frame or per full buffer.
struct Out {
    stream: Option<hio::HostStream>,
    opened: bool,
    buf: [u8; 256],
    len: usize,
}

impl Out {
    fn push(&mut self, bytes: &[u8]) {
        for &b in bytes {
            if self.len >= self.buf.len() {
                self.flush();
            }
            if let Some(slot) = self.buf.get_mut(self.len) {
                *slot = b;
                self.len += 1;
            }
        }
    }

    fn flush(&mut self) {
        if !self.opened {
            self.opened = true;
            self.stream = hio::hstdout().ok();
        }
        if let (Some(stream), Some(chunk)) = (self.stream.as_mut(), self.buf.get(..self.len)) {
            // A failed host write cannot be reported anywhere else; the host side notices
            // the missing summary line and fails the run.
            let _ = stream.write_all(chunk);
        }
        self.len = 0;
    }
}

struct Sink {
    encoder: defmt::Encoder,
    out: Out,
}

static mut SINK: Sink = Sink {
    encoder: defmt::Encoder::new(),
    out: Out { stream: None, opened: false, buf: [0; 256], len: 0 },
};

/// The logger state. Only called between `acquire` and `release`, which `TAKEN` makes
/// exclusive, and only from thread mode, so exactly one `&mut` exists at a time.
fn sink() -> &'static mut Sink {
    // SAFETY: see above.
    unsafe { &mut *addr_of_mut!(SINK) }
}

// SAFETY: `acquire`/`release` bracket every use of the encoder, and re-entry is refused.
unsafe impl defmt::Logger for Logger {
    fn acquire() {
        if TAKEN.swap(true, Ordering::Acquire) {
            // Re-entrant logging (from an exception during a log call): not supported.
            debug::exit(debug::EXIT_FAILURE);
        }
        let Sink { encoder, out } = sink();
        encoder.start_frame(|b| out.push(b));
    }

    unsafe fn flush() {
        sink().out.flush();
    }

    unsafe fn release() {
        let Sink { encoder, out } = sink();
        encoder.end_frame(|b| out.push(b));
        out.flush();
        TAKEN.store(false, Ordering::Release);
    }

    unsafe fn write(bytes: &[u8]) {
        let Sink { encoder, out } = sink();
        encoder.write(bytes, |b| out.push(b));
    }
}
