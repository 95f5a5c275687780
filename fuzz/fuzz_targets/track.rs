//! Fuzz the tracking filter: arbitrary measurement streams through `tmf_nostd::track::Tracker`.
//!
//! Input: records of 41 bytes, one filter step each:
//! - bytes 0..4: the time step in µs (u32; 0 must be refused with nothing changed);
//! - byte 4: bit 0 a pose is present, bit 1 a range is present;
//! - bytes 5..21: the pose's attitude quaternion as 4 f32 bits (normalised when finite and
//!   non-zero, else passed raw: a non-unit quaternion must be set aside, not trusted);
//! - bytes 21..33: the body origin, 3 f32 bits;
//! - bytes 33..37: the range, f32 bits; bytes 37..41: one tie-break logit (the others 0) and,
//!   in its low bits, the symmetry index and whether the crop was range-sized.
//!
//! Properties checked: no panic; a refused step changes nothing; every step's output is finite
//! whenever the health is Tracking or Coasting; the covariance stays finite.
#![no_main]

use libfuzzer_sys::fuzz_target;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use tmf_nostd::track::{Health, PoseMeasurement, TrackConfig, TrackInput, Tracker};

fn f32_at(b: &[u8], i: usize) -> f32 {
    f32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}

fuzz_target!(|data: &[u8]| {
    let Ok(mut tracker) = Tracker::new(TrackConfig::DEFAULT) else { return };
    let mut now: u64 = 0;
    for rec in data.chunks_exact(41).take(256) {
        let dt = u64::from(u32::from_le_bytes([rec[0], rec[1], rec[2], rec[3]]));
        let q = Quaternion::new(f32_at(rec, 5), f32_at(rec, 9), f32_at(rec, 13), f32_at(rec, 17));
        let rotation = if q.norm().is_finite() && q.norm() > 0.0 { UnitQuaternion::from_quaternion(q) } else { UnitQuaternion::new_unchecked(q) };
        let logit = f32_at(rec, 37);
        let pose = (rec[4] & 1 != 0).then(|| PoseMeasurement {
            rotation,
            translation_m: Vector3::new(f32_at(rec, 21), f32_at(rec, 25), f32_at(rec, 29)),
            tie_break: [logit, 0.0, 0.0, 0.0],
            symmetry: rec[37] & 3,
            range_sized: rec[37] & 4 != 0,
            rms_px: f32::from(rec[38]) * 0.1,
        });
        let range_m = (rec[4] & 2 != 0).then(|| f32_at(rec, 33));
        let before = tracker.clone();
        let input = TrackInput { timestamp_us: now + dt, pose, range_m };
        match tracker.step(&input) {
            Err(_) => {
                assert_eq!(dt, 0, "only a non-increasing time is refused");
                assert_eq!(tracker, before, "a refused step changed the state");
            }
            Ok(e) => {
                now += dt;
                if matches!(e.health, Health::Tracking | Health::Coasting) {
                    let finite = e.rotation.coords.iter().chain(e.translation_m.iter()).chain(e.centroid_m.iter()).chain(e.angular_rate_rad_s.iter()).chain(e.velocity_m_s.iter()).chain(e.pointing.coords.iter()).all(|v| v.is_finite());
                    assert!(finite && e.attitude_sigma_rad.is_finite() && e.position_sigma_m.is_finite(), "a healthy output is not finite: {e:?}");
                    assert!(tracker.covariance().iter().all(|v| v.is_finite()));
                }
            }
        }
    }
});
