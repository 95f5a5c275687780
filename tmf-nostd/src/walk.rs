//! The model walk, one for both precisions: the sensor inputs ([`Frame`]), the stages a network
//! provides ([`Walk`]: embed the tokens, one encoder layer, the heads), the schedule that runs them
//! ([`forward`]: range validation, the layers with only CLS in the last one, post-processing into
//! an [`Estimate`]), and the attention observer.
//!
//! Below: `config`, `output`, `kernels`. Above: `model` (f32), `int8`, `guard`, `crop_model`.

use crate::config::*;
use crate::output::{Estimate, Flags, HeadOutputs};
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

/// Receives the attention weights of the forward pass (for attention rollout on the host).
///
/// The unit type `()` observes nothing; with it the calls compile away.
///
/// ```
/// struct Count(usize);
/// impl tmf_nostd::AttentionObserver for Count {
///     fn attention(&mut self, _layer: usize, _head: usize, _query: usize, weights: &[f32]) {
///         self.0 += weights.len();
///     }
/// }
/// ```
pub trait AttentionObserver {
    /// The softmax weights of query token `query` over all keys, for one layer and head.
    /// In the last layer only the CLS query (`query == 0`) is computed and reported.
    fn attention(&mut self, layer: usize, head: usize, query: usize, weights: &[f32]);

    /// The int8 path's weights as Q15 integers (`weight = q15 / 2^15`). The default
    /// converts them to f32 (outside the integer datapath) and calls [`Self::attention`],
    /// so an observer written for the f32 model sees the int8 model the same way.
    fn attention_q15(&mut self, layer: usize, head: usize, query: usize, weights_q15: &[i32]) {
        let mut w = [0.0f32; MAX_TOKENS];
        for (o, &q) in w.iter_mut().zip(weights_q15) {
            *o = q as f32 * (1.0 / 32768.0);
        }
        self.attention(layer, head, query, w.get(..weights_q15.len()).unwrap_or(&[]));
    }
}

impl AttentionObserver for () {
    #[inline(always)]
    fn attention(&mut self, _: usize, _: usize, _: usize, _: &[f32]) {}
    #[inline(always)]
    fn attention_q15(&mut self, _: usize, _: usize, _: usize, _: &[i32]) {}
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
    fn embed(&self, s: &mut Self::State, frame: &Frame<'_>, range: Option<f32>);
    /// Encoder layer `l` over `tokens` keys, updating the first `queries` tokens.
    fn layer<O: AttentionObserver>(&self, s: &mut Self::State, l: usize, tokens: usize, queries: usize, observer: &mut O);
    /// The raw head outputs from the final CLS state.
    fn heads(&self, s: &mut Self::State) -> Self::Heads;
}

/// Run the full-frame network `w` on `frame` (see [`Walk`]).
pub(crate) fn forward<W: Walk<Heads = HeadOutputs>, O: AttentionObserver>(w: &W, state: &mut W::State, frame: &Frame<'_>, observer: &mut O) -> Estimate {
    let (raw, flags) = encode(w, state, frame, observer);
    estimate(raw, flags, w.range_scale_m())
}

/// Validate the range, embed, run the encoder layers and the heads: the raw head outputs and the
/// range flags.
pub(crate) fn encode<W: Walk, O: AttentionObserver>(w: &W, state: &mut W::State, frame: &Frame<'_>, observer: &mut O) -> (W::Heads, Flags) {
    let modalities = w.modalities();
    let range = frame.range_m.filter(|r| r.is_finite() && *r > 0.0);
    let flags = Flags {
        range_used: modalities.fused() && range.is_some(),
        range_rejected: modalities.fused() && frame.range_m.is_some() && range.is_none(),
        ..Flags::default()
    };
    let tokens = modalities.tokens();
    w.embed(state, frame, range);
    for l in 0..LAYERS {
        // The heads read only CLS, so the last layer needs only the CLS query.
        let queries = if l + 1 == LAYERS { 1 } else { tokens };
        w.layer(state, l, tokens, queries, observer);
    }
    (w.heads(state), flags)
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
