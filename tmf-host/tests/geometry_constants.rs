//! The flight crate's copies of the simulator's geometry agree with it: Tango's centroid, the sensor
//! camera's focal length, the 11 keypoints and the crop camera.

use tmf_nostd::pipeline_geometry::{CENTROID_BODY_M, SENSOR_CENTRE_PX, SENSOR_FOCAL_PX};

#[test]
fn centroid_matches_the_simulator_geometry() {
    let c = tmf_sim::Tango::new().centroid_body();
    for (a, b) in CENTROID_BODY_M.iter().zip(c.iter()) {
        assert!(
            (f64::from(*a) - b).abs() < 1e-7,
            "{CENTROID_BODY_M:?} vs {c:?}"
        );
    }
}

#[test]
fn sensor_camera_is_the_simulator_camera_at_512_px() {
    // The simulator's 128×128 camera is the sensor frame binned 4×4: same field of view.
    let cam = tmf_sim::Camera::default();
    assert!((cam.f * 4.0 - f64::from(SENSOR_FOCAL_PX)).abs() < 1e-3);
    assert!((cam.cx * 4.0 - f64::from(SENSOR_CENTRE_PX)).abs() < 1e-9);
}

#[test]
fn keypoints_match_the_simulator_geometry() {
    let tango = tmf_sim::Tango::new();
    let sim = tango.keypoints_body();
    assert_eq!(sim.len(), tmf_nostd::pnp::KEYPOINTS);
    for (a, b) in tmf_nostd::pnp::TANGO_KEYPOINTS_M.iter().zip(sim) {
        for (x, y) in a.iter().zip(b.iter()) {
            assert!((f64::from(*x) - y).abs() < 1e-7, "{a:?} vs {b:?}");
        }
    }
}

#[test]
fn the_simulators_window_camera_is_the_flight_crop_camera() {
    use tmf_nostd::crop::CropWindow;
    use tmf_nostd::pnp::PinholeCamera;
    for (x0, y0, side) in [(170, 170, 172), (-40, 300, 96), (0, 0, 512), (400, -200, 1000)] {
        let w = CropWindow::new_checked(x0, y0, side).unwrap();
        let a = tmf_host::crop_eval::window_camera(w.centre_u(), w.centre_v(), side as f32);
        let b = PinholeCamera::crop(&w, tmf_nostd::IMAGE as u32);
        for (p, q) in [(a.focal_px, b.focal_px), (a.cx_px, b.cx_px), (a.cy_px, b.cy_px)] {
            assert!((p - q).abs() <= 1e-3 * q.abs().max(1.0), "{x0} {y0} {side}: {a:?} vs {b:?}");
        }
    }
}
