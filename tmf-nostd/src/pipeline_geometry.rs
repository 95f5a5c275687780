//! The geometry of locate → crop → estimate, independent of any network: the sensor camera, the crop
//! window a centroid estimate and a distance call for, the ray rotation `q_ray` through the window
//! centre, and the decode of a pose network's crop-relative (allocentric) outputs into a camera-frame
//! pose: `q̂ = q_ray ⊗ q̂_allo`, `ĉ_C` from the crop offset and the depth ratio, `t̂ = ĉ_C − R(q̂) c_B`,
//! and the pointing correction `Δq̂` (shortest arc from +z onto `ĉ_C`).
//!
//! Every function is total: non-finite inputs give a flagged result, never a panic.

use crate::crop::{CropWindow, SENSOR};
use nalgebra::{UnitQuaternion, Vector3};

pub use crate::config::{CROP_EXTENT_M, SENSOR_FOCAL_PX};
/// Principal point of the sensor frame (pixels; pixel `i` spans `[i, i+1)`).
pub const SENSOR_CENTRE_PX: f32 = SENSOR as f32 / 2.0;
/// How far (m) the target centroid's depth lies beyond the LRF return on average: the beam (the
/// boresight) stops at the near surface. Measured on simulator frames with a valid, non-outlier
/// return: 0.20 ± 0.16 m (`training/README.md`, crop pose network).
pub const LRF_CENTROID_OFFSET_M: f32 = 0.20;
/// Tango's geometric centroid in the body frame (m), as `tmf-sim` computes it from the solid geometry
/// (checked against it by `tmf-host`'s tests).
pub const CENTROID_BODY_M: [f32; 3] = [0.0, 0.009_496_761, 0.168_839_56];

/// The crop window for a centroid estimate `c` (camera frame, m) sized for distance `d` (m): centred
/// on the projection of `c`, side `f · CROP_EXTENT_M / d` (then rounded and clamped, see
/// [`CropWindow::from_centre`]). A centroid behind the camera or a non-finite input gives the
/// largest window on the frame centre's row/column rules of `from_centre`.
///
/// ```
/// use nalgebra::Vector3;
/// use tmf_nostd::pipeline_geometry::crop_for;
/// let w = crop_for(&Vector3::new(0.0, 0.0, 10.0), 10.0);
/// assert_eq!(w.side(), 172); // 955.4 · 1.8 / 10
/// assert_eq!((w.x0(), w.y0()), (170, 170));
/// ```
pub fn crop_for(c: &Vector3<f32>, d: f32) -> CropWindow {
    let (u, v) = if c.z > 0.0 {
        (SENSOR_FOCAL_PX * c.x / c.z + SENSOR_CENTRE_PX, SENSOR_FOCAL_PX * c.y / c.z + SENSOR_CENTRE_PX)
    } else {
        (f32::NAN, f32::NAN)
    };
    let side = if d.is_finite() && d > 0.0 { SENSOR_FOCAL_PX * CROP_EXTENT_M / d } else { f32::NAN };
    CropWindow::from_centre(u, v, side)
}

/// Unit ray (camera frame) through sensor pixel coordinates `(u, v)` (continuous).
pub fn pixel_ray(u: f32, v: f32) -> Vector3<f32> {
    let d = Vector3::new((u - SENSOR_CENTRE_PX) / SENSOR_FOCAL_PX, (v - SENSOR_CENTRE_PX) / SENSOR_FOCAL_PX, 1.0);
    d / libm::sqrtf(d.dot(&d))
}

/// Shortest-arc rotation taking +z onto `dir` (nalgebra's `rotation_between`; a half turn about x
/// for `-z`, identity for a zero or non-finite vector).
pub fn shortest_arc_from_z(dir: &Vector3<f32>) -> UnitQuaternion<f32> {
    if !(dir.iter().all(|x| x.is_finite()) && dir.norm_squared() > 0.0) {
        return UnitQuaternion::identity();
    }
    UnitQuaternion::rotation_between(&Vector3::z(), dir)
        .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), core::f32::consts::PI))
}

/// `q_ray`: the rotation taking +z onto the ray through `window`'s centre. A pose network on the
/// crop sees the target as if the camera looked along that ray; its rotation output is relative
/// to it.
pub fn ray_rotation(window: &CropWindow) -> UnitQuaternion<f32> {
    shortest_arc_from_z(&pixel_ray(window.centre_u(), window.centre_v()))
}

/// The distance (m) a crop of side `window.side()` is sized for: `f · CROP_EXTENT_M / side`.
pub fn crop_distance(window: &CropWindow) -> f32 {
    SENSOR_FOCAL_PX * CROP_EXTENT_M / window.side() as f32
}

/// A pose network's outputs, relative to its crop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropRelative {
    /// Centroid projection offset from the window centre, in units of the window side (`[du, dv]`).
    pub offset: [f32; 2],
    /// `ln(|c_C| / crop_distance(window))`.
    pub log_depth_ratio: f32,
    /// Rotation relative to `q_ray` (body → ray frame).
    pub rotation_allo: UnitQuaternion<f32>,
}

/// A camera-frame pose decoded from crop-relative outputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DecodedPose {
    /// Body → camera rotation, canonicalised to `w ≥ 0`.
    pub rotation: UnitQuaternion<f32>,
    /// Centroid in the camera frame (m).
    pub centroid_m: Vector3<f32>,
    /// Body origin in the camera frame (m): `t = c_C − R c_B`.
    pub translation_m: Vector3<f32>,
    /// Pointing correction: shortest arc from +z onto the centroid.
    pub pointing: UnitQuaternion<f32>,
    /// Every output is finite.
    pub valid: bool,
}

/// Decode `out` for the crop `window`.
///
/// ```
/// use nalgebra::{UnitQuaternion, Vector3};
/// use tmf_nostd::crop::CropWindow;
/// use tmf_nostd::pipeline_geometry::{crop_distance, decode, CropRelative};
/// let w = CropWindow::new_checked(170, 170, 172)?;
/// let out = CropRelative { offset: [0.0, 0.0], log_depth_ratio: 0.0, rotation_allo: UnitQuaternion::identity() };
/// let p = decode(&w, &out);
/// assert!(p.valid && (p.centroid_m - Vector3::new(0.0, 0.0, crop_distance(&w))).norm() < 1e-4);
/// # Ok::<(), tmf_nostd::Error>(())
/// ```
pub fn decode(window: &CropWindow, out: &CropRelative) -> DecodedPose {
    let side = window.side() as f32;
    let u = window.centre_u() + out.offset[0] * side;
    let v = window.centre_v() + out.offset[1] * side;
    let dist = crop_distance(window) * libm::expf(out.log_depth_ratio);
    let centroid = pixel_ray(u, v) * dist;
    let mut rotation = ray_rotation(window) * out.rotation_allo;
    if rotation.w < 0.0 {
        rotation = UnitQuaternion::new_unchecked(-rotation.into_inner());
    }
    let [cx, cy, cz] = CENTROID_BODY_M;
    let translation = centroid - rotation * Vector3::new(cx, cy, cz);
    let pointing = shortest_arc_from_z(&centroid);
    let valid = centroid.iter().chain(translation.iter()).chain(rotation.coords.iter()).all(|x| x.is_finite());
    DecodedPose { rotation, centroid_m: centroid, translation_m: translation, pointing, valid }
}

#[cfg(test)]
#[allow(clippy::indexing_slicing, clippy::unwrap_used)] // a test may panic: that is how it fails
mod tests {
    use super::*;

    #[test]
    fn focal_length_is_the_30_degree_field_of_view() {
        let f = 256.0 / libm::tan(15f64.to_radians());
        assert!((f as f32 - SENSOR_FOCAL_PX).abs() < 1e-3);
    }

    #[test]
    fn ray_rotation_points_z_through_the_window_centre() {
        let w = CropWindow::new_checked(400, 30, 100).unwrap();
        let z = ray_rotation(&w) * Vector3::z();
        let ray = pixel_ray(450.0, 80.0);
        assert!((z - ray).norm() < 1e-6, "{z:?} vs {ray:?}");
    }

    #[test]
    fn decode_inverts_the_crop_relative_encoding() {
        // A target off-axis, the crop not centred on it: encode the truth relative to the crop,
        // decode, and get the truth back.
        let q = UnitQuaternion::from_euler_angles(0.3, -1.1, 2.0);
        let c = Vector3::new(1.2f32, -0.7, 9.0);
        let w = crop_for(&Vector3::new(1.25, -0.68, 9.0), 8.6);
        let (u, v) = (SENSOR_FOCAL_PX * c.x / c.z + SENSOR_CENTRE_PX, SENSOR_FOCAL_PX * c.y / c.z + SENSOR_CENTRE_PX);
        let side = w.side() as f32;
        let out = CropRelative {
            offset: [(u - w.centre_u()) / side, (v - w.centre_v()) / side],
            log_depth_ratio: libm::logf(c.norm() / crop_distance(&w)),
            rotation_allo: ray_rotation(&w).inverse() * q,
        };
        let p = decode(&w, &out);
        assert!(p.valid);
        assert!((p.centroid_m - c).norm() < 1e-4, "{:?}", p.centroid_m);
        assert!(p.rotation.angle_to(&q) < 1e-4);
        let t = c - q * Vector3::from(CENTROID_BODY_M);
        assert!((p.translation_m - t).norm() < 1e-4);
        assert!((p.pointing * Vector3::z() - c.normalize()).norm() < 1e-5);
    }

    #[test]
    fn non_finite_outputs_are_flagged_not_panicked() {
        let w = CropWindow::new_checked(0, 0, 512).unwrap();
        let out = CropRelative { offset: [f32::NAN, 0.0], log_depth_ratio: 0.0, rotation_allo: UnitQuaternion::identity() };
        assert!(!decode(&w, &out).valid);
        let w = crop_for(&Vector3::new(f32::NAN, 0.0, -1.0), f32::INFINITY);
        assert_eq!(w.side(), crate::crop::SIDE_MAX);
        assert!((shortest_arc_from_z(&-Vector3::z()) * Vector3::z() + Vector3::z()).norm() < 1e-6);
    }
}
