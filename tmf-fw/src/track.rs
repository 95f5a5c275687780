//! The tracking filter on the target: the frozen 120-step stream of `fixtures/track` through
//! `tmf_nostd::track::Tracker`, each step's output words against the host's, and the instructions
//! of one step. The record layout and the word order are those of `tests/track_conformance.rs`
//! (`fixtures/track/README.md`); the words are `TrackEstimate::words`.

use crate::counter;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use tmf_nostd::track::{PoseMeasurement, TrackConfig, TrackInput, Tracker};

const RECORD: usize = 64;
const WORDS: usize = tmf_nostd::track::ESTIMATE_WORDS;

#[link_section = ".tmf_fixtures"]
static STREAM: [u8; 7680] = *include_bytes!("../../fixtures/track/stream.bin");
#[link_section = ".tmf_fixtures"]
static EXPECTED: [u8; 13440] = *include_bytes!("../../fixtures/track/expected.bin");

/// Steps, steps whose output words match, and the instructions of the cheapest, dearest and mean step.
pub struct Outcome {
    pub steps: usize,
    pub bit_exact: usize,
    pub min: u64,
    pub max: u64,
    pub mean: u64,
}

fn u32_at(b: &[u8], o: usize) -> u32 {
    match b.get(o..o + 4) {
        Some(&[a, b, c, d]) => u32::from_le_bytes([a, b, c, d]),
        _ => 0,
    }
}

fn input(r: &[u8]) -> TrackInput {
    let f = |i: usize| f32::from_bits(u32_at(r, 16 + 4 * i));
    let flags = u32_at(r, 8);
    let pose = (flags & 1 != 0).then(|| PoseMeasurement {
        rotation: UnitQuaternion::new_unchecked(Quaternion::new(f(0), f(1), f(2), f(3))),
        translation_m: Vector3::new(f(4), f(5), f(6)),
        tie_break: [f(7), f(8), f(9), f(10)],
        symmetry: (u32_at(r, 12) & 3) as u8,
        range_sized: flags & 4 != 0,
        rms_px: 0.0,
    });
    let timestamp_us = u64::from(u32_at(r, 0)) | u64::from(u32_at(r, 4)) << 32;
    TrackInput { timestamp_us, pose, range_m: (flags & 2 != 0).then(|| f(11)) }
}

/// Run the stream; `None` if the filter's constants are refused (they never are: the defaults).
// Not inlined: its 12×12 temporaries stay out of `run`'s frame, so the inference stack figure is the
// network's own.
#[inline(never)]
pub fn run() -> Option<Outcome> {
    let mut tracker = Tracker::new(TrackConfig::DEFAULT).ok()?;
    let mut o = Outcome { steps: 0, bit_exact: 0, min: u64::MAX, max: 0, mean: 0 };
    let mut total = 0u64;
    for (rec, want) in STREAM.chunks_exact(RECORD).zip(EXPECTED.chunks_exact(WORDS * 4)) {
        let i = input(rec);
        let t0 = counter::ticks();
        let e = tracker.step(&i);
        let t1 = counter::ticks();
        let n = counter::instructions(t0, t1);
        let ok = e.ok().is_some_and(|e| e.words().iter().enumerate().all(|(k, w)| *w == u32_at(want, 4 * k)));
        o.steps += 1;
        o.bit_exact += usize::from(ok);
        (o.min, o.max) = (o.min.min(n), o.max.max(n));
        total += n;
    }
    o.mean = total / (o.steps.max(1) as u64);
    Some(o)
}
