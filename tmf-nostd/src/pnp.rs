//! Perspective-n-point for Tango: the camera-frame pose of the target from the image positions of
//! its 11 keypoints, as the keypoint pose network predicts them on a crop.
//!
//! The solve is fixed-cost and total: a closed-form scaled-orthographic start (an affine camera fitted
//! by least squares, its rows orthonormalised), then [`ITERATIONS`] Levenberg–Marquardt steps on the
//! reprojection error in normalised image coordinates. Only `+ − × ÷` and `sqrt` (correctly rounded on
//! every target) are used, so the result has the same bits on every build. Non-finite or degenerate
//! input gives an invalid (flagged) solution, never a panic.
//!
//! The body's four near-symmetries about its z axis ([`BODY_Z_SYMMETRY`]) leave the box corners in
//! place; a network trained with the symmetric labelling predicts the keypoints of `R S_k`, and its
//! tie-break head names `k` ([`KeypointPose::undo_symmetry`]).

use crate::crop::CropWindow;
use crate::pipeline_geometry::{SENSOR_CENTRE_PX, SENSOR_FOCAL_PX};
use nalgebra::{Cholesky, Matrix3, Matrix6, Quaternion, Rotation3, SMatrix, UnitQuaternion, Vector2, Vector3, Vector6};

/// Number of Tango keypoints.
pub const KEYPOINTS: usize = 11;

/// Tango's keypoints in the body frame (m): 0–3 top corners, 4–7 bottom corners, 8–10 appendage
/// tips (the project's keypoint table; `tmf-host`'s tests check this copy against it).
pub const TANGO_KEYPOINTS_M: [[f32; 3]; KEYPOINTS] = [
    [-0.370, -0.385, 0.3215],
    [-0.370, 0.385, 0.3215],
    [0.370, 0.385, 0.3215],
    [0.370, -0.385, 0.3215],
    [-0.370, -0.264, 0.0],
    [-0.370, 0.304, 0.0],
    [0.370, 0.304, 0.0],
    [0.370, -0.264, 0.0],
    [-0.5427, 0.4877, 0.2535],
    [0.5427, 0.4877, 0.2591],
    [0.305, -0.579, 0.2515],
];

/// The body's near-symmetries `S_k` about its z axis, quaternions `[w, x, y, z]`: identity, +90°,
/// 180°, −90°. The box corners map (nearly) onto each other under each; the appendages do not.
pub const BODY_Z_SYMMETRY: [[f32; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [core::f32::consts::FRAC_1_SQRT_2, 0.0, 0.0, core::f32::consts::FRAC_1_SQRT_2],
    [0.0, 0.0, 0.0, 1.0],
    [core::f32::consts::FRAC_1_SQRT_2, 0.0, 0.0, -core::f32::consts::FRAC_1_SQRT_2],
];

/// `S_k` of [`BODY_Z_SYMMETRY`] as a unit quaternion; an index outside `0..4` gives the identity.
pub fn body_symmetry(k: usize) -> UnitQuaternion<f32> {
    let [w, x, y, z] = BODY_Z_SYMMETRY.get(k).copied().unwrap_or([1.0, 0.0, 0.0, 0.0]);
    UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z))
}

/// Levenberg–Marquardt steps after the closed-form start (a fixed count: the cost is the same for
/// every input).
pub const ITERATIONS: usize = 20;

/// Points nearer than this (m) to the camera plane make a candidate pose invalid.
const MIN_DEPTH_M: f32 = 0.05;
/// Initial damping of the normal equations (relative to their diagonal).
const LAMBDA_START: f32 = 1e-3;
/// Damping bounds: the step never becomes a pure Gauss–Newton step on a singular system, and a
/// rejected step can always be retried smaller.
const LAMBDA_MIN: f32 = 1e-7;
const LAMBDA_MAX: f32 = 1e7;

/// A pinhole camera in pixel coordinates (pixel `i` spans `[i, i+1)`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PinholeCamera {
    /// Focal length (pixels).
    pub focal_px: f32,
    /// Principal point, column (pixels).
    pub cx_px: f32,
    /// Principal point, row (pixels).
    pub cy_px: f32,
}

impl PinholeCamera {
    /// The 512×512 sensor camera.
    pub const SENSOR: PinholeCamera = PinholeCamera { focal_px: SENSOR_FOCAL_PX, cx_px: SENSOR_CENTRE_PX, cy_px: SENSOR_CENTRE_PX };

    /// The camera of `window` resampled to `input_px × input_px` pixels (the pose network's input):
    /// the sensor camera shifted to the window's corner and scaled by `input_px / side`.
    ///
    /// ```
    /// use tmf_nostd::crop::CropWindow;
    /// use tmf_nostd::pnp::PinholeCamera;
    /// let cam = PinholeCamera::crop(&CropWindow::new_checked(192, 192, 128)?, 128);
    /// assert_eq!((cam.cx_px, cam.cy_px), (64.0, 64.0));
    /// assert_eq!(cam.focal_px, PinholeCamera::SENSOR.focal_px);
    /// # Ok::<(), tmf_nostd::Error>(())
    /// ```
    pub fn crop(window: &CropWindow, input_px: u32) -> Self {
        let k = input_px as f32 / window.side() as f32;
        PinholeCamera {
            focal_px: SENSOR_FOCAL_PX * k,
            cx_px: (SENSOR_CENTRE_PX - window.x0() as f32) * k,
            cy_px: (SENSOR_CENTRE_PX - window.y0() as f32) * k,
        }
    }

    /// Pixel coordinates of camera-frame point `p` (no check of `p.z`).
    pub fn project(&self, p: &Vector3<f32>) -> [f32; 2] {
        [self.focal_px * p.x / p.z + self.cx_px, self.focal_px * p.y / p.z + self.cy_px]
    }
}

/// A pose solved from keypoints.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeypointPose {
    /// Body → camera rotation, canonicalised to `w ≥ 0`.
    pub rotation: UnitQuaternion<f32>,
    /// Body origin in the camera frame (m).
    pub translation_m: Vector3<f32>,
    /// Root-mean-square reprojection error over the keypoints (pixels of the solving camera).
    pub rms_px: f32,
    /// The input was finite, the start well-posed, and the solution is finite with every keypoint in
    /// front of the camera. When `false` the pose is the identity at the origin.
    pub valid: bool,
}

impl KeypointPose {
    const INVALID: KeypointPose = KeypointPose {
        rotation: UnitQuaternion::new_unchecked(Quaternion::new(1.0, 0.0, 0.0, 0.0)),
        translation_m: Vector3::new(0.0, 0.0, 0.0),
        rms_px: f32::INFINITY,
        valid: false,
    };

    /// The pose of the body itself when the keypoints were those of the body turned by `S_k`
    /// (`R = R_k S_kᵀ`; the body origin lies on the symmetry axis, so the translation is unchanged).
    /// An index outside `0..4` is treated as `0`.
    pub fn undo_symmetry(&self, k: usize) -> KeypointPose {
        KeypointPose { rotation: canonical(self.rotation * body_symmetry(k).inverse()), ..*self }
    }
}

/// The pose of Tango whose keypoints `points_px` (in [`TANGO_KEYPOINTS_M`] order) `camera` sees.
///
/// ```
/// use nalgebra::{UnitQuaternion, Vector3};
/// use tmf_nostd::pnp::{solve, PinholeCamera, TANGO_KEYPOINTS_M};
/// let (q, t) = (UnitQuaternion::from_euler_angles(0.4f32, -0.2, 1.3), Vector3::new(0.2f32, -0.1, 8.0));
/// let cam = PinholeCamera::SENSOR;
/// let pts = TANGO_KEYPOINTS_M.map(|x| cam.project(&(q * Vector3::from(x) + t)));
/// let pose = solve(&pts, &cam);
/// assert!(pose.valid && pose.rotation.angle_to(&q) < 1e-3 && (pose.translation_m - t).norm() < 1e-3);
/// ```
pub fn solve(points_px: &[[f32; 2]; KEYPOINTS], camera: &PinholeCamera) -> KeypointPose {
    let finite = points_px.iter().flatten().all(|v| v.is_finite())
        && camera.focal_px.is_finite()
        && camera.focal_px > 0.0
        && camera.cx_px.is_finite()
        && camera.cy_px.is_finite();
    if !finite {
        return KeypointPose::INVALID;
    }
    let model = TANGO_KEYPOINTS_M.map(Vector3::from);
    let image = points_px.map(|[u, v]| Vector2::new((u - camera.cx_px) / camera.focal_px, (v - camera.cy_px) / camera.focal_px));
    let Some((mut q, mut t)) = scaled_orthographic(&model, &image) else {
        return KeypointPose::INVALID;
    };
    let mut cost = reprojection_cost(&model, &image, &q, &t);
    let mut lambda = LAMBDA_START;
    for _ in 0..ITERATIONS {
        let (jtj, jtr) = normal_equations(&model, &image, &q, &t);
        let damped = jtj + Matrix6::from_diagonal(&jtj.diagonal()) * lambda;
        let accepted = Cholesky::new(damped).and_then(|c| {
            let step: Vector6<f32> = -c.solve(&jtr);
            let (cq, ct) = retract(&q, &t, &step);
            let c_cost = reprojection_cost(&model, &image, &cq, &ct);
            (c_cost < cost).then_some((cq, ct, c_cost))
        });
        match accepted {
            Some((cq, ct, c_cost)) => {
                (q, t, cost) = (cq, ct, c_cost);
                lambda = (lambda * 0.1).max(LAMBDA_MIN);
            }
            None => lambda = (lambda * 10.0).min(LAMBDA_MAX),
        }
    }
    let rms_px = libm::sqrtf(cost / KEYPOINTS as f32) * camera.focal_px;
    let valid = cost.is_finite() && t.iter().chain(q.coords.iter()).all(|v| v.is_finite());
    if !valid {
        return KeypointPose::INVALID;
    }
    KeypointPose { rotation: canonical(q), translation_m: t, rms_px, valid }
}

/// The closed-form start: fit an affine camera `x ≈ m₁·(X − X̄) + x̄`, `y ≈ m₂·(X − X̄) + ȳ` by least
/// squares (the model points are not coplanar, so the 3×3 system is well-posed), take the rotation's
/// first two rows from `m₁, m₂` (Gram–Schmidt), the third as their cross product, and the depth of
/// `X̄` from the mean scale. `None` when the fit degenerates (all points on one spot, say).
fn scaled_orthographic(model: &[Vector3<f32>; KEYPOINTS], image: &[Vector2<f32>; KEYPOINTS]) -> Option<(UnitQuaternion<f32>, Vector3<f32>)> {
    let n = KEYPOINTS as f32;
    let mbar = model.iter().fold(Vector3::zeros(), |s, x| s + x) / n;
    let ibar = image.iter().fold(Vector2::zeros(), |s, x| s + x) / n;
    let mut a = Matrix3::zeros();
    let mut b1 = Vector3::zeros();
    let mut b2 = Vector3::zeros();
    for (x, p) in model.iter().zip(image) {
        let xc = x - mbar;
        a += xc * xc.transpose();
        b1 += xc * (p.x - ibar.x);
        b2 += xc * (p.y - ibar.y);
    }
    let chol = Cholesky::new(a)?;
    let (m1, m2) = (chol.solve(&b1), chol.solve(&b2));
    let (n1, n2) = (m1.norm(), m2.norm());
    let r1 = m1 / n1;
    let r2u = m2 - r1 * r1.dot(&m2);
    let r2 = r2u / r2u.norm();
    let r3 = r1.cross(&r2);
    let scale = 0.5 * (n1 + n2);
    let depth = 1.0 / scale;
    let r = Matrix3::from_rows(&[r1.transpose(), r2.transpose(), r3.transpose()]);
    if !(r.iter().all(|v| v.is_finite()) && depth.is_finite() && depth > 0.0) {
        return None;
    }
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let rm = r * mbar;
    let t = Vector3::new(ibar.x * depth - rm.x, ibar.y * depth - rm.y, depth - rm.z);
    Some((q, t))
}

/// Sum of squared reprojection errors (normalised coordinates); infinite when a point is behind
/// [`MIN_DEPTH_M`] or the result is not finite.
fn reprojection_cost(model: &[Vector3<f32>; KEYPOINTS], image: &[Vector2<f32>; KEYPOINTS], q: &UnitQuaternion<f32>, t: &Vector3<f32>) -> f32 {
    let mut cost = 0.0f32;
    for (x, p) in model.iter().zip(image) {
        let c = q * x + t;
        if c.z.is_nan() || c.z <= MIN_DEPTH_M {
            return f32::INFINITY;
        }
        let r = Vector2::new(c.x / c.z - p.x, c.y / c.z - p.y);
        cost += r.norm_squared();
    }
    if cost.is_finite() {
        cost
    } else {
        f32::INFINITY
    }
}

/// `JᵀJ` and `Jᵀr` of the reprojection residuals for the update `R ← exp([ω]×) R`, `t ← t + δt`
/// (parameters `[ω, δt]`). Points too near the camera contribute nothing (the cost rejects such poses).
fn normal_equations(model: &[Vector3<f32>; KEYPOINTS], image: &[Vector2<f32>; KEYPOINTS], q: &UnitQuaternion<f32>, t: &Vector3<f32>) -> (Matrix6<f32>, Vector6<f32>) {
    let mut jtj = Matrix6::zeros();
    let mut jtr = Vector6::zeros();
    for (x, p) in model.iter().zip(image) {
        let rx = q * x;
        let c = rx + t;
        if c.z.is_nan() || c.z <= MIN_DEPTH_M {
            continue;
        }
        let iz = 1.0 / c.z;
        let (u, v) = (c.x * iz, c.y * iz);
        // d(projection)/d(c): [[1/z, 0, −x/z²], [0, 1/z, −y/z²]]
        let dpi = SMatrix::<f32, 2, 3>::new(iz, 0.0, -u * iz, 0.0, iz, -v * iz);
        // d(c)/d(ω) = −[R X]×
        let dc_dw = Matrix3::new(0.0, rx.z, -rx.y, -rx.z, 0.0, rx.x, rx.y, -rx.x, 0.0);
        let jw = dpi * dc_dw;
        let j = SMatrix::<f32, 2, 6>::from_columns(&[jw.column(0), jw.column(1), jw.column(2), dpi.column(0), dpi.column(1), dpi.column(2)]);
        let r = Vector2::new(u - p.x, v - p.y);
        jtj += j.transpose() * j;
        jtr += j.transpose() * r;
    }
    (jtj, jtr)
}

/// Apply the step `[ω, δt]`: the rotation by the first-order quaternion `(1, ω/2)` renormalised (no
/// trigonometry, so no libm function whose last bit could differ), the translation additively.
fn retract(q: &UnitQuaternion<f32>, t: &Vector3<f32>, step: &Vector6<f32>) -> (UnitQuaternion<f32>, Vector3<f32>) {
    let dq = UnitQuaternion::new_normalize(Quaternion::new(1.0, 0.5 * step.x, 0.5 * step.y, 0.5 * step.z));
    (dq * q, t + Vector3::new(step.w, step.a, step.b))
}

/// `q` with `w ≥ 0`.
fn canonical(q: UnitQuaternion<f32>) -> UnitQuaternion<f32> {
    if q.w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        q
    }
}

#[cfg(test)]
#[allow(clippy::indexing_slicing, clippy::unwrap_used)] // a test may panic: that is how it fails
mod tests {
    use super::*;

    fn project_all(q: &UnitQuaternion<f32>, t: &Vector3<f32>, cam: &PinholeCamera) -> [[f32; 2]; KEYPOINTS] {
        TANGO_KEYPOINTS_M.map(|x| cam.project(&(q * Vector3::from(x) + t)))
    }

    /// A small deterministic generator (no dependency): xorshift32 to [-1, 1).
    fn noise(state: &mut u32) -> f32 {
        *state ^= *state << 13;
        *state ^= *state >> 17;
        *state ^= *state << 5;
        (*state >> 8) as f32 / (1u32 << 23) as f32 - 1.0
    }

    #[test]
    fn exact_keypoints_give_the_pose_back_over_attitudes_and_ranges() {
        let mut s = 12345u32;
        let mut worst = (0.0f32, 0.0f32);
        for i in 0..400 {
            let q = UnitQuaternion::from_euler_angles(core::f32::consts::PI * noise(&mut s), 1.5 * noise(&mut s), core::f32::consts::PI * noise(&mut s));
            let d = 3.0 + 17.0 * (i as f32 / 400.0);
            let t = Vector3::new(0.1 * d * noise(&mut s), 0.1 * d * noise(&mut s), d);
            let cam = PinholeCamera::SENSOR;
            let pose = solve(&project_all(&q, &t, &cam), &cam);
            assert!(pose.valid, "{i}");
            worst.0 = worst.0.max(pose.rotation.angle_to(&q).to_degrees());
            worst.1 = worst.1.max((pose.translation_m - t).norm() / d);
            assert!(pose.rms_px < 1e-2, "{i}: {}", pose.rms_px);
        }
        // Measured worst over these 400: 7e-5° and 1e-6 of the range.
        assert!(worst.0 < 1e-3 && worst.1 < 1e-5, "worst {worst:?}");
    }

    #[test]
    fn pixel_noise_gives_a_proportionate_error() {
        // ±1 px of uniform noise on a crop in which Tango spans ~100 px: under a degree, not a flip
        // (measured: median 0.59°, worst 1.96° over these 200).
        let mut s = 99u32;
        let cam = PinholeCamera { focal_px: 955.4 * 128.0 / 172.0, cx_px: 64.0, cy_px: 64.0 };
        let mut errs = [0.0f32; 200];
        for e in errs.iter_mut() {
            let q = UnitQuaternion::from_euler_angles(core::f32::consts::PI * noise(&mut s), 1.5 * noise(&mut s), core::f32::consts::PI * noise(&mut s));
            let t = Vector3::new(0.0, 0.0, 10.0) - q * Vector3::from(crate::pipeline_geometry::CENTROID_BODY_M);
            let mut pts = project_all(&q, &t, &cam);
            for p in pts.iter_mut().flatten() {
                *p += noise(&mut s);
            }
            let pose = solve(&pts, &cam);
            assert!(pose.valid);
            assert!(pose.rms_px < 1.0, "{}", pose.rms_px);
            *e = pose.rotation.angle_to(&q).to_degrees();
        }
        errs.sort_by(f32::total_cmp);
        assert!(errs[100] < 1.0 && errs[199] < 4.0, "median {} max {}", errs[100], errs[199]);
    }

    #[test]
    fn a_crop_camera_and_the_sensor_camera_agree() {
        let q = UnitQuaternion::from_euler_angles(0.7f32, 0.3, -2.2);
        let t = Vector3::new(1.1f32, -0.4, 7.5);
        let w = crate::pipeline_geometry::crop_for(&t, 7.5);
        let crop_cam = PinholeCamera::crop(&w, 128);
        let a = solve(&project_all(&q, &t, &crop_cam), &crop_cam);
        let b = solve(&project_all(&q, &t, &PinholeCamera::SENSOR), &PinholeCamera::SENSOR);
        assert!(a.valid && b.valid);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-3 && (a.translation_m - b.translation_m).norm() < 1e-3);
    }

    #[test]
    fn undoing_the_symmetry_recovers_the_body_pose() {
        let q = UnitQuaternion::from_euler_angles(0.2f32, 0.9, 0.4);
        let t = Vector3::new(0.0f32, 0.0, 6.0);
        for (k, s) in BODY_Z_SYMMETRY.iter().enumerate() {
            let sk = UnitQuaternion::new_unchecked(Quaternion::new(s[0], s[1], s[2], s[3]));
            let cam = PinholeCamera::SENSOR;
            let pose = solve(&project_all(&(q * sk), &t, &cam), &cam).undo_symmetry(k);
            assert!(pose.rotation.angle_to(&q) < 1e-3, "{k}");
        }
    }

    #[test]
    fn bad_input_is_flagged_not_panicked() {
        let cam = PinholeCamera::SENSOR;
        let mut pts = [[100.0f32; 2]; KEYPOINTS];
        assert!(!solve(&pts, &cam).valid, "all points on one spot");
        pts[3][1] = f32::NAN;
        assert!(!solve(&pts, &cam).valid);
        let q = UnitQuaternion::identity();
        let good = project_all(&q, &Vector3::new(0.0, 0.0, 5.0), &cam);
        assert!(!solve(&good, &PinholeCamera { focal_px: 0.0, ..cam }).valid);
        assert!(!solve(&good, &PinholeCamera { cx_px: f32::INFINITY, ..cam }).valid);
        let huge = [[3.0e38f32, -3.0e38]; KEYPOINTS];
        let p = solve(&huge, &cam);
        assert!(!p.valid || p.translation_m.iter().all(|v| v.is_finite()));
    }
}
