//! The rangefinder's geometry: where its beam (the camera boresight, +z) meets Tango's body, and the
//! centroid distance at which a pose puts that point at the measured range.
//!
//! The beam stops at the near surface, which lies anywhere from a few centimetres to half a metre
//! before the centroid depending on the attitude and on where the beam falls on the body: on
//! simulator frames the centroid's depth is `0.20 ± 0.16 m` beyond the return
//! ([`LRF_CENTROID_OFFSET_M`] is the mean). With an attitude estimate the offset need not be
//! guessed: the body's convex hull (its eight corners, keypoints 0–7) is placed along the estimated
//! centroid direction at the distance where the boresight enters it at the measured range. On the
//! validation crops with a return this takes the depth error's median from 0.105 m to 0.022 m with
//! the true attitude and to 0.052 m with one 20° off (`training/README.md`, "The range on the
//! hull").
//!
//! Below: `pnp` (the keypoint table), `pipeline_geometry` (the centroid). Above: `crop_model`.

use crate::pipeline_geometry::{CENTROID_BODY_M, LRF_CENTROID_OFFSET_M};
use crate::pnp::TANGO_KEYPOINTS_M;
use nalgebra::{UnitQuaternion, Vector3};

/// The hull's faces, each by three of the corners 0–7 (top, bottom, four sides).
const HULL_FACES: [[usize; 3]; 6] = [[0, 1, 2], [4, 7, 6], [0, 4, 5], [1, 5, 6], [2, 6, 7], [3, 7, 4]];

/// A range whose centroid distance falls short of the crop pose network's depth head by more than
/// this fraction of the head's distance is a short outlier (multipath, debris: a return short of
/// the body). On the 1 389 validation crops with a return, 29 of them outliers, this flags 19
/// outliers and 1 clean return; at 0.15, 11 clean returns (`training/README.md`, "Short returns").
pub const RANGE_OUTLIER_FRAC: f32 = 0.2;

/// Newton steps of the distance solve (a fixed count: the same cost for every frame).
pub const RANGE_SOLVE_STEPS: usize = 6;

/// The solve is accepted when the boresight meets the hull within this fraction of the range of
/// the measured range (otherwise the caller falls back to [`LRF_CENTROID_OFFSET_M`]).
const RANGE_SOLVE_TOLERANCE: f32 = 1e-4;

/// Where the boresight enters the body's convex hull with the body at `rotation`, origin
/// `translation_m` (camera frame): the range along +z and the entry face's outward normal (camera
/// frame), or `None` when the beam misses the hull, starts inside it, or an input is not finite.
///
/// ```
/// use nalgebra::{UnitQuaternion, Vector3};
/// use tmf_nostd::lrf::boresight_entry;
/// // Unturned, 10 m out: the body's bottom face (z = 0 in the body frame) faces the camera.
/// let (range, normal) = boresight_entry(&UnitQuaternion::identity(), &Vector3::new(0.0, 0.0, 10.0)).unwrap();
/// assert!((range - 10.0).abs() < 1e-5 && normal.z < -0.99);
/// // Turned over, the top face (z = 0.3215 m) does.
/// let flip = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI);
/// assert!((boresight_entry(&flip, &Vector3::new(0.0, 0.0, 10.0)).unwrap().0 - 9.6785).abs() < 1e-4);
/// assert!(boresight_entry(&flip, &Vector3::new(3.0, 0.0, 10.0)).is_none()); // beside the body
/// ```
pub fn boresight_entry(rotation: &UnitQuaternion<f32>, translation_m: &Vector3<f32>) -> Option<(f32, Vector3<f32>)> {
    Hull::turned(rotation).entry(translation_m)
}

/// The hull's face planes at one attitude: each outward normal in the camera frame and its
/// plane's offset in the body frame (a solve moves the body, not its attitude, so they are made
/// once per solve).
struct Hull {
    faces: [(Vector3<f32>, f32); HULL_FACES.len()],
}

impl Hull {
    fn turned(rotation: &UnitQuaternion<f32>) -> Hull {
        let corner = |i: usize| Vector3::from(TANGO_KEYPOINTS_M.get(i).copied().unwrap_or([0.0; 3]));
        let centre = (0..8).fold(Vector3::zeros(), |s, i| s + corner(i)) / 8.0;
        Hull {
            faces: HULL_FACES.map(|[a, b, c]| {
                let n = (corner(b) - corner(a)).cross(&(corner(c) - corner(a)));
                let n = if n.dot(&(corner(a) - centre)) < 0.0 { -n } else { n };
                let n = n / libm::sqrtf(n.norm_squared());
                (rotation * n, n.dot(&corner(a)))
            }),
        }
    }

    /// [`boresight_entry`] with the body origin at `translation_m`.
    fn entry(&self, translation_m: &Vector3<f32>) -> Option<(f32, Vector3<f32>)> {
        let (mut enter, mut exit, mut normal) = (f32::NEG_INFINITY, f32::INFINITY, None);
        for &(n_c, o_body) in &self.faces {
            // The face's plane in the camera frame, n_c · x = o; the body lies on the side n_c · x ≤ o.
            let o = o_body + n_c.dot(translation_m);
            if n_c.z < 0.0 {
                let s = o / n_c.z;
                if s > enter {
                    (enter, normal) = (s, Some(n_c));
                }
            } else if n_c.z > 0.0 {
                exit = exit.min(o / n_c.z);
            } else if o < 0.0 {
                return None; // parallel to the face and outside it
            }
        }
        let normal = normal?;
        (enter.is_finite() && enter > 0.0 && enter <= exit).then_some((enter, normal))
    }
}

/// The centroid distance along `direction` (camera frame, unit) at which the boresight enters the
/// body's hull, at attitude `rotation`, at `range_m`; `None` when no such distance is found (the
/// beam misses the hull at this attitude and direction, or the steps do not converge).
///
/// Newton steps from the distance [`LRF_CENTROID_OFFSET_M`] gives: moving the body by `δ` along
/// `direction` moves the entry point along the boresight by `δ (n · direction) / n_z`, `n` the
/// entry face's normal.
///
/// ```
/// use nalgebra::{UnitQuaternion, Vector3};
/// use tmf_nostd::lrf::{boresight_entry, centroid_distance_at_range};
/// use tmf_nostd::pipeline_geometry::CENTROID_BODY_M;
/// let q = UnitQuaternion::from_euler_angles(0.3f32, 2.5, -0.7);
/// let u = Vector3::new(0.02f32, -0.01, 1.0).normalize();
/// let d = centroid_distance_at_range(&q, &u, 9.0).unwrap();
/// let (range, _) = boresight_entry(&q, &(u * d - q * Vector3::from(CENTROID_BODY_M))).unwrap();
/// assert!((range - 9.0).abs() < 1e-3);
/// ```
pub fn centroid_distance_at_range(rotation: &UnitQuaternion<f32>, direction: &Vector3<f32>, range_m: f32) -> Option<f32> {
    let hull = Hull::turned(rotation);
    let c_b = rotation * Vector3::from(CENTROID_BODY_M);
    let mut d = (range_m + LRF_CENTROID_OFFSET_M) / direction.z;
    for _ in 0..RANGE_SOLVE_STEPS {
        let (h, n) = hull.entry(&(direction * d - c_b))?;
        let step = (range_m - h) * n.z / n.dot(direction);
        if !step.is_finite() {
            return None;
        }
        d += step;
    }
    let (h, _) = hull.entry(&(direction * d - c_b))?;
    (d.is_finite() && d > 0.0 && libm::fabsf(h - range_m) <= RANGE_SOLVE_TOLERANCE * range_m).then_some(d)
}

#[cfg(test)]
#[allow(clippy::indexing_slicing, clippy::unwrap_used, clippy::panic)] // a test may panic: that is how it fails
mod tests {
    use super::*;

    #[test]
    fn the_entry_is_the_nearest_face_along_the_boresight() {
        // Identity attitude, body origin on the boresight 8 m out: the beam enters the bottom face
        // (z = 0, facing the camera) at 8 m and the top face is the exit.
        let (r, n) = boresight_entry(&UnitQuaternion::identity(), &Vector3::new(0.0, 0.0, 8.0)).unwrap();
        assert!((r - 8.0).abs() < 1e-6 && (n - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6, "{r} {n:?}");
        // Turned half a turn about x: the top face (z = 0.3215) now faces the camera.
        let flip = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), core::f32::consts::PI);
        let (r, _) = boresight_entry(&flip, &Vector3::new(0.0, 0.0, 8.0)).unwrap();
        assert!((r - (8.0 - 0.3215)).abs() < 1e-5, "{r}");
        // The camera inside the hull, or non-finite input: no entry.
        assert!(boresight_entry(&UnitQuaternion::identity(), &Vector3::new(0.0, 0.0, -0.1)).is_none());
        assert!(boresight_entry(&UnitQuaternion::identity(), &Vector3::new(f32::NAN, 0.0, 8.0)).is_none());
    }

    #[test]
    fn the_solve_puts_the_entry_at_the_range_or_gives_up() {
        for (i, (roll, pitch, yaw)) in [(0.1f32, 0.2, 0.3), (1.2, -0.4, 2.0), (2.9, 0.7, -1.3), (-0.6, 1.4, 0.2)].into_iter().enumerate() {
            let q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
            let u = Vector3::new(0.004 * i as f32, -0.003, 1.0).normalize();
            for r in [3.0f32, 9.5, 19.0] {
                let d = centroid_distance_at_range(&q, &u, r).unwrap_or_else(|| panic!("{i} {r}"));
                let (h, _) = boresight_entry(&q, &(u * d - q * Vector3::from(CENTROID_BODY_M))).unwrap();
                assert!((h - r).abs() <= 1e-4 * r, "{i} {r}: {h}");
                // The centroid lies beyond the return, by less than the hull's extent.
                assert!(d * u.z > r && d * u.z < r + 0.8, "{i} {r}: {d}");
            }
        }
        // A direction that keeps the body off the boresight: no distance.
        assert!(centroid_distance_at_range(&UnitQuaternion::identity(), &Vector3::new(0.3, 0.0, 1.0).normalize(), 9.0).is_none());
        assert!(centroid_distance_at_range(&UnitQuaternion::identity(), &Vector3::z(), f32::NAN).is_none());
    }
}
