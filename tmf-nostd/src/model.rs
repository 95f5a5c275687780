//! The f32 model: a checked blob bound to the compiled configuration, and its stages (token
//! embedding, encoder layers, heads) for the shared walk in [`crate::walk`].

use crate::blob::{Blob, Normalisation};
use crate::config::*;
use crate::error::Error;
use crate::guard::{forward_guarded, RangeGuard};
use crate::kernels::{add_assign, attention_context_rows, attention_scores_rows, gelu, layer_norm, layer_norm_rows, linear, linear_rows, softmax_rows, store_key_column, TOKEN_BLOCK};
use crate::output::{Estimate, HeadOutputs};
use crate::state::RunState;
use crate::weights::{FusionWeights, Head, Layer, Linear, Norm, RangeEncoder, Weights};
use crate::probe::{self, HeadId, LinearId, Probe, Site};
use crate::walk::{forward, gather_patch, Frame, Walk};

/// A loaded model. Construction validates the blob completely; after that, inference
/// cannot fail or panic (no-panic-after-check contract).
///
/// ```
/// use tmf_nostd::{Error, Frame, Model, RunState};
/// #[repr(C, align(16))] // tensors are viewed in place: the blob must be 16-byte aligned
/// struct Aligned<T: ?Sized>(T);
/// static BLOB: &Aligned<[u8]> =
///     &Aligned(*include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/blobs/fusion-random.f32.postcard")));
///
/// let model = Model::new_checked(&BLOB.0)?;
/// let mut state = Box::new(RunState::new()); // 114 592 bytes: keep it off a small stack
/// let (visible, thermal) = ([90u8; tmf_nostd::PIXELS], [5000u16; tmf_nostd::PIXELS]);
/// let est = model.infer(&mut state, &Frame { visible: &visible, thermal: &thermal, range_m: Some(8.0) });
/// assert!(est.flags.valid() && est.flags.range_used);
/// // A NaN range is a null return, flagged; the estimate is still made from the images.
/// let est = model.infer(&mut state, &Frame { visible: &visible, thermal: &thermal, range_m: Some(f32::NAN) });
/// assert!(est.flags.range_rejected && !est.flags.range_used);
/// // An int8 blob is a typed error here (`Int8Model` binds it), never a misread.
/// static INT8: &Aligned<[u8]> =
///     &Aligned(*include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/blobs/fusion-random.int8.postcard")));
/// assert_eq!(Model::new_checked(&INT8.0).err(), Some(Error::WrongPrecision));
/// # Ok::<(), Error>(())
/// ```
#[derive(Clone, Copy, Debug)]
pub struct Model<'a> {
    weights: Weights<'a>,
    modalities: ModalitySet,
    input_norm: Normalisation,
}

/// `√HEAD_DIM`, found at compile time (HEAD_DIM must be a perfect square).
const SQRT_HEAD_DIM: usize = {
    let mut r = 1;
    while r * r < HEAD_DIM {
        r += 1;
    }
    r
};
const _: () = assert!(SQRT_HEAD_DIM * SQRT_HEAD_DIM == HEAD_DIM, "HEAD_DIM must be a perfect square");
/// Query scale `1 / √HEAD_DIM` (exactly 0.25 for the shipped configuration).
const SCALE: f32 = 1.0 / SQRT_HEAD_DIM as f32;

impl<'a> Model<'a> {
    /// Validate `blob` (structure, checksums, configuration, every tensor) and bind it.
    /// The buffer must be 16-byte aligned; tensors are then read in place.
    pub fn new_checked(blob: &'a [u8]) -> Result<Self, Error> {
        Self::from_blob(&Blob::parse(blob)?)
    }

    /// Bind an already parsed blob ([`Error::WrongPrecision`] for an int8 one: check
    /// [`Blob::precision`] first to choose the model type after a single parse).
    pub fn from_blob(blob: &Blob<'a>) -> Result<Self, Error> {
        let weights = Weights::bind(blob)?;
        let header = blob.info();
        Ok(Model { weights, modalities: header.modalities, input_norm: header.norm })
    }

    /// Which sensors this model consumes.
    pub fn modalities(&self) -> ModalitySet {
        self.modalities
    }

    /// The blob's input normalisation.
    pub fn normalisation(&self) -> &Normalisation {
        &self.input_norm
    }

    /// The bound weights.
    pub fn weights(&self) -> &Weights<'a> {
        &self.weights
    }

    /// Run one forward pass.
    pub fn infer(&self, state: &mut RunState, frame: &Frame<'_>) -> Estimate {
        self.infer_probed(state, frame, &mut ())
    }

    /// Run the model behind the modality-contention guard ([`crate::guard`]): two passes
    /// when a usable range is present, and the range is dropped if it contradicts the images.
    pub fn infer_guarded(&self, state: &mut RunState, frame: &Frame<'_>, guard: &RangeGuard) -> Estimate {
        forward_guarded(self, state, frame, guard)
    }

    /// Run one forward pass, showing `probe` its stages, attention rows and (where the probe reads
    /// them) activations.
    pub fn infer_probed<P: Probe>(&self, state: &mut RunState, frame: &Frame<'_>, probe: &mut P) -> Estimate {
        forward(self, state, frame, probe)
    }

    /// Fill `state.x[..tokens]` with `[CLS, T_v, (T_t, T_r)]` plus positional and modality embeddings.
    fn embed_tokens<P: Probe>(&self, s: &mut RunState, frame: &Frame<'_>, range: Option<f32>, probe: &mut P) {
        let w = &self.weights;
        let n = &self.input_norm;
        embed_cls(w.cls, w.pos, w.modality, s);
        let visible = |p: u8| (p as f32 / 255.0 - n.visible_mean) / n.visible_std;
        let RunState { x, patch, .. } = s;
        let proj = (&w.visible, LinearId::VisibleProj);
        embed_image(proj, frame.visible, visible, w.modality.get(1), w.pos, patch, x, 1, probe);
        if let Some(fusion) = &w.fusion {
            embed_fusion(fusion, n, w.pos, w.modality, s, frame, range, probe);
        }
        report_residual(s, self.modalities.tokens(), probe);
    }

    fn raw_heads<P: Probe>(&self, s: &mut RunState, probe: &mut P) -> HeadOutputs {
        let w = &self.weights;
        final_norm(&w.norm, self.input_norm.layernorm_eps, s, probe);
        let RunState { h: [h, ..], small, .. } = s;
        HeadOutputs {
            translation: head(&w.translation, HeadId::Translation, h, small, probe),
            rotation: head(&w.rotation, HeadId::Rotation, h, small, probe),
            pointing: head(&w.pointing, HeadId::Pointing, h, small, probe),
        }
    }
}

impl Walk for Model<'_> {
    type State = RunState;

    fn modalities(&self) -> ModalitySet {
        self.modalities
    }

    fn range_scale_m(&self) -> f32 {
        self.input_norm.range_scale_m
    }

    fn embed<P: Probe>(&self, s: &mut RunState, frame: &Frame<'_>, range: Option<f32>, probe: &mut P) {
        self.embed_tokens(s, frame, range, probe)
    }

    fn layer<P: Probe>(&self, s: &mut RunState, l: usize, tokens: usize, queries: usize, probe: &mut P) {
        if let Some(layer) = self.weights.layers.get(l) {
            encoder_layer(layer, self.input_norm.layernorm_eps, s, l, tokens, queries, probe);
        }
    }

    type Heads = HeadOutputs;

    fn heads<P: Probe>(&self, s: &mut RunState, probe: &mut P) -> HeadOutputs {
        self.raw_heads(s, probe)
    }
}

/// Token 0: CLS plus its positional and modality embeddings.
pub(crate) fn embed_cls(cls: &[f32; DIM], pos: &[[f32; DIM]], modality: &[[f32; DIM]], s: &mut RunState) {
    if let (Some(x0), Some(p), Some(m)) = (s.x.first_mut(), pos.first(), modality.first()) {
        *x0 = *cls;
        add_assign(x0, p);
        add_assign(x0, m);
    }
}

/// The fusion tokens after the visible ones: `T_t` (thermal patch projection) and `T_r` (the Fourier
/// range encoding, or the learned null token without a usable range), with their embeddings.
#[allow(clippy::too_many_arguments)]
pub(crate) fn embed_fusion<P: Probe>(
    fusion: &FusionWeights<'_>,
    n: &Normalisation,
    pos: &[[f32; DIM]],
    modality: &[[f32; DIM]],
    s: &mut RunState,
    frame: &Frame<'_>,
    range: Option<f32>,
    probe: &mut P,
) {
    let RunState { x, patch, gamma, small, .. } = s;
    let thermal = |c: u16| (c as f32 / n.thermal_full_scale - n.thermal_mean) / n.thermal_std;
    let proj = (&fusion.thermal, LinearId::ThermalProj);
    embed_image(proj, frame.thermal, thermal, modality.get(2), pos, patch, x, 1 + PATCHES, probe);
    let slot = 1 + 2 * PATCHES;
    if let (Some(x), Some(p)) = (x.get_mut(slot), pos.get(slot)) {
        let enc = &fusion.range;
        match range {
            Some(r) => range_encoding(enc, r / n.range_scale_m, gamma, small, x, probe),
            None => *x = *enc.null,
        }
        add_assign(x, p);
        if let Some(m) = modality.get(3) {
            add_assign(x, m);
        }
    }
}

/// One pre-LN encoder layer over `tokens` keys, updating the first `queries` tokens.
pub(crate) fn encoder_layer<P: Probe>(
    layer: &Layer<'_>,
    eps: f32,
    s: &mut RunState,
    l: usize,
    tokens: usize,
    queries: usize,
    probe: &mut P,
) {
    // Keys and values of every token, then the queries, each `TOKEN_BLOCK` tokens at a time
    // (the rest one by one): a block shares every weight load, and no output's operations
    // change. Each query reads only its own row of x (plus K, V computed first), so the
    // residual stream is updated in place, block by block.
    for (start, whole) in blocks(tokens) {
        if whole {
            key_values::<TOKEN_BLOCK, P>(layer, eps, l, s, start, probe);
        } else {
            key_values::<1, P>(layer, eps, l, s, start, probe);
        }
    }
    for (start, whole) in blocks(queries) {
        if whole {
            query_block::<TOKEN_BLOCK, P>(layer, eps, l, tokens, s, start, probe);
        } else {
            query_block::<1, P>(layer, eps, l, tokens, s, start, probe);
        }
    }
}

/// The final LayerNorm of the CLS state into `s.h[0]`, which the heads then read.
pub(crate) fn final_norm<P: Probe>(norm: &Norm<'_>, eps: f32, s: &mut RunState, probe: &mut P) {
    let RunState { x, h: [h, ..], .. } = s;
    if let Some(cls) = x.first() {
        layer_norm(norm, eps, cls, h);
        probe::rows(probe, Site::FinalNorm, core::slice::from_ref(h));
    }
}

/// Report the first `tokens` rows of the residual stream.
#[inline(always)]
pub(crate) fn report_residual<P: Probe>(s: &RunState, tokens: usize, probe: &mut P) {
    probe::rows(probe, Site::Residual, s.x.get(..tokens).unwrap_or(&[]));
}

/// Tokens `first .. first + PATCHES`: the patch projection of `image` (each pixel mapped by
/// `pixel`) plus positional and modality embeddings, `TOKEN_BLOCK` patches at a time.
#[allow(clippy::too_many_arguments)]
pub(crate) fn embed_image<T: Copy, P: Probe>(
    (proj, id): (&Linear<'_, PATCH_DIM, DIM>, LinearId),
    image: &[T; PIXELS],
    pixel: impl Fn(T) -> f32,
    modality: Option<&[f32; DIM]>,
    pos: &[[f32; DIM]],
    patch: &mut [[f32; PATCH_DIM]; TOKEN_BLOCK],
    x: &mut [[f32; DIM]; MAX_TOKENS],
    first: usize,
    probe: &mut P,
) {
    let xs = x.get_mut(first..first + PATCHES).unwrap_or(&mut []);
    let ps = pos.get(first..first + PATCHES).unwrap_or(&[]);
    for (b, (xb, pb)) in xs.chunks_exact_mut(TOKEN_BLOCK).zip(ps.chunks_exact(TOKEN_BLOCK)).enumerate() {
        for (r, pr) in patch.iter_mut().enumerate() {
            gather_patch(pr, image, b * TOKEN_BLOCK + r, &pixel);
        }
        if let Ok(xb) = <&mut [[f32; DIM]; TOKEN_BLOCK]>::try_from(xb) {
            probe::rows(probe, Site::Input(id), patch);
            linear_rows(proj, patch, xb);
            probe::rows(probe, Site::Output(id), xb);
            for (xr, p) in xb.iter_mut().zip(pb) {
                add_assign(xr, p);
                if let Some(m) = modality {
                    add_assign(xr, m);
                }
            }
        }
    }
}

const _: () = assert!(PATCHES.is_multiple_of(TOKEN_BLOCK), "image tokens come in whole blocks");

/// How `0..n` is cut into work: `(start, true)` for each whole block of `TOKEN_BLOCK` rows, then
/// `(i, false)` for each remaining row.
fn blocks(n: usize) -> impl Iterator<Item = (usize, bool)> {
    let whole = n - n % TOKEN_BLOCK;
    (0..whole).step_by(TOKEN_BLOCK).map(|start| (start, true)).chain((whole..n).map(|i| (i, false)))
}

/// LayerNorm 1, key and value of the `R` tokens from `start` into `kt` and `v`.
#[inline]
fn key_values<const R: usize, P: Probe>(layer: &Layer<'_>, eps: f32, l: usize, s: &mut RunState, start: usize, probe: &mut P) {
    let RunState { x, kt, v, h, proj, .. } = s;
    let (Some(hb), Some(pb)) = (h.first_chunk_mut::<R>(), proj.first_chunk_mut::<R>()) else { return };
    let Some(Ok(vb)) = v.get_mut(start..start + R).map(<&mut [[f32; DIM]; R]>::try_from) else { return };
    let Some(Ok(xb)) = x.get(start..start + R).map(<&[[f32; DIM]; R]>::try_from) else { return };
    layer_norm_rows(&layer.ln1, eps, xb, hb);
    for site in [Site::Ln1(l), Site::Input(LinearId::K(l)), Site::Input(LinearId::V(l))] {
        probe::rows(probe, site, hb);
    }
    // `proj` is free until the queries start: it holds the keys on their way into `kt`.
    linear_rows(&layer.k, hb, pb);
    probe::rows(probe, Site::Output(LinearId::K(l)), pb);
    for (j, key) in pb.iter().enumerate() {
        store_key_column(kt, start + j, key);
    }
    linear_rows(&layer.v, hb, vb);
    probe::rows(probe, Site::Output(LinearId::V(l)), vb);
}

/// Attention and MLP of the `R` query tokens from `start`, updating their rows of `x`.
#[inline]
fn query_block<const R: usize, P: Probe>(
    layer: &Layer<'_>,
    eps: f32,
    l: usize,
    tokens: usize,
    s: &mut RunState,
    start: usize,
    probe: &mut P,
) {
    let RunState { x, kt, v, scores, h, q, ctx, proj, hidden, .. } = s;
    let (Some(hb), Some(qb), Some(cb), Some(pb), Some(fb)) = (
        h.first_chunk_mut::<R>(),
        q.first_chunk_mut::<R>(),
        ctx.first_chunk_mut::<R>(),
        proj.first_chunk_mut::<R>(),
        hidden.first_chunk_mut::<R>(),
    ) else {
        return;
    };
    let Some(Ok(xb)) = x.get_mut(start..start + R).map(<&mut [[f32; DIM]; R]>::try_from) else { return };
    layer_norm_rows(&layer.ln1, eps, xb, hb);
    probe::rows(probe, Site::Input(LinearId::Q(l)), hb);
    linear_rows(&layer.q, hb, qb);
    probe::rows(probe, Site::Output(LinearId::Q(l)), qb);
    let Some(sb) = scores.first_chunk_mut::<R>() else { return };
    let (kt_heads, _) = kt.as_chunks::<HEAD_DIM>();
    for (head, kh) in kt_heads.iter().enumerate() {
        let cols = head * HEAD_DIM..(head + 1) * HEAD_DIM;
        let qh: [[f32; HEAD_DIM]; R] = core::array::from_fn(|r| {
            let q = qb.get(r).and_then(|q| q.get(cols.clone()));
            q.and_then(|q| <[f32; HEAD_DIM]>::try_from(q).ok()).unwrap_or([0.0; HEAD_DIM])
        });
        attention_scores_rows(&qh, kh, SCALE, sb, tokens);
        softmax_rows(sb, tokens);
        for (r, row) in sb.iter().enumerate() {
            probe.attention(l, head, start + r, row.get(..tokens).unwrap_or(&[]));
        }
        for (ci, ch) in cb.iter_mut().zip(attention_context_rows(sb, tokens, v, head)) {
            for (c, x) in ci.get_mut(cols.clone()).unwrap_or(&mut []).iter_mut().zip(ch) {
                *c = x;
            }
        }
    }
    probe::rows(probe, Site::Input(LinearId::Out(l)), cb);
    linear_rows(&layer.out, cb, pb);
    probe::rows(probe, Site::Output(LinearId::Out(l)), pb);
    for (xi, pi) in xb.iter_mut().zip(pb.iter()) {
        add_assign(xi, pi);
    }
    probe::rows(probe, Site::Residual, xb);
    mlp_rows(layer, eps, l, xb, hb, fb, pb, probe);
}

/// The Fourier range encoding: `γ(r̃) = [cos 2πB r̃, sin 2πB r̃]` with the static kernel B, then
/// the range MLP (`fc1`, GELU, `fc2`) into the range token `out`. `r̃` is the range over the
/// blob's range scale.
#[inline(always)]
fn range_encoding<P: Probe>(
    enc: &RangeEncoder<'_>,
    r_norm: f32,
    gamma: &mut [f32; FOURIER_FEATURES],
    hidden: &mut [f32; RANGE_HIDDEN],
    out: &mut [f32; DIM],
    probe: &mut P,
) {
    let (cos, sin) = gamma.split_at_mut(FOURIER);
    for ((b, c), si) in enc.b.iter().zip(cos.iter_mut()).zip(sin.iter_mut()) {
        let arg = core::f32::consts::TAU * b * r_norm;
        *c = libm::cosf(arg);
        *si = libm::sinf(arg);
    }
    mlp_vector((&enc.fc1, LinearId::RangeFc1), (&enc.fc2, LinearId::RangeFc2), gamma, hidden, out, probe);
}

/// `out = fc2(GELU(fc1(x)))` on one vector, `hidden` the GELU's rows: the range MLP and the heads.
#[inline(always)]
fn mlp_vector<const I: usize, const H: usize, const O: usize, P: Probe>(
    (fc1, id1): (&Linear<'_, I, H>, LinearId),
    (fc2, id2): (&Linear<'_, H, O>, LinearId),
    x: &[f32; I],
    hidden: &mut [f32; H],
    out: &mut [f32; O],
    probe: &mut P,
) {
    probe::rows(probe, Site::Input(id1), core::slice::from_ref(x));
    linear(fc1, x, hidden);
    probe::rows(probe, Site::Output(id1), core::slice::from_ref(hidden));
    gelu(hidden);
    probe::rows(probe, Site::Input(id2), core::slice::from_ref(hidden));
    linear(fc2, hidden, out);
    probe::rows(probe, Site::Output(id2), core::slice::from_ref(out));
}

/// The encoder layer's MLP on a block of `R` tokens: `x += fc2(GELU(fc1(LN2(x))))`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn mlp_rows<const R: usize, P: Probe>(
    layer: &Layer<'_>,
    eps: f32,
    l: usize,
    xb: &mut [[f32; DIM]; R],
    hb: &mut [[f32; DIM]; R],
    fb: &mut [[f32; MLP_HIDDEN]; R],
    pb: &mut [[f32; DIM]; R],
    probe: &mut P,
) {
    layer_norm_rows(&layer.ln2, eps, xb, hb);
    probe::rows(probe, Site::Ln2(l), hb);
    probe::rows(probe, Site::Input(LinearId::Fc1(l)), hb);
    linear_rows(&layer.fc1, hb, fb);
    probe::rows(probe, Site::Output(LinearId::Fc1(l)), fb);
    for fi in fb.iter_mut() {
        gelu(fi);
    }
    probe::rows(probe, Site::Input(LinearId::Fc2(l)), fb);
    linear_rows(&layer.fc2, fb, pb);
    probe::rows(probe, Site::Output(LinearId::Fc2(l)), pb);
    for (xi, pi) in xb.iter_mut().zip(pb.iter()) {
        add_assign(xi, pi);
    }
    probe::rows(probe, Site::Residual, xb);
}

/// Head `id` on the final CLS state `cls`.
pub(crate) fn head<const K: usize, P: Probe>(h: &Head<'_, K>, id: HeadId, cls: &[f32; DIM], hidden: &mut [f32; HEAD_HIDDEN], probe: &mut P) -> [f32; K] {
    let mut out = [0.0; K];
    mlp_vector((&h.fc1, LinearId::HeadFc1(id)), (&h.fc2, LinearId::HeadFc2(id)), cls, hidden, &mut out, probe);
    out
}
