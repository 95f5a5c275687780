//! The tracking filter through the C ABI: the same bits as the Rust `Tracker`, and every caller
//! error a named status that changes nothing.

use tmf_ffi::*;
use tmf_nostd::track::{PoseMeasurement, TrackConfig, TrackInput, Tracker};

fn zeroed() -> Box<tmf_tracker> {
    Box::new(tmf_tracker { _opaque: [0; 128] })
}

fn input(k: u64) -> tmf_track_input {
    let a = 0.004 * k as f32;
    tmf_track_input {
        timestamp_us: k * 1_000_000,
        pose_present: 1,
        rotation: [(a / 2.0).cos(), 0.0, 0.0, (a / 2.0).sin()],
        translation_m: [0.1 + 0.001 * k as f32, -0.05, 9.0 - 0.01 * k as f32],
        tie_break: [1.0, 0.0, -0.5, 0.0],
        symmetry: 0,
        range_sized: 1,
        range_present: u32::from(k % 7 != 3),
        range_m: 8.95 - 0.01 * k as f32,
        rms_px: if k % 5 == 2 { 6.0 } else { 1.0 },
    }
}

#[test]
fn steps_match_the_rust_filter_bit_for_bit() {
    let mut t = zeroed();
    let mut cfg = tmf_track_config { max_rejections: 0, ..unsafe { std::mem::zeroed() } };
    assert_eq!(unsafe { tmf_track_config_default(&mut cfg) }, tmf_status::TMF_OK);
    assert_eq!(cfg.correlation_frames, TrackConfig::DEFAULT.correlation_frames);
    assert_eq!(unsafe { tmf_tracker_init(&mut *t, &cfg) }, tmf_status::TMF_OK);
    let mut rust = Tracker::new(TrackConfig::DEFAULT).unwrap();
    let mut centroid = [0f32; 3];
    assert_eq!(unsafe { tmf_tracker_predicted_centroid(&*t, 0, centroid.as_mut_ptr()) }, tmf_status::TMF_ERR_NO_TRACK);
    for k in 0..60 {
        let i = input(k);
        let mut out = tmf_track_estimate::default();
        assert_eq!(unsafe { tmf_tracker_step(&mut *t, &i, &mut out) }, tmf_status::TMF_OK);
        let [w, x, y, z] = i.rotation;
        let r = rust
            .step(&TrackInput {
                timestamp_us: i.timestamp_us,
                pose: Some(PoseMeasurement {
                    rotation: nalgebra::UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(w, x, y, z)),
                    translation_m: i.translation_m.into(),
                    tie_break: i.tie_break,
                    symmetry: 0,
                    range_sized: true,
                    rms_px: i.rms_px,
                }),
                range_m: (i.range_present == 1).then_some(i.range_m),
            })
            .unwrap();
        assert_eq!(out.health, TMF_TRACK_TRACKING, "step {k}");
        assert_eq!(out.translation_m.map(f32::to_bits), [r.translation_m.x, r.translation_m.y, r.translation_m.z].map(f32::to_bits));
        assert_eq!(out.rotation.map(f32::to_bits), [r.rotation.w, r.rotation.i, r.rotation.j, r.rotation.k].map(f32::to_bits));
        assert_eq!(out.position_sigma_m.to_bits(), r.position_sigma_m.to_bits());
    }
    assert_eq!(unsafe { tmf_tracker_predicted_centroid(&*t, 60_000_000, centroid.as_mut_ptr()) }, tmf_status::TMF_OK);
    let c = rust.predicted_centroid(60_000_000).unwrap();
    assert_eq!(centroid.map(f32::to_bits), [c.x, c.y, c.z].map(f32::to_bits));
    assert_eq!(unsafe { tmf_tracker_reset(&mut *t) }, tmf_status::TMF_OK);
    assert_eq!(unsafe { tmf_tracker_predicted_centroid(&*t, 61_000_000, centroid.as_mut_ptr()) }, tmf_status::TMF_ERR_NO_TRACK);
}

#[test]
fn caller_errors_are_named_and_change_nothing() {
    use tmf_status::*;
    let mut out = tmf_track_estimate::default();
    // Never initialised.
    let mut t = zeroed();
    assert_eq!(unsafe { tmf_tracker_step(&mut *t, &input(0), &mut out) }, TMF_ERR_NOT_LOADED);
    assert_eq!(unsafe { tmf_tracker_reset(&mut *t) }, TMF_ERR_NOT_LOADED);
    // A bad configuration leaves the storage as it was.
    let mut bad = tmf_track_config { max_rejections: 0, ..unsafe { std::mem::zeroed() } };
    unsafe { tmf_track_config_default(&mut bad) };
    bad.correlation_frames = 0.5;
    assert_eq!(unsafe { tmf_tracker_init(&mut *t, &bad) }, TMF_ERR_TRACK_CONFIG);
    bad.correlation_frames = 30.0;
    bad.max_rejections = 1 << 20;
    assert_eq!(unsafe { tmf_tracker_init(&mut *t, &bad) }, TMF_ERR_TRACK_CONFIG);
    assert!(t._opaque.iter().all(|&w| w == 0));
    assert_eq!(unsafe { tmf_tracker_init(std::ptr::null_mut(), std::ptr::null()) }, TMF_ERR_NULL_POINTER);
    // NULL config: the defaults.
    assert_eq!(unsafe { tmf_tracker_init(&mut *t, std::ptr::null()) }, TMF_OK);
    assert_eq!(unsafe { tmf_tracker_step(&mut *t, &input(0), &mut out) }, TMF_OK);
    let before = t._opaque;
    let kept = out;
    for (i, want) in [
        (tmf_track_input { pose_present: 2, ..input(1) }, TMF_ERR_BAD_RANGE_FLAG),
        (tmf_track_input { range_present: 7, ..input(1) }, TMF_ERR_BAD_RANGE_FLAG),
        (input(0), TMF_ERR_TIME_NOT_INCREASING),
    ] {
        assert_eq!(unsafe { tmf_tracker_step(&mut *t, &i, &mut out) }, want);
        assert_eq!(t._opaque, before, "{want:?} changed the tracker");
        assert_eq!(out, kept, "{want:?} wrote the estimate");
    }
    assert_eq!(unsafe { tmf_tracker_step(&mut *t, std::ptr::null(), &mut out) }, TMF_ERR_NULL_POINTER);
    // The estimate may not overlap the tracker.
    let alias = (&mut *t as *mut tmf_tracker).cast::<tmf_track_estimate>();
    assert_eq!(unsafe { tmf_tracker_step(&mut *t, &input(1), alias) }, TMF_ERR_ALIASING);
    // A non-unit attitude is set aside, not an error.
    let odd = tmf_track_input { rotation: [2.0, 2.0, 2.0, 2.0], ..input(1) };
    assert_eq!(unsafe { tmf_tracker_step(&mut *t, &odd, &mut out) }, TMF_OK);
    assert_eq!(out.pose_verdict, TMF_VERDICT_INVALID);
    assert!(tmf_abi_version() >= 5, "the tracker is part of ABI 5 and later");
}
