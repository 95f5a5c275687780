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
use crate::walk::{forward, gather_patch, AttentionObserver, Frame, Walk};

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
        self.infer_observed(state, frame, &mut ())
    }

    /// Run the model behind the modality-contention guard ([`crate::guard`]): two passes
    /// when a usable range is present, and the range is dropped if it contradicts the images.
    pub fn infer_guarded(&self, state: &mut RunState, frame: &Frame<'_>, guard: &RangeGuard) -> Estimate {
        forward_guarded(self, state, frame, guard)
    }

    /// Run one forward pass, reporting every attention row to `observer`.
    pub fn infer_observed<O: AttentionObserver>(
        &self,
        state: &mut RunState,
        frame: &Frame<'_>,
        observer: &mut O,
    ) -> Estimate {
        forward(self, state, frame, observer)
    }

    /// Fill `state.x[..tokens]` with `[CLS, T_v, (T_t, T_r)]` plus positional and modality embeddings.
    fn embed_tokens(&self, s: &mut RunState, frame: &Frame<'_>, range: Option<f32>) {
        let w = &self.weights;
        let n = &self.input_norm;
        embed_cls(w.cls, w.pos, w.modality, s);
        let visible = |p: u8| (p as f32 / 255.0 - n.visible_mean) / n.visible_std;
        let RunState { x, patch, .. } = s;
        embed_image(&w.visible, frame.visible, visible, w.modality.get(1), w.pos, patch, x, 1);
        if let Some(fusion) = &w.fusion {
            embed_fusion(fusion, n, w.pos, w.modality, s, frame, range);
        }
    }

    fn raw_heads(&self, s: &mut RunState) -> HeadOutputs {
        let w = &self.weights;
        final_norm(&w.norm, self.input_norm.layernorm_eps, s);
        let RunState { h: [h, ..], small, .. } = s;
        HeadOutputs {
            translation: head(&w.translation, h, small),
            rotation: head(&w.rotation, h, small),
            pointing: head(&w.pointing, h, small),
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

    fn embed(&self, s: &mut RunState, frame: &Frame<'_>, range: Option<f32>) {
        self.embed_tokens(s, frame, range)
    }

    fn layer<O: AttentionObserver>(&self, s: &mut RunState, l: usize, tokens: usize, queries: usize, observer: &mut O) {
        if let Some(layer) = self.weights.layers.get(l) {
            encoder_layer(layer, self.input_norm.layernorm_eps, s, l, tokens, queries, observer);
        }
    }

    type Heads = HeadOutputs;

    fn heads(&self, s: &mut RunState) -> HeadOutputs {
        self.raw_heads(s)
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
pub(crate) fn embed_fusion(
    fusion: &FusionWeights<'_>,
    n: &Normalisation,
    pos: &[[f32; DIM]],
    modality: &[[f32; DIM]],
    s: &mut RunState,
    frame: &Frame<'_>,
    range: Option<f32>,
) {
    let RunState { x, patch, gamma, small, .. } = s;
    let thermal = |c: u16| (c as f32 / n.thermal_full_scale - n.thermal_mean) / n.thermal_std;
    embed_image(&fusion.thermal, frame.thermal, thermal, modality.get(2), pos, patch, x, 1 + PATCHES);
    let slot = 1 + 2 * PATCHES;
    if let (Some(x), Some(p)) = (x.get_mut(slot), pos.get(slot)) {
        let enc = &fusion.range;
        match range {
            Some(r) => range_encoding(enc, r / n.range_scale_m, gamma, small, x),
            None => *x = *enc.null,
        }
        add_assign(x, p);
        if let Some(m) = modality.get(3) {
            add_assign(x, m);
        }
    }
}

/// One pre-LN encoder layer over `tokens` keys, updating the first `queries` tokens.
pub(crate) fn encoder_layer<O: AttentionObserver>(
    layer: &Layer<'_>,
    eps: f32,
    s: &mut RunState,
    l: usize,
    tokens: usize,
    queries: usize,
    observer: &mut O,
) {
    // Keys and values of every token, then the queries, each `TOKEN_BLOCK` tokens at a time
    // (the rest one by one): a block shares every weight load, and no output's operations
    // change. Each query reads only its own row of x (plus K, V computed first), so the
    // residual stream is updated in place, block by block.
    for (start, whole) in blocks(tokens) {
        if whole {
            key_values::<TOKEN_BLOCK>(layer, eps, s, start);
        } else {
            key_values::<1>(layer, eps, s, start);
        }
    }
    for (start, whole) in blocks(queries) {
        if whole {
            query_block::<TOKEN_BLOCK, O>(layer, eps, l, tokens, s, start, observer);
        } else {
            query_block::<1, O>(layer, eps, l, tokens, s, start, observer);
        }
    }
}

/// The final LayerNorm of the CLS state into `s.h[0]`, which the heads then read.
pub(crate) fn final_norm(norm: &Norm<'_>, eps: f32, s: &mut RunState) {
    let RunState { x, h: [h, ..], .. } = s;
    if let Some(cls) = x.first() {
        layer_norm(norm, eps, cls, h);
    }
}

/// Tokens `first .. first + PATCHES`: the patch projection of `image` (each pixel mapped by
/// `pixel`) plus positional and modality embeddings, `TOKEN_BLOCK` patches at a time.
#[allow(clippy::too_many_arguments)]
pub(crate) fn embed_image<T: Copy>(
    proj: &Linear<'_, PATCH_DIM, DIM>,
    image: &[T; PIXELS],
    pixel: impl Fn(T) -> f32,
    modality: Option<&[f32; DIM]>,
    pos: &[[f32; DIM]],
    patch: &mut [[f32; PATCH_DIM]; TOKEN_BLOCK],
    x: &mut [[f32; DIM]; MAX_TOKENS],
    first: usize,
) {
    let xs = x.get_mut(first..first + PATCHES).unwrap_or(&mut []);
    let ps = pos.get(first..first + PATCHES).unwrap_or(&[]);
    for (b, (xb, pb)) in xs.chunks_exact_mut(TOKEN_BLOCK).zip(ps.chunks_exact(TOKEN_BLOCK)).enumerate() {
        for (r, pr) in patch.iter_mut().enumerate() {
            gather_patch(pr, image, b * TOKEN_BLOCK + r, &pixel);
        }
        if let Ok(xb) = <&mut [[f32; DIM]; TOKEN_BLOCK]>::try_from(xb) {
            linear_rows(proj, patch, xb);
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
fn key_values<const R: usize>(layer: &Layer<'_>, eps: f32, s: &mut RunState, start: usize) {
    let RunState { x, kt, v, h, proj, .. } = s;
    let (Some(hb), Some(pb)) = (h.first_chunk_mut::<R>(), proj.first_chunk_mut::<R>()) else { return };
    let Some(Ok(vb)) = v.get_mut(start..start + R).map(<&mut [[f32; DIM]; R]>::try_from) else { return };
    let Some(Ok(xb)) = x.get(start..start + R).map(<&[[f32; DIM]; R]>::try_from) else { return };
    layer_norm_rows(&layer.ln1, eps, xb, hb);
    // `proj` is free until the queries start: it holds the keys on their way into `kt`.
    linear_rows(&layer.k, hb, pb);
    for (j, key) in pb.iter().enumerate() {
        store_key_column(kt, start + j, key);
    }
    linear_rows(&layer.v, hb, vb);
}

/// Attention and MLP of the `R` query tokens from `start`, updating their rows of `x`.
#[inline]
fn query_block<const R: usize, O: AttentionObserver>(
    layer: &Layer<'_>,
    eps: f32,
    l: usize,
    tokens: usize,
    s: &mut RunState,
    start: usize,
    observer: &mut O,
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
    linear_rows(&layer.q, hb, qb);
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
            observer.attention(l, head, start + r, row.get(..tokens).unwrap_or(&[]));
        }
        for (ci, ch) in cb.iter_mut().zip(attention_context_rows(sb, tokens, v, head)) {
            for (c, x) in ci.get_mut(cols.clone()).unwrap_or(&mut []).iter_mut().zip(ch) {
                *c = x;
            }
        }
    }
    linear_rows(&layer.out, cb, pb);
    for (xi, pi) in xb.iter_mut().zip(pb.iter()) {
        add_assign(xi, pi);
    }
    mlp_rows(layer, eps, xb, hb, fb, pb);
}

/// The Fourier range encoding: `γ(r̃) = [cos 2πB r̃, sin 2πB r̃]` with the static kernel B, then
/// the range MLP (`fc1`, GELU, `fc2`) into the range token `out`. `r̃` is the range over the
/// blob's range scale.
#[inline(always)]
fn range_encoding(
    enc: &RangeEncoder<'_>,
    r_norm: f32,
    gamma: &mut [f32; FOURIER_FEATURES],
    hidden: &mut [f32; RANGE_HIDDEN],
    out: &mut [f32; DIM],
) {
    let (cos, sin) = gamma.split_at_mut(FOURIER);
    for ((b, c), si) in enc.b.iter().zip(cos.iter_mut()).zip(sin.iter_mut()) {
        let arg = core::f32::consts::TAU * b * r_norm;
        *c = libm::cosf(arg);
        *si = libm::sinf(arg);
    }
    linear(&enc.fc1, gamma, hidden);
    gelu(hidden);
    linear(&enc.fc2, hidden, out);
}

/// The encoder layer's MLP on a block of `R` tokens: `x += fc2(GELU(fc1(LN2(x))))`.
#[inline(always)]
fn mlp_rows<const R: usize>(
    layer: &Layer<'_>,
    eps: f32,
    xb: &mut [[f32; DIM]; R],
    hb: &mut [[f32; DIM]; R],
    fb: &mut [[f32; MLP_HIDDEN]; R],
    pb: &mut [[f32; DIM]; R],
) {
    layer_norm_rows(&layer.ln2, eps, xb, hb);
    linear_rows(&layer.fc1, hb, fb);
    for fi in fb.iter_mut() {
        gelu(fi);
    }
    linear_rows(&layer.fc2, fb, pb);
    for (xi, pi) in xb.iter_mut().zip(pb.iter()) {
        add_assign(xi, pi);
    }
}

pub(crate) fn head<const K: usize>(h: &Head<'_, K>, cls: &[f32; DIM], hidden: &mut [f32; HEAD_HIDDEN]) -> [f32; K] {
    let mut out = [0.0; K];
    linear(&h.fc1, cls, hidden);
    gelu(hidden);
    linear(&h.fc2, hidden, &mut out);
    out
}
