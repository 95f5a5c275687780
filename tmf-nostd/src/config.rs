//! Compile-time configuration of TMF-Net-S (docs/architecture.md).
//!
//! Every buffer in the crate is sized from these constants; a blob whose recorded
//! [`ModelConfig`] differs from [`COMPILED`] is rejected at load
//! ([`crate::Error::ConfigMismatch`]), and one whose [`PipelineGeometry`] differs from
//! [`COMPILED_GEOMETRY`] likewise ([`crate::Error::GeometryMismatch`]).

use serde::{Deserialize, Serialize};

/// Image side in pixels (visible and thermal are both `IMAGE × IMAGE`).
pub const IMAGE: usize = 128;
/// Pixels per image.
pub const PIXELS: usize = IMAGE * IMAGE;
/// Patch side in pixels.
pub const PATCH: usize = 16;
/// Patches per image side.
pub const GRID: usize = IMAGE / PATCH;
/// Tokens per image (`N_v = N_t`).
pub const PATCHES: usize = GRID * GRID;
/// Pixels per patch: the input width of the patch projections.
pub const PATCH_DIM: usize = PATCH * PATCH;
/// Model width `D`.
pub const DIM: usize = 64;
/// Attention heads.
pub const HEADS: usize = 4;
/// Width of one attention head.
pub const HEAD_DIM: usize = DIM / HEADS;
/// Encoder layers `L`.
pub const LAYERS: usize = 4;
/// Hidden width of the encoder MLP.
pub const MLP_HIDDEN: usize = 256;
/// Number of Gaussian Fourier frequencies in `B`; `γ(r)` has twice this many features.
pub const FOURIER: usize = 16;
/// Width of `γ(r)`.
pub const FOURIER_FEATURES: usize = 2 * FOURIER;
/// Hidden width of the range MLP (`32 → RANGE_HIDDEN → DIM`).
pub const RANGE_HIDDEN: usize = 64;
/// Hidden width of each output head (`DIM → HEAD_HIDDEN → k`).
pub const HEAD_HIDDEN: usize = 64;
/// Outputs of the translation head.
pub const TRANSLATION_OUT: usize = 3;
/// Outputs of the rotation head (a quaternion before normalisation).
pub const ROTATION_OUT: usize = 4;
/// Outputs of the pointing head (a quaternion before normalisation).
pub const POINTING_OUT: usize = 4;
/// Channels after the crop pose network's first three stem convolutions (the fourth gives `DIM`).
pub const STEM_C1: usize = 16;
/// See [`STEM_C1`].
pub const STEM_C2: usize = 32;
/// See [`STEM_C1`].
pub const STEM_C3: usize = 64;
/// Output sides of the four stride-2 stem convolutions (the input is `IMAGE`).
pub const STEM_SIDES: [usize; 4] = [IMAGE / 2, IMAGE / 4, IMAGE / 8, IMAGE / 16];
/// Keypoints the crop pose network predicts.
pub const KEYPOINT_COUNT: usize = 11;
/// Outputs of the keypoint head: `(u, v)` per keypoint, as `(px − IMAGE/2) / (IMAGE/2)`.
pub const KEYPOINT_OUT: usize = 2 * KEYPOINT_COUNT;
/// Outputs of the tie-break head: logits over the body's four z-symmetries.
pub const TIE_BREAK_OUT: usize = 4;
/// Outputs of the crop pose network's optional depth head: `ln(|c_C| / d_crop)`.
pub const DEPTH_OUT: usize = 1;
/// Tensor-name prefix of the optional depth head (its presence in a crop blob binds it).
pub const DEPTH_HEAD_PREFIX: &str = "head.depth.";
/// Learned parameters of the optional depth head (`fc1` then `fc2`, as the other heads).
///
/// ```
/// assert_eq!(tmf_nostd::config::DEPTH_HEAD_PARAMETERS, 4_225);
/// ```
pub const DEPTH_HEAD_PARAMETERS: usize = DIM * HEAD_HIDDEN + HEAD_HIDDEN + HEAD_HIDDEN * DEPTH_OUT + DEPTH_OUT;
/// Multiply-accumulates of the optional depth head.
pub const DEPTH_HEAD_MACS: usize = DIM * HEAD_HIDDEN + HEAD_HIDDEN * DEPTH_OUT;

/// `(parameters, multiply-accumulates)` of a bound crop pose network: its modality set's, plus the
/// depth head's where the blob has one.
///
/// ```
/// use tmf_nostd::config::{crop_cost, DEPTH_HEAD_PARAMETERS};
/// use tmf_nostd::ModalitySet;
/// assert_eq!(crop_cost(ModalitySet::Fusion, true).0, ModalitySet::Fusion.crop_parameters() + DEPTH_HEAD_PARAMETERS);
/// ```
pub const fn crop_cost(modalities: ModalitySet, depth_head: bool) -> (usize, usize) {
    let (p, m) = if depth_head { (DEPTH_HEAD_PARAMETERS, DEPTH_HEAD_MACS) } else { (0, 0) };
    (modalities.crop_parameters() + p, modalities.crop_macs() + m)
}
/// Longest token sequence: `[CLS, T_v, T_t, T_r]`.
pub const MAX_TOKENS: usize = 1 + 2 * PATCHES + 1;

const _: () = assert!(IMAGE.is_multiple_of(PATCH), "patches must tile the image");
const _: () = assert!(DIM.is_multiple_of(HEADS), "heads must split the width");
const _: () = assert!(MAX_TOKENS <= u8::MAX as usize + 1, "token index fits a byte");
const _: () = assert!(STEM_SIDES[3] == GRID, "the stem's output grid is the patch grid");

/// The model configuration recorded in a blob header.
///
/// ```
/// assert_eq!(tmf_nostd::config::COMPILED.dim, 64);
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ModelConfig {
    /// Image side in pixels.
    pub image: u16,
    /// Patch side in pixels.
    pub patch: u16,
    /// Model width.
    pub dim: u16,
    /// Attention heads.
    pub heads: u16,
    /// Encoder layers.
    pub layers: u16,
    /// Encoder MLP hidden width.
    pub mlp_hidden: u16,
    /// Gaussian Fourier frequencies.
    pub fourier: u16,
    /// Range MLP hidden width.
    pub range_hidden: u16,
    /// Output head hidden width.
    pub head_hidden: u16,
}

/// The configuration this build of the crate runs.
pub const COMPILED: ModelConfig = ModelConfig {
    image: IMAGE as u16,
    patch: PATCH as u16,
    dim: DIM as u16,
    heads: HEADS as u16,
    layers: LAYERS as u16,
    mlp_hidden: MLP_HIDDEN as u16,
    fourier: FOURIER as u16,
    range_hidden: RANGE_HIDDEN as u16,
    head_hidden: HEAD_HIDDEN as u16,
};

/// Side of the square sensor frame the pipeline runs on (pixels): the locator reads it binned 4×4 to
/// `IMAGE`, the pose network a crop of it resampled to `IMAGE`.
pub const SENSOR_PX: usize = 512;
/// Focal length of the sensor frame (pixels): `≈ 256 / tan 15°` (30° field of view; the simulator's
/// exact value, 955.40501, is one part in a million away).
pub const SENSOR_FOCAL_PX: f32 = 955.404_1;
/// Object-space side of a crop (m): the antenna tips lie 0.73 m from the centroid, the rest is margin
/// for locator error.
pub const CROP_EXTENT_M: f32 = 1.8;

/// The pipeline geometry a network was trained for, recorded in its blob header: the sensor frame
/// and the object-space extent a crop is sized for (a pose network's crop spans
/// `focal_px · crop_extent_m / depth` sensor pixels, resampled to `IMAGE`). A blob whose geometry
/// differs from [`COMPILED_GEOMETRY`] is rejected at load ([`crate::Error::GeometryMismatch`]): a
/// pose network trained for another crop scale, or a locator for another sensor, would run and be
/// wrong.
///
/// ```
/// use tmf_nostd::config::COMPILED_GEOMETRY;
/// assert_eq!(COMPILED_GEOMETRY.sensor_px, 512);
/// assert_eq!(COMPILED_GEOMETRY.crop_extent_m, 1.8);
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PipelineGeometry {
    /// Side of the square sensor frame (pixels).
    pub sensor_px: u16,
    /// Focal length of the sensor frame (pixels).
    pub focal_px: f32,
    /// Object-space side a crop is sized for (m).
    pub crop_extent_m: f32,
}

/// The pipeline geometry this build of the crate runs.
pub const COMPILED_GEOMETRY: PipelineGeometry =
    PipelineGeometry { sensor_px: SENSOR_PX as u16, focal_px: SENSOR_FOCAL_PX, crop_extent_m: CROP_EXTENT_M };

/// Parameters of a linear layer `i → o` with bias.
const fn linear(i: usize, o: usize) -> usize {
    i * o + o
}

/// Which network of the pipeline a blob holds; recorded in the blob, checked when it is bound.
///
/// ```
/// use tmf_nostd::config::Stage;
/// assert_ne!(Stage::FullFrame, Stage::Crop);
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Stage {
    /// The full-frame network ([`crate::Model`], [`crate::Int8Model`]): 16-px patches of the whole
    /// (binned) frame; translation, rotation and pointing heads. The pipeline's locator.
    FullFrame,
    /// The crop pose network ([`crate::CropModel`]): convolutional visible stem; keypoint and
    /// tie-break heads.
    Crop,
}

/// Which sensors a model consumes; recorded in the blob.
///
/// ```
/// use tmf_nostd::ModalitySet;
/// assert_eq!(ModalitySet::Fusion.tokens(), 130);
/// assert_eq!(ModalitySet::Visual.tokens(), 65);
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum ModalitySet {
    /// TMF-Net: `[CLS, T_v, T_t, T_r]`.
    Fusion,
    /// The visual baseline: `[CLS, T_v]`.
    Visual,
}

impl ModalitySet {
    /// Whether the thermal tokens and the range token are part of the sequence.
    pub const fn fused(self) -> bool {
        matches!(self, ModalitySet::Fusion)
    }

    /// Sequence length.
    pub const fn tokens(self) -> usize {
        if self.fused() {
            MAX_TOKENS
        } else {
            1 + PATCHES
        }
    }

    /// Rows of the modality-embedding table: CLS, visible, and (fusion) thermal, range.
    pub const fn modality_rows(self) -> usize {
        if self.fused() {
            4
        } else {
            2
        }
    }

    /// Learned parameters of a model with this modality set.
    ///
    /// ```
    /// use tmf_nostd::ModalitySet;
    /// assert!(ModalitySet::Fusion.parameters() <= 500_000);
    /// ```
    pub const fn parameters(self) -> usize {
        let patch = linear(PATCH_DIM, DIM);
        let layer = 2 * DIM // ln1
            + 4 * linear(DIM, DIM) // q, k, v, out
            + 2 * DIM // ln2
            + linear(DIM, MLP_HIDDEN)
            + linear(MLP_HIDDEN, DIM);
        let heads = 3 * linear(DIM, HEAD_HIDDEN)
            + linear(HEAD_HIDDEN, TRANSLATION_OUT)
            + linear(HEAD_HIDDEN, ROTATION_OUT)
            + linear(HEAD_HIDDEN, POINTING_OUT);
        let common = patch
            + DIM // cls
            + self.tokens() * DIM // positions
            + self.modality_rows() * DIM
            + LAYERS * layer
            + 2 * DIM // final norm
            + heads;
        if self.fused() {
            common
                + patch
                + linear(FOURIER_FEATURES, RANGE_HIDDEN)
                + linear(RANGE_HIDDEN, DIM)
                + DIM // null range token
        } else {
            common
        }
    }

    /// Multiply-accumulates of one forward pass as this crate computes it
    /// (K and V for every token in every layer; queries, projections and MLP
    /// for every token except in the last layer, where only CLS is needed).
    ///
    /// ```
    /// use tmf_nostd::ModalitySet;
    /// assert!(ModalitySet::Fusion.macs() <= 50_000_000);
    /// ```
    pub const fn macs(self) -> usize {
        let n = self.tokens();
        let images = if self.fused() { 2 } else { 1 };
        let tokenise = images * PATCHES * PATCH_DIM * DIM;
        let range = if self.fused() {
            FOURIER_FEATURES * RANGE_HIDDEN + RANGE_HIDDEN * DIM
        } else {
            0
        };
        let kv = n * 2 * DIM * DIM;
        // Per query: q projection, scores, weighted values, output projection, MLP.
        let per_query = DIM * DIM + 2 * n * DIM + DIM * DIM + 2 * DIM * MLP_HIDDEN;
        let encoder = LAYERS * kv + ((LAYERS - 1) * n + 1) * per_query;
        let heads = 3 * DIM * HEAD_HIDDEN
            + HEAD_HIDDEN * (TRANSLATION_OUT + ROTATION_OUT + POINTING_OUT);
        tokenise + range + encoder + heads
    }

    /// Learned parameters of the crop pose network with this modality set (a convolutional visible
    /// stem in place of the visible patch projection; keypoint and tie-break heads), without the
    /// optional depth head ([`DEPTH_OUT`]: `linear(DIM, HEAD_HIDDEN) + linear(HEAD_HIDDEN, 1)` more).
    ///
    /// ```
    /// use tmf_nostd::ModalitySet;
    /// assert_eq!(ModalitySet::Fusion.crop_parameters(), 301_722); // = training/tmf_net.py CropPoseNet
    /// assert!(ModalitySet::Fusion.crop_parameters() <= 500_000);
    /// ```
    pub const fn crop_parameters(self) -> usize {
        let full_heads = 3 * linear(DIM, HEAD_HIDDEN)
            + linear(HEAD_HIDDEN, TRANSLATION_OUT)
            + linear(HEAD_HIDDEN, ROTATION_OUT)
            + linear(HEAD_HIDDEN, POINTING_OUT);
        let crop_heads = 2 * linear(DIM, HEAD_HIDDEN) + linear(HEAD_HIDDEN, KEYPOINT_OUT) + linear(HEAD_HIDDEN, TIE_BREAK_OUT);
        self.parameters() - linear(PATCH_DIM, DIM) - full_heads + stem_parameters() + crop_heads
    }

    /// Multiply-accumulates of one forward pass of the crop pose network, as this crate computes it.
    ///
    /// ```
    /// use tmf_nostd::ModalitySet;
    /// assert!(ModalitySet::Fusion.crop_macs() <= 50_000_000);
    /// ```
    pub const fn crop_macs(self) -> usize {
        let full_heads = HEAD_HIDDEN * (TRANSLATION_OUT + ROTATION_OUT + POINTING_OUT) + 3 * DIM * HEAD_HIDDEN;
        let crop_heads = 2 * DIM * HEAD_HIDDEN + HEAD_HIDDEN * (KEYPOINT_OUT + TIE_BREAK_OUT);
        self.macs() - PATCHES * PATCH_DIM * DIM - full_heads + stem_macs() + crop_heads
    }
}

/// Parameters of one 3×3 convolution `i → o` with bias.
const fn conv3x3(i: usize, o: usize) -> usize {
    9 * i * o + o
}

/// Parameters of the visible stem.
const fn stem_parameters() -> usize {
    conv3x3(1, STEM_C1) + conv3x3(STEM_C1, STEM_C2) + conv3x3(STEM_C2, STEM_C3) + conv3x3(STEM_C3, DIM)
}

/// Multiply-accumulates of the visible stem: per output pixel `9 · C_in · C_out` (zero-padding
/// taps are skipped, so this is an upper bound by the border's share).
const fn stem_macs() -> usize {
    let [s1, s2, s3, s4] = STEM_SIDES;
    9 * (s1 * s1 * STEM_C1 + s2 * s2 * STEM_C1 * STEM_C2 + s3 * s3 * STEM_C2 * STEM_C3 + s4 * s4 * STEM_C3 * DIM)
}
