//! What a forward pass returns.

use crate::config::{KEYPOINT_COUNT, KEYPOINT_OUT, POINTING_OUT, ROTATION_OUT, TIE_BREAK_OUT, TRANSLATION_OUT};
use nalgebra::{UnitQuaternion, Vector3};

/// The raw head outputs, before scaling and normalisation (what golden vectors compare).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct HeadOutputs {
    /// `t / range_scale_m`.
    pub translation: [f32; TRANSLATION_OUT],
    /// Rotation quaternion `w, x, y, z`, unnormalised.
    pub rotation: [f32; ROTATION_OUT],
    /// Pointing correction Δq `w, x, y, z`, unnormalised.
    pub pointing: [f32; POINTING_OUT],
}

/// Validity of an estimate and of its inputs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Flags {
    /// The range token came from a measured range (false: the null token, or no range input).
    pub range_used: bool,
    /// A range was given but was NaN, infinite or not positive, and was replaced by the null token.
    pub range_rejected: bool,
    /// A usable range was dropped by the contention guard ([`crate::guard`]) because it
    /// contradicted the image-only estimate; the estimate is the image-only one. In a crop pose
    /// network's estimate: the range fell short of the depth head's distance by more than
    /// [`crate::lrf::RANGE_OUTLIER_FRAC`], and the centroid's distance is the head's.
    pub range_contended: bool,
    /// Every translation component is finite.
    pub translation_valid: bool,
    /// The rotation quaternion had a finite, non-negligible norm (otherwise identity is returned).
    pub rotation_valid: bool,
    /// The pointing quaternion had a finite, non-negligible norm (otherwise identity is returned).
    pub pointing_valid: bool,
}

impl Flags {
    /// All three outputs are valid.
    pub fn valid(&self) -> bool {
        self.translation_valid && self.rotation_valid && self.pointing_valid
    }
}

/// One pose estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    /// Target body origin in the camera frame, metres (`p_C = R(q) p_B + t`).
    pub translation_m: Vector3<f32>,
    /// Target attitude `q`, unit, canonical `w ≥ 0`.
    pub rotation: UnitQuaternion<f32>,
    /// Pointing correction Δq: shortest-arc rotation taking +z onto the target centroid; unit, `w ≥ 0`.
    pub pointing: UnitQuaternion<f32>,
    /// Angle of Δq, radians: the predicted pointing error.
    pub pointing_error_rad: f32,
    /// Raw head outputs.
    pub raw: HeadOutputs,
    /// Validity flags.
    pub flags: Flags,
}

impl Estimate {
    /// The output contract of every inference (docs/architecture.md, reliability): each output is finite or its
    /// validity flag is clear, and the pointing error is finite.
    ///
    /// ```
    /// fn usable(e: &tmf_nostd::Estimate) -> bool {
    ///     e.finite_or_flagged() && e.flags.valid()
    /// }
    /// ```
    pub fn finite_or_flagged(&self) -> bool {
        let t = self.translation_m.iter().all(|v| v.is_finite());
        let q = self.rotation.coords.iter().all(|v| v.is_finite());
        let p = self.pointing.coords.iter().all(|v| v.is_finite());
        (t || !self.flags.translation_valid) && (q || !self.flags.rotation_valid) && (p || !self.flags.pointing_valid) && self.pointing_error_rad.is_finite()
    }
}

/// The crop pose network's raw head outputs (what golden vectors compare).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct KeypointHeads {
    /// `(u, v)` per keypoint as `(px − 64) / 64` in crop pixels.
    pub keypoints: [f32; KEYPOINT_OUT],
    /// Logits over the body's four z-symmetries.
    pub tie_break: [f32; TIE_BREAK_OUT],
    /// The depth head's `ln(|c_C| / d_crop)`, where the network has one: the centroid's distance over
    /// the distance the crop is sized for (`d_crop = f_crop · CROP_EXTENT_M / 128`).
    pub depth: Option<f32>,
}

/// One pose estimate of the crop pose network: the keypoints, the pose solved from them on the crop's
/// camera with the tie-break's symmetry undone, and what it was made of.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropEstimate {
    /// Target body origin in the camera frame, metres.
    pub translation_m: Vector3<f32>,
    /// Target attitude, unit, canonical `w ≥ 0`.
    pub rotation: UnitQuaternion<f32>,
    /// Target centroid in the camera frame, metres (`t + R c_B`).
    pub centroid_m: Vector3<f32>,
    /// Pointing correction Δq: shortest arc taking +z onto the centroid.
    pub pointing: UnitQuaternion<f32>,
    /// Angle of Δq, radians.
    pub pointing_error_rad: f32,
    /// The keypoints in crop pixels.
    pub keypoints_px: [[f32; 2]; KEYPOINT_COUNT],
    /// The symmetry the tie-break head chose (`0..4`, index into `pnp::BODY_Z_SYMMETRY`).
    pub symmetry: u8,
    /// RMS reprojection error of the pose solve (crop pixels).
    pub rms_px: f32,
    /// Raw head outputs.
    pub raw: KeypointHeads,
    /// Validity flags: translation, rotation and pointing valid when the pose solve succeeded.
    pub flags: Flags,
}

impl CropEstimate {
    /// The output contract of the crop pose network, as [`Estimate::finite_or_flagged`]: each output
    /// (translation, rotation, centroid, pointing) is finite or its validity flag is clear, and the
    /// pointing error and the reprojection error are not NaN.
    pub fn finite_or_flagged(&self) -> bool {
        let t = self.translation_m.iter().chain(self.centroid_m.iter()).all(|v| v.is_finite());
        let q = self.rotation.coords.iter().all(|v| v.is_finite());
        let p = self.pointing.coords.iter().all(|v| v.is_finite());
        (t || !self.flags.translation_valid)
            && (q || !self.flags.rotation_valid)
            && (p || !self.flags.pointing_valid)
            && self.pointing_error_rad.is_finite()
            && !self.rms_px.is_nan()
    }
}
