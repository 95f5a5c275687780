//! The model walk, one for both precisions: the sensor inputs ([`Frame`]), the stages a network
//! provides ([`Walk`]: embed the tokens, one encoder layer, the heads), the schedule that runs them
//! ([`forward`]: range validation, the layers with only CLS in the last one, post-processing into
//! an [`Estimate`]), each stage announced to the [`Probe`].
//!
//! Below: `config`, `output`, `probe`, `kernels`. Above: `model` (f32), `int8`, `guard`, `crop_model`.

use crate::config::*;
use crate::output::{Estimate, Flags, HeadOutputs};
use crate::probe::{Probe, Stage};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// A visible image: 8-bit grey, row-major, `IMAGE × IMAGE`.
pub type VisibleImage = [u8; PIXELS];
/// A thermal image: microbolometer counts, row-major, `IMAGE × IMAGE`.
pub type ThermalImage = [u16; PIXELS];

/// One set of sensor readings.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'f> {
    /// Visible image.
    pub visible: &'f VisibleImage,
    /// Thermal image (ignored by the visual baseline).
    pub thermal: &'f ThermalImage,
    /// LRF range in metres, `None` for a null return (ignored by the visual baseline).
    /// NaN, infinite and non-positive values are treated as a null return and flagged.
    pub range_m: Option<f32>,
}

/// The stages of a network, shared by the f32 [`crate::Model`] and the int8 [`crate::Int8Model`] and
/// the crop pose network [`crate::CropModel`]: range validation and flags, embedding, the layer
/// schedule (only CLS in the last layer), the heads; [`forward`] post-processes the full-frame
/// network's raw head outputs into an [`Estimate`].
pub(crate) trait Walk {
    type State;
    /// The raw outputs of the heads.
    type Heads;
    fn modalities(&self) -> ModalitySet;
    fn range_scale_m(&self) -> f32;
    /// Fill the residual stream with `[CLS, T_v, (T_t, T_r)]` plus embeddings.
    fn embed<P: Probe>(&self, s: &mut Self::State, frame: &Frame<'_>, range: Option<f32>, probe: &mut P);
    /// Encoder layer `l` over `tokens` keys, updating the first `queries` tokens.
    fn layer<P: Probe>(&self, s: &mut Self::State, l: usize, tokens: usize, queries: usize, probe: &mut P);
    /// The raw head outputs from the final CLS state.
    fn heads<P: Probe>(&self, s: &mut Self::State, probe: &mut P) -> Self::Heads;
}

/// Run the full-frame network `w` on `frame` (see [`Walk`]).
pub(crate) fn forward<W: Walk<Heads = HeadOutputs>, P: Probe>(w: &W, state: &mut W::State, frame: &Frame<'_>, probe: &mut P) -> Estimate {
    let (raw, flags) = encode(w, state, frame, probe);
    probe.stage(Stage::Decode);
    let est = estimate(raw, flags, w.range_scale_m());
    probe.stage(Stage::End);
    est
}

/// Validate the range, embed, run the encoder layers and the heads: the raw head outputs and the
/// range flags. The caller announces [`Stage::Decode`] and [`Stage::End`].
pub(crate) fn encode<W: Walk, P: Probe>(w: &W, state: &mut W::State, frame: &Frame<'_>, probe: &mut P) -> (W::Heads, Flags) {
    let modalities = w.modalities();
    let range = frame.range_m.filter(|r| r.is_finite() && *r > 0.0);
    let flags = Flags {
        range_used: modalities.fused() && range.is_some(),
        range_rejected: modalities.fused() && frame.range_m.is_some() && range.is_none(),
        ..Flags::default()
    };
    let tokens = modalities.tokens();
    probe.stage(Stage::Embed);
    w.embed(state, frame, range, probe);
    for l in 0..LAYERS {
        // The heads read only CLS, so the last layer needs only the CLS query.
        let queries = if l + 1 == LAYERS { 1 } else { tokens };
        probe.stage(Stage::Layer(l));
        w.layer(state, l, tokens, queries, probe);
    }
    probe.stage(Stage::Heads);
    (w.heads(state, probe), flags)
}

/// Scale the translation, normalise the quaternions, set the validity flags.
fn estimate(raw: HeadOutputs, mut flags: Flags, range_scale_m: f32) -> Estimate {
    let [tx, ty, tz] = raw.translation;
    let t = Vector3::new(tx, ty, tz) * range_scale_m;
    flags.translation_valid = t.iter().all(|v| v.is_finite());
    let (rotation, rotation_valid) = unit_quaternion(raw.rotation);
    let (pointing, pointing_valid) = unit_quaternion(raw.pointing);
    flags.rotation_valid = rotation_valid;
    flags.pointing_valid = pointing_valid;
    let pointing_error_rad = 2.0 * libm::acosf(pointing.w.clamp(-1.0, 1.0));
    Estimate { translation_m: t, rotation, pointing, pointing_error_rad, raw, flags }
}

/// Below this norm a quaternion output is treated as invalid.
const MIN_QUAT_NORM: f32 = 1e-6;

/// Normalise `[w, x, y, z]`, canonicalise to `w ≥ 0`; identity and `false` if degenerate.
fn unit_quaternion(q: [f32; 4]) -> (UnitQuaternion<f32>, bool) {
    let norm = libm::sqrtf(q.iter().fold(0.0f32, |s, v| s + v * v));
    if !(norm.is_finite() && norm > MIN_QUAT_NORM) {
        return (UnitQuaternion::identity(), false);
    }
    let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
    let [w, x, y, z] = q.map(|c| sign * c / norm);
    (UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z)), true)
}

/// Copy patch `index` (row-major over the patch grid) of `image` into `patch`, normalising each pixel.
#[inline]
pub(crate) fn gather_patch<T: Copy, U>(patch: &mut [U; PATCH_DIM], image: &[T; PIXELS], index: usize, pixel: impl Fn(T) -> U) {
    let (gy, gx) = (index / GRID, index % GRID);
    for (dy, row) in patch.chunks_exact_mut(PATCH).enumerate() {
        let start = (gy * PATCH + dy) * IMAGE + gx * PATCH;
        let src = image.get(start..start + PATCH).unwrap_or(&[]);
        for (out, &p) in row.iter_mut().zip(src) {
            *out = pixel(p);
        }
    }
}
