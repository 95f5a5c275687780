//! The JSON form of an estimate (`tmf infer`).

use serde::Serialize;
use tmf_nostd::{Estimate, ModalitySet};

/// What `tmf infer` prints.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct EstimateJson {
    /// `fusion` or `visual`.
    pub modalities: &'static str,
    /// Translation `t` (m), camera frame.
    pub t_m: [f32; 3],
    /// Rotation `q`, scalar first.
    pub q_wxyz: [f32; 4],
    /// Pointing correction Δq, scalar first.
    pub dq_wxyz: [f32; 4],
    /// Angle of Δq in degrees.
    pub pointing_error_deg: f32,
    /// Validity flags.
    pub flags: FlagsJson,
}

/// Validity flags, as in `tmf_nostd::Flags`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct FlagsJson {
    /// All outputs valid.
    pub valid: bool,
    /// Range token from a measured range.
    pub range_used: bool,
    /// A given range was rejected (NaN, infinite, not positive).
    pub range_rejected: bool,
    /// Translation finite.
    pub translation_valid: bool,
    /// Rotation well defined.
    pub rotation_valid: bool,
    /// Pointing well defined.
    pub pointing_valid: bool,
}

/// Scalar-first components of a unit quaternion.
pub fn wxyz(q: &nalgebra::UnitQuaternion<f32>) -> [f32; 4] {
    [q.w, q.i, q.j, q.k]
}

/// Name of a modality set.
pub fn modality_name(m: ModalitySet) -> &'static str {
    match m {
        ModalitySet::Fusion => "fusion",
        ModalitySet::Visual => "visual",
        _ => "unknown",
    }
}

impl EstimateJson {
    /// Build from a crate estimate.
    pub fn new(e: &Estimate, modalities: ModalitySet) -> Self {
        let f = e.flags;
        EstimateJson {
            modalities: modality_name(modalities),
            t_m: [e.translation_m.x, e.translation_m.y, e.translation_m.z],
            q_wxyz: wxyz(&e.rotation),
            dq_wxyz: wxyz(&e.pointing),
            pointing_error_deg: e.pointing_error_rad.to_degrees(),
            flags: FlagsJson {
                valid: f.valid(),
                range_used: f.range_used,
                range_rejected: f.range_rejected,
                translation_valid: f.translation_valid,
                rotation_valid: f.rotation_valid,
                pointing_valid: f.pointing_valid,
            },
        }
    }
}

/// What `tmf infer --pose` prints: the pipeline's pose, the crop it read, the locator's estimate.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct PipelineJson {
    /// `fusion` or `visual`.
    pub modalities: &'static str,
    /// Translation `t` (m), camera frame.
    pub t_m: [f32; 3],
    /// Rotation `q`, scalar first.
    pub q_wxyz: [f32; 4],
    /// Pointing correction Δq, scalar first.
    pub dq_wxyz: [f32; 4],
    /// Angle of Δq in degrees.
    pub pointing_error_deg: f32,
    /// Target centroid (m), camera frame.
    pub centroid_m: [f32; 3],
    /// The 11 keypoints in crop pixels.
    pub keypoints_px: Vec<[f32; 2]>,
    /// RMS reprojection error of the pose solve (crop pixels).
    pub rms_px: f32,
    /// Translation, rotation and pointing valid (the pose solve succeeded).
    pub valid: bool,
    /// The crop window in sensor pixels: `[x0, y0, side]`.
    pub crop_window: [i64; 3],
    /// The distance (m) the crop was sized for.
    pub crop_distance_m: f32,
    /// That distance is the LRF range (admitted by the contention guard).
    pub range_sized: bool,
    /// The locator's own estimate on the binned frame.
    pub locator: EstimateJson,
}

impl PipelineJson {
    /// Build from a pipeline estimate.
    pub fn new(e: &tmf_nostd::pipeline::PipelineEstimate, modalities: ModalitySet) -> Self {
        let p = &e.pose;
        let v = |x: &nalgebra::Vector3<f32>| [x.x, x.y, x.z];
        PipelineJson {
            modalities: modality_name(modalities),
            t_m: v(&p.translation_m),
            q_wxyz: wxyz(&p.rotation),
            dq_wxyz: wxyz(&p.pointing),
            pointing_error_deg: p.pointing_error_rad.to_degrees(),
            centroid_m: v(&p.centroid_m),
            keypoints_px: p.keypoints_px.to_vec(),
            rms_px: p.rms_px,
            valid: p.flags.translation_valid && p.flags.rotation_valid && p.flags.pointing_valid,
            crop_window: [i64::from(e.window.x0()), i64::from(e.window.y0()), i64::from(e.window.side())],
            crop_distance_m: e.crop_distance_m,
            range_sized: e.range_sized,
            locator: EstimateJson::new(&e.locator, modalities),
        }
    }
}
