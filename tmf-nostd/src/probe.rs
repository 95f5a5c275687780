//! What a forward pass shows a host at named points ([`Probe`]): the stage it is entering
//! ([`Stage`], both precisions), the attention weights (both precisions) and, for the f32 networks,
//! the activation rows at every linear layer's input and output, every LayerNorm's output and the
//! residual stream ([`Site`]). The host's attention rollout, int8 calibration and stage benches are
//! probes; flight code passes `()`, with which every call compiles away.
//!
//! Below: `config`. Above: `walk` and the networks of both precisions.

use crate::config::MAX_TOKENS;

/// Sees a forward pass at named points. Every method has an empty default, so a probe implements
/// only what it reads.
///
/// ```
/// use tmf_nostd::probe::{Probe, Stage};
/// /// Counts the encoder layers a pass runs.
/// struct Layers(usize);
/// impl Probe for Layers {
///     fn stage(&mut self, stage: Stage) {
///         if let Stage::Layer(_) = stage {
///             self.0 += 1;
///         }
///     }
/// }
/// ```
pub trait Probe {
    /// Whether the f32 networks report activation rows to [`Probe::activation`]. A constant, so
    /// that in a pass without it the gathering (the stem's taps, say) compiles away.
    const ACTIVATIONS: bool = false;

    /// The pass is about to run `stage`.
    #[inline(always)]
    fn stage(&mut self, _stage: Stage) {}

    /// The softmax weights of query token `query` over all keys, for one layer and head.
    /// In the last layer only the CLS query (`query == 0`) is computed and reported.
    #[inline(always)]
    fn attention(&mut self, _layer: usize, _head: usize, _query: usize, _weights: &[f32]) {}

    /// The int8 path's weights as Q15 integers (`weight = q15 / 2^15`). The default converts
    /// them to f32 (outside the integer datapath) and calls [`Self::attention`], so a probe
    /// written for the f32 model sees the int8 model the same way.
    fn attention_q15(&mut self, layer: usize, head: usize, query: usize, weights_q15: &[i32]) {
        let mut w = [0.0f32; MAX_TOKENS];
        for (o, &q) in w.iter_mut().zip(weights_q15) {
            *o = q as f32 * (1.0 / 32768.0);
        }
        self.attention(layer, head, query, w.get(..weights_q15.len()).unwrap_or(&[]));
    }

    /// One row of f32 values at `site`: one token's (one stem pixel's for the stem), in the order
    /// the pass computes them. Called only where [`Probe::ACTIVATIONS`] is set.
    #[inline(always)]
    fn activation(&mut self, _site: Site, _row: &[f32]) {}
}

/// Sees nothing.
impl Probe for () {
    #[inline(always)]
    fn attention_q15(&mut self, _: usize, _: usize, _: usize, _: &[i32]) {}
}

/// A stage of a forward pass, reported on entry: `Embed`, `Layer(0)` … `Layer(LAYERS − 1)`, `Heads`,
/// `Decode` (the estimate from the raw head outputs: quaternion normalisation, or the crop pose
/// network's keypoint pose solve), then `End` once the pass is done.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Stage {
    /// The tokens and their embeddings (the visible stem, on the crop pose network).
    Embed,
    /// Encoder layer `l` (in the last one, only the CLS query).
    Layer(usize),
    /// The final LayerNorm of CLS and the heads.
    Heads,
    /// The estimate from the raw head outputs.
    Decode,
    /// The pass is over.
    End,
}

/// A point of the f32 pass at which [`Probe::activation`] sees rows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Site {
    /// The rows a linear layer reads (the stem: each output pixel's gathered `[ky, kx, in]` taps,
    /// zero outside the map).
    Input(LinearId),
    /// The rows a linear layer writes, before any GELU.
    Output(LinearId),
    /// LayerNorm 1 of layer `l`, once per token (the queries' own recomputation is not reported).
    Ln1(usize),
    /// LayerNorm 2 of layer `l`.
    Ln2(usize),
    /// The final LayerNorm of CLS.
    FinalNorm,
    /// A token of the residual stream, after the embeddings and after each sub-layer updates it.
    Residual,
}

/// A linear layer of a network. `Display` gives the blob's tensor base name (`layers.0.attn.q`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum LinearId {
    /// The full-frame network's visible patch projection.
    VisibleProj,
    /// The thermal patch projection.
    ThermalProj,
    /// The range MLP's first layer (its input is the Fourier encoding `γ(r̃)`).
    RangeFc1,
    /// The range MLP's second layer.
    RangeFc2,
    /// Convolution `l` (0–3) of the crop pose network's visible stem.
    Stem(usize),
    /// Query projection of layer `l`.
    Q(usize),
    /// Key projection of layer `l`.
    K(usize),
    /// Value projection of layer `l`.
    V(usize),
    /// Attention output projection of layer `l` (its input is the attention context).
    Out(usize),
    /// First MLP layer of layer `l`.
    Fc1(usize),
    /// Second MLP layer of layer `l`.
    Fc2(usize),
    /// A head's first layer.
    HeadFc1(HeadId),
    /// A head's second layer.
    HeadFc2(HeadId),
}

/// A head of a network. `Display` gives its blob name (`tie_break`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum HeadId {
    /// Full-frame network: translation.
    Translation,
    /// Full-frame network: rotation.
    Rotation,
    /// Full-frame network: pointing correction.
    Pointing,
    /// Crop pose network: the keypoints.
    Keypoints,
    /// Crop pose network: the symmetry tie-break.
    TieBreak,
    /// Crop pose network: the depth head.
    Depth,
}

impl core::fmt::Display for HeadId {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            HeadId::Translation => "translation",
            HeadId::Rotation => "rotation",
            HeadId::Pointing => "pointing",
            HeadId::Keypoints => "keypoints",
            HeadId::TieBreak => "tie_break",
            HeadId::Depth => "depth",
        })
    }
}

impl core::fmt::Display for LinearId {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            LinearId::VisibleProj => f.write_str("visible.proj"),
            LinearId::ThermalProj => f.write_str("thermal.proj"),
            LinearId::RangeFc1 => f.write_str("range.fc1"),
            LinearId::RangeFc2 => f.write_str("range.fc2"),
            LinearId::Stem(l) => write!(f, "visible.stem.{l}"),
            LinearId::Q(l) => write!(f, "layers.{l}.attn.q"),
            LinearId::K(l) => write!(f, "layers.{l}.attn.k"),
            LinearId::V(l) => write!(f, "layers.{l}.attn.v"),
            LinearId::Out(l) => write!(f, "layers.{l}.attn.out"),
            LinearId::Fc1(l) => write!(f, "layers.{l}.mlp.fc1"),
            LinearId::Fc2(l) => write!(f, "layers.{l}.mlp.fc2"),
            LinearId::HeadFc1(h) => write!(f, "head.{h}.fc1"),
            LinearId::HeadFc2(h) => write!(f, "head.{h}.fc2"),
        }
    }
}

/// Report each row of `rows` at `site`, where the probe reads activations.
#[inline(always)]
pub(crate) fn rows<P: Probe, const N: usize>(probe: &mut P, site: Site, rows: &[[f32; N]]) {
    if P::ACTIVATIONS {
        for r in rows {
            probe.activation(site, r);
        }
    }
}
