//! The tracking filter's frozen bits: a fixed 120-step input stream (`fixtures/track/stream.bin`)
//! and the filter's output words after every step (`fixtures/track/expected.bin`), so that every
//! build (debug, release, `target-cpu=native`, the Cortex-M7 firmware) is held to the same bits.
//!
//! Provenance (a frozen tier, like tier 2): the stream is the deterministic generator below; the
//! expected words were written by this test with `TMF_BLESS_TRACK=1` from the crate itself on
//! x86-64 (`fixtures/track/README.md`). The filter's correctness is tested elsewhere
//! (`tests/track_filter.rs`); this file only pins its arithmetic.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use tmf_nostd::track::{Health, PoseMeasurement, TrackConfig, TrackEstimate, TrackInput, Tracker, Verdict};

const STEPS: usize = 120;
/// Bytes per input record: timestamp u64, flags u32 (bit 0 pose, bit 1 range, bit 2 range-sized),
/// symmetry u32, rotation 4 × f32, translation 3 × f32, tie-break 4 × f32, range f32.
const RECORD: usize = 64;
/// Words per step's output (`words`).
const WORDS: usize = tmf_nostd::track::ESTIMATE_WORDS;

/// A hold at ~9 m turning at 0.3°/s, with a range dropout, frames without a pose, one short
/// return, one wrong-symmetry pose and one gross pose outlier; deterministic, no RNG.
fn stream() -> Vec<TrackInput> {
    (0..STEPS as u64)
        .map(|k| {
            let t = k as f32;
            let wobble = (0.37 * t).sin();
            let a = 0.005 * t + 0.01 * wobble;
            let mut rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a) * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.4);
            let mut symmetry = 0;
            if k == 70 {
                rotation *= UnitQuaternion::from_axis_angle(&Vector3::z_axis(), core::f32::consts::FRAC_PI_2);
                symmetry = 3;
            }
            let mut translation_m = Vector3::new(0.1 + 0.002 * t, -0.05 + 0.01 * wobble, 9.0 - 0.004 * t);
            if k == 90 {
                translation_m.x += 2.0;
            }
            let pose = (!(40..46).contains(&k)).then_some(PoseMeasurement {
                rotation,
                translation_m,
                tie_break: [0.8, 0.1 * wobble, -0.3, 0.0],
                symmetry,
                range_sized: k % 3 != 0,
                rms_px: 0.0,
            });
            let range = if (20..30).contains(&k) { None } else if k == 55 { Some(5.0) } else { Some(8.98 - 0.004 * t + 0.02 * wobble) };
            TrackInput { timestamp_us: 1_000 + k * 1_000_000, pose, range_m: range }
        })
        .collect()
}

fn encode(inputs: &[TrackInput]) -> Vec<u8> {
    let mut out = Vec::with_capacity(inputs.len() * RECORD);
    for i in inputs {
        let p = i.pose.unwrap_or(PoseMeasurement::untied(UnitQuaternion::identity(), Vector3::zeros(), false));
        let flags = u32::from(i.pose.is_some()) | u32::from(i.range_m.is_some()) << 1 | u32::from(p.range_sized) << 2;
        out.extend(i.timestamp_us.to_le_bytes());
        out.extend(flags.to_le_bytes());
        out.extend(u32::from(p.symmetry).to_le_bytes());
        let q = p.rotation.into_inner();
        for v in [q.w, q.i, q.j, q.k].into_iter().chain(p.translation_m.iter().copied()).chain(p.tie_break).chain([i.range_m.unwrap_or(0.0)]) {
            out.extend(v.to_le_bytes());
        }
    }
    out
}

fn decode(bytes: &[u8]) -> Vec<TrackInput> {
    bytes
        .chunks_exact(RECORD)
        .map(|r| {
            let u32_at = |o: usize| u32::from_le_bytes(r[o..o + 4].try_into().unwrap());
            let f = |i: usize| f32::from_bits(u32_at(16 + 4 * i));
            let flags = u32_at(8);
            let pose = (flags & 1 != 0).then(|| PoseMeasurement {
                rotation: UnitQuaternion::new_unchecked(Quaternion::new(f(0), f(1), f(2), f(3))),
                translation_m: Vector3::new(f(4), f(5), f(6)),
                tie_break: [f(7), f(8), f(9), f(10)],
                symmetry: u32_at(12) as u8,
                range_sized: flags & 4 != 0,
                rms_px: 0.0,
            });
            TrackInput { timestamp_us: u64::from_le_bytes(r[0..8].try_into().unwrap()), pose, range_m: (flags & 2 != 0).then(|| f(11)) }
        })
        .collect()
}

#[test]
fn the_filter_reproduces_its_frozen_bits() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/track");
    let inputs = stream();
    let run = |inputs: &[TrackInput]| -> Vec<u8> {
        let mut tr = Tracker::new(TrackConfig::DEFAULT).unwrap();
        inputs.iter().flat_map(|i| tr.step(i).unwrap().words()).flat_map(u32::to_le_bytes).collect()
    };
    if std::env::var_os("TMF_BLESS_TRACK").is_some() {
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("stream.bin"), encode(&inputs)).unwrap();
        std::fs::write(dir.join("expected.bin"), run(&inputs)).unwrap();
        return;
    }
    let committed = std::fs::read(dir.join("stream.bin")).unwrap();
    assert_eq!(committed, encode(&inputs), "stream.bin is not the generator's stream");
    let decoded = decode(&committed);
    assert_eq!(decoded.len(), STEPS);
    let got = run(&decoded);
    let want = std::fs::read(dir.join("expected.bin")).unwrap();
    assert_eq!(want.len(), STEPS * WORDS * 4);
    for (k, (g, w)) in got.chunks(WORDS * 4).zip(want.chunks(WORDS * 4)).enumerate() {
        assert_eq!(g, w, "step {k}: output bits differ from fixtures/track/expected.bin");
    }
    // The stream exercises what it claims to.
    let mut tr = Tracker::new(TrackConfig::DEFAULT).unwrap();
    let outs: Vec<TrackEstimate> = decoded.iter().map(|i| tr.step(i).unwrap()).collect();
    assert!(outs[40..46].iter().all(|e| e.pose == Verdict::Absent));
    assert!(matches!(outs[55].range, Verdict::Gated(_)), "the short return is gated");
    assert!(matches!(outs[90].pose, Verdict::Gated(_)), "the gross pose outlier is gated");
    assert!(outs.iter().skip(1).all(|e| matches!(e.health, Health::Tracking | Health::Coasting)));
}
