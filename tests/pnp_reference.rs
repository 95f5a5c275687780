//! The crate's keypoint PnP (`tmf_nostd::pnp::solve`) against OpenCV's EPnP + Levenberg–Marquardt
//! (`training/pnp_ref.py`, float64) on the crop pilot's keypoint network's own predictions for
//! validation crops (errors and all), and on exact projections of the true pose.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use safetensors::SafeTensors;
use std::path::PathBuf;
use tmf_nostd::pnp::{solve, PinholeCamera, KEYPOINTS};

fn f32s(st: &SafeTensors<'_>, name: &str) -> Vec<f32> {
    st.tensor(name)
        .unwrap()
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn quat(q: &[f32]) -> UnitQuaternion<f32> {
    UnitQuaternion::new_normalize(Quaternion::new(q[0], q[1], q[2], q[3]))
}

#[test]
fn keypoint_pnp_matches_opencv_and_the_truth() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/pnp/pnp.safetensors");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let exact: usize = meta.metadata().as_ref().unwrap()["exact"].parse().unwrap();
    let (points, camera) = (f32s(&st, "points"), f32s(&st, "camera"));
    let (rot, trans, rms) = (f32s(&st, "rotation"), f32s(&st, "translation"), f32s(&st, "rms_px"));
    let (truth_r, truth_t) = (f32s(&st, "truth_rotation"), f32s(&st, "truth_translation"));
    let n = rms.len();
    assert!(n >= 100 && exact >= 10, "{n} cases, {exact} exact");
    let mut rot_diff = Vec::new();
    let mut rms_excess = Vec::new();
    let mut t_diff = Vec::new();
    for i in 0..n {
        let mut pts = [[0.0f32; 2]; KEYPOINTS];
        for (k, p) in pts.iter_mut().enumerate() {
            *p = [points[(i * KEYPOINTS + k) * 2], points[(i * KEYPOINTS + k) * 2 + 1]];
        }
        let c = &camera[i * 3..i * 3 + 3];
        let cam = PinholeCamera { focal_px: c[0], cx_px: c[1], cy_px: c[2] };
        let pose = solve(&pts, &cam);
        assert!(pose.valid, "case {i}");
        let cv_q = quat(&rot[i * 4..i * 4 + 4]);
        if i < exact {
            let (q, t) = (quat(&truth_r[i * 4..i * 4 + 4]), Vector3::from_column_slice(&truth_t[i * 3..i * 3 + 3]));
            assert!(pose.rotation.angle_to(&q).to_degrees() < 0.01, "exact case {i}");
            assert!((pose.translation_m - t).norm() < 1e-3 * t.norm(), "exact case {i}");
            assert!(cv_q.angle_to(&q).to_degrees() < 0.01, "OpenCV on exact case {i}");
        } else {
            rot_diff.push(pose.rotation.angle_to(&cv_q).to_degrees());
            rms_excess.push(pose.rms_px - rms[i]);
            let cv_t = Vector3::from_column_slice(&trans[i * 3..i * 3 + 3]);
            t_diff.push((pose.translation_m - cv_t).norm() / cv_t.norm());
        }
    }
    // Both minimise the same reprojection error from different starts with different stopping
    // rules, so on noisy keypoints they may settle in different minima. The crate's must be as good:
    // the same minimum in nearly every case, a worse one rarely and never by much. Measured with the
    // committed fixture: 268 of 280 within 0.01 px, the crate better in 10, worse in 2 (by ≤ 0.12 px).
    let m = rms_excess.len();
    let same_t: Vec<f32> = rms_excess.iter().zip(&t_diff).filter(|(e, _)| e.abs() <= 0.01).map(|(_, &d)| d).collect();
    let same: Vec<f32> = rms_excess.iter().zip(&rot_diff).filter(|(e, _)| e.abs() <= 0.01).map(|(_, &d)| d).collect();
    let worse = rms_excess.iter().filter(|&&e| e > 0.01).count();
    let worst = rms_excess.iter().copied().fold(f32::MIN, f32::max);
    assert!(same.len() * 10 >= m * 9, "same minimum in only {} of {m}", same.len());
    assert!(worse * 50 <= m, "a worse minimum than OpenCV's in {worse} of {m}");
    assert!(worst < 0.25, "worse than OpenCV by {worst} px");
    let mut same = same;
    same.sort_by(f32::total_cmp);
    let median = same[same.len() / 2];
    assert!(median < 0.01, "median rotation difference at the same minimum {median}°");
    let mut same_t = same_t;
    same_t.sort_by(f32::total_cmp);
    let median_t = same_t[same_t.len() / 2];
    eprintln!("median rotation difference {median}°, translation {median_t} of the range");
    assert!(median_t < 1e-4, "median translation difference at the same minimum {median_t} of the range");
}
