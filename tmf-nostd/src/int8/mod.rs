//! The integer-only int8 forward pass (tier 3, docs/architecture.md; the arithmetic is specified in
//! `docs/int8-spec.md`, which an independent numpy implementation, `training/int8_ref.py`,
//! follows bit for bit).
//!
//! [`Int8Model`] has the API of [`crate::Model`] — `new_checked`, `infer`, `infer_probed`,
//! the same [`Frame`], [`Estimate`], [`crate::Flags`] and [`Probe`] — and runs the same
//! model walk as [`crate::Model`] (`walk.rs`). It is a separate type with its own
//! [`Int8RunState`] so that an int8 build carries only the small integer working memory
//! ([`Int8RunState::BYTES`]), not the f32 one.

pub(crate) mod arith;
pub mod crop;
#[cfg(tmf_avx512_kernels)]
pub(crate) mod avx512;
#[cfg(any(tmf_arm_dsp, test))]
mod dsp;
pub mod kernels;
mod state;
pub mod weights;

pub use state::Int8RunState;
pub use weights::Int8Weights;

use crate::blob::{Blob, Normalisation};
use crate::config::*;
use crate::error::Error;
use crate::guard::{forward_guarded, RangeGuard};
use crate::probe::Probe;
use crate::walk::{forward, gather_patch, Frame, Walk};
use crate::output::{Estimate, HeadOutputs};
use kernels::{attention_context, attention_scores, linear_embed_pair, linear_i8_pair, linear_residual_pair, ValueSums, gelu, layer_norm, linear_embed, Embedding, PreparedLinear, linear_i8, linear_q16, linear_residual, requant, sat8, softmax, store_key, store_value};
use weights::{QHead, QLayer, SIN_TABLE};

/// Fractional bits of the fixed-point range input: `r_q = ⌊r · 2^10⌋` (units of 2^-10 m).
pub const RANGE_FRAC_BITS: u32 = 10;
/// Zero point of the visible input: the patch projection sees `pixel − 128`.
pub const VISIBLE_ZERO: i16 = 128;
/// Thermal counts are clamped to `[0, THERMAL_MAX]` (14 bits) …
pub const THERMAL_MAX: u16 = 16383;
/// … and the patch projection sees `count − THERMAL_ZERO`.
pub const THERMAL_ZERO: i16 = 8192;
/// Fractional bits of the head outputs (`raw = q16 / 2^16`).
pub const HEAD_FRAC_BITS: i32 = 16;

/// A loaded int8 model. Construction validates the blob completely (structure, checksums,
/// configuration, every tensor and every quantisation parameter's range); after that,
/// inference cannot fail or panic.
///
/// ```
/// use tmf_nostd::{Frame, Int8Model, Int8RunState};
/// #[repr(C, align(16))] // tensors are viewed in place: the blob must be 16-byte aligned
/// struct Aligned<T: ?Sized>(T);
/// static BLOB: &Aligned<[u8]> =
///     &Aligned(*include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/blobs/fusion-random.int8.postcard")));
///
/// let model = Int8Model::new_checked(&BLOB.0)?;
/// let mut state = Box::new(Int8RunState::new());
/// let (visible, thermal) = ([90u8; tmf_nostd::PIXELS], [5000u16; tmf_nostd::PIXELS]);
/// let est = model.infer(&mut state, &Frame { visible: &visible, thermal: &thermal, range_m: Some(8.0) });
/// assert!(est.flags.range_used);
/// let q16 = state.head_q16(); // the integer outputs behind est.raw
/// assert_eq!(q16.len(), 11);
/// # Ok::<(), tmf_nostd::Error>(())
/// ```
#[derive(Clone, Copy, Debug)]
pub struct Int8Model<'a> {
    weights: Int8Weights<'a>,
    modalities: ModalitySet,
    input_norm: Normalisation,
}

struct Run<'m, 'a> {
    m: &'m Int8Model<'a>,
}

impl<'a> Int8Model<'a> {
    /// Validate an int8 `blob` and bind it (16-byte aligned buffer; tensors read in place).
    /// An f32 blob is rejected with [`Error::WrongPrecision`].
    pub fn new_checked(blob: &'a [u8]) -> Result<Self, Error> {
        Self::from_blob(&Blob::parse(blob)?)
    }

    /// Bind an already parsed blob ([`Error::WrongPrecision`] for an f32 one; see
    /// [`Blob::precision`]).
    pub fn from_blob(blob: &Blob<'a>) -> Result<Self, Error> {
        let weights = Int8Weights::bind(blob)?;
        let header = blob.info();
        Ok(Int8Model { weights, modalities: header.modalities, input_norm: header.norm })
    }

    /// Which sensors this model consumes.
    pub fn modalities(&self) -> ModalitySet {
        self.modalities
    }

    /// The blob's normalisation record (only `range_scale_m` is used by the int8 path: the
    /// input normalisation is folded into the patch-projection biases by `tmf convert`).
    pub fn normalisation(&self) -> &Normalisation {
        &self.input_norm
    }

    /// The bound weights.
    pub fn weights(&self) -> &Int8Weights<'a> {
        &self.weights
    }

    /// Run one forward pass.
    pub fn infer(&self, state: &mut Int8RunState, frame: &Frame<'_>) -> Estimate {
        self.infer_probed(state, frame, &mut ())
    }

    /// Run the model behind the modality-contention guard ([`crate::guard`]).
    pub fn infer_guarded(&self, state: &mut Int8RunState, frame: &Frame<'_>, guard: &RangeGuard) -> Estimate {
        forward_guarded(&Run { m: self }, state, frame, guard)
    }

    /// Run one forward pass, reporting every stage and attention row to `probe` (the Q15
    /// probabilities through [`Probe::attention_q15`]; the int8 networks report no activations).
    pub fn infer_probed<P: Probe>(&self, state: &mut Int8RunState, frame: &Frame<'_>, probe: &mut P) -> Estimate {
        forward(&Run { m: self }, state, frame, probe)
    }
}

/// The fixed-point range input: `⌊r · 2^10⌋`, saturating at `u32::MAX` (exact: the scaling
/// by a power of two is exact in f32, and the conversion truncates).
pub fn range_fixed(r: f32) -> u32 {
    (r * (1u32 << RANGE_FRAC_BITS) as f32) as u32
}

impl Walk for Run<'_, '_> {
    type State = Int8RunState;

    fn modalities(&self) -> ModalitySet {
        self.m.modalities
    }

    fn range_scale_m(&self) -> f32 {
        self.m.input_norm.range_scale_m
    }

    fn embed<P: Probe>(&self, s: &mut Int8RunState, frame: &Frame<'_>, range: Option<f32>, _probe: &mut P) {
        let w = &self.m.weights;
        let Int8RunState { x, patch, acc, .. } = s;
        let mut slots = x.iter_mut().zip(w.embed.iter());
        if let Some((x0, e)) = slots.next() {
            for ((xo, c), a) in x0.iter_mut().zip(w.cls.iter()).zip(e.iter()) {
                *xo = c.saturating_add(*a);
            }
        }
        let visible = Embedding::new(&w.visible);
        embed_patches(&visible, frame.visible, |v| v as i16 - VISIBLE_ZERO, patch, acc, slots.by_ref());
        if let Some(fusion) = &w.fusion {
            embed_fusion(fusion, s, w.embed, frame, range);
        }
    }

    fn layer<P: Probe>(&self, s: &mut Int8RunState, l: usize, tokens: usize, queries: usize, probe: &mut P) {
        let Some(layer) = self.m.weights.layers.get(l) else { return };
        encoder_layer(s, layer, self.m.weights.exp2, l, tokens, queries, probe);
    }

    type Heads = HeadOutputs;

    fn heads<P: Probe>(&self, s: &mut Int8RunState, _probe: &mut P) -> HeadOutputs {
        let w = &self.m.weights;
        let Int8RunState { x, h, small, acc, heads, .. } = s;
        if let Some(cls) = x.first() {
            layer_norm(&w.norm, cls, h);
        }
        let (t, rest) = heads.split_at_mut(TRANSLATION_OUT);
        let (r, p) = rest.split_at_mut(ROTATION_OUT);
        let t = head(&w.translation, h, small, acc, t);
        let r = head(&w.rotation, h, small, acc, r);
        let p = head(&w.pointing, h, small, acc, p);
        HeadOutputs { translation: t, rotation: r, pointing: p }
    }
}

/// The thermal tokens and the range token (slots `1 + PATCHES ..`), the same in both networks.
fn embed_fusion(fusion: &weights::QFusion<'_>, s: &mut Int8RunState, embed: &[[i16; DIM]], frame: &Frame<'_>, range: Option<f32>) {
    let Int8RunState { x, patch, acc, gamma, small, .. } = s;
    let mut slots = x.iter_mut().zip(embed.iter()).skip(1 + PATCHES);
    let thermal = Embedding::new(&fusion.thermal);
    embed_patches(&thermal, frame.thermal, |c| c.min(THERMAL_MAX) as i16 - THERMAL_ZERO, patch, acc, slots.by_ref());
    if let Some((xt, e)) = slots.next() {
        let enc = &fusion.range;
        // The range MLP also runs for a null return (on r = 0, then replaced by the null
        // token), so a frame costs the same instructions with or without a range.
        range_encoding(enc, range.map_or(0, range_fixed), gamma, small, acc, e, xt);
        // A mask, not a branch, for the same reason.
        let measured = 0i16.wrapping_sub(i16::from(range.is_some()));
        for ((xo, nl), a) in xt.iter_mut().zip(enc.null.iter()).zip(e.iter()) {
            *xo = (*xo & measured) | (nl.saturating_add(*a) & !measured);
        }
    }
}

/// The `PATCHES` image tokens of one modality into the next slots (token, embedding): each
/// patch gathered and normalised by `pixel`, projected by `proj`, plus its embedding; two
/// patches at a time (`linear_embed_pair`), the second's pixels on the stack.
fn embed_patches<'x, T: Copy>(
    proj: &Embedding<'_, '_, PATCH_DIM>,
    image: &[T; PIXELS],
    pixel: impl Fn(T) -> i16 + Copy,
    patch: &mut [i16; PATCH_DIM],
    acc: &mut [i32],
    mut slots: impl Iterator<Item = (&'x mut [i16; DIM], &'x [i16; DIM])>,
) {
    let mut patch_b = [0i16; PATCH_DIM];
    for p in (0..PATCHES).step_by(2) {
        let (Some((xa, ea)), Some((xb, eb))) = (slots.next(), slots.next()) else { return };
        gather_patch(patch, image, p, pixel);
        gather_patch(&mut patch_b, image, p + 1, pixel);
        linear_embed_pair(proj, [patch, &patch_b], acc, [ea, eb], [xa, xb]);
    }
}
const _: () = assert!(PATCHES.is_multiple_of(2), "the patches are embedded in pairs");

/// One head: Q16 outputs into `q16` (kept in the run state) and their exact f32 value.
fn head<const K: usize>(hd: &QHead<'_, K>, h: &[i8; DIM], hidden: &mut [i8; HEAD_HIDDEN], acc: &mut [i32], q16: &mut [i32]) -> [f32; K] {
    let mut out = [0i32; K];
    linear_i8(&PreparedLinear::new(&hd.fc1), h, acc, hidden);
    gelu(hd.gelu, hidden);
    linear_q16(&PreparedLinear::new(&hd.fc2), hidden, acc, &mut out);
    for (d, v) in q16.iter_mut().zip(out.iter()) {
        *d = *v;
    }
    // Exact: |v| < 2^24 for any sane head, and scaling by 2^-16 is exact in f32.
    out.map(|v| v as f32 * (1.0 / (1u32 << HEAD_FRAC_BITS) as f32))
}

fn encoder_layer<P: Probe>(
    s: &mut Int8RunState,
    layer: &QLayer<'_>,
    exp2: &[i32; weights::EXP2_TABLE],
    l: usize,
    tokens: usize,
    queries: usize,
    probe: &mut P,
) {
    let Int8RunState { x, kt, v, scores, h, key, q, ctx, hidden, acc, .. } = s;
    let (wk, wv, wq, wo) = (PreparedLinear::new(&layer.k), PreparedLinear::new(&layer.v), PreparedLinear::new(&layer.q), PreparedLinear::new(&layer.out));
    let (fc1, fc2) = (PreparedLinear::new(&layer.fc1), PreparedLinear::new(&layer.fc2));
    // Tokens go through the linear layers two at a time (the Cortex-M7's kernel unpacks each
    // weight once for both); the second token's working rows are on the stack.
    let (mut h_b, mut key_b, mut q_b, mut ctx_b) = ([0i8; DIM], [0i8; DIM], [0i8; DIM], [0i8; DIM]);
    let (pairs, rest) = x.get(..tokens).unwrap_or(&[]).as_chunks::<2>();
    for (p, [xa, xb]) in pairs.iter().enumerate() {
        layer_norm(&layer.ln1, xa, h);
        layer_norm(&layer.ln1, xb, &mut h_b);
        linear_i8_pair(&wk, [h, &h_b], acc, [key, &mut key_b]);
        store_key(kt, 2 * p, key);
        store_key(kt, 2 * p + 1, &key_b);
        linear_i8_pair(&wv, [h, &h_b], acc, [key, &mut key_b]);
        store_value(v, 2 * p, key);
        store_value(v, 2 * p + 1, &key_b);
    }
    if let [xj] = rest {
        layer_norm(&layer.ln1, xj, h);
        linear_i8(&wk, h, acc, key);
        store_key(kt, 2 * pairs.len(), key);
        linear_i8(&wv, h, acc, key);
        store_value(v, 2 * pairs.len(), key);
    }
    let sums = ValueSums::new(v, tokens);
    let attn = Attention { kt, v, sums: &sums, exp2, rq: *layer.attn, tokens, layer: l };
    let (pairs, rest) = x.get_mut(..queries).unwrap_or(&mut []).as_chunks_mut::<2>();
    for (p, [xa, xb]) in pairs.iter_mut().enumerate() {
        layer_norm(&layer.ln1, xa, h);
        layer_norm(&layer.ln1, xb, &mut h_b);
        linear_i8_pair(&wq, [h, &h_b], acc, [q, &mut q_b]);
        attn.context(q, 2 * p, scores, probe, ctx);
        attn.context(&q_b, 2 * p + 1, scores, probe, &mut ctx_b);
        linear_residual_pair(&wo, [ctx, &ctx_b], acc, [xa, xb]);
        mlp_pair(layer, &fc1, &fc2, [xa, xb], [h, &mut h_b], hidden, acc);
    }
    if let [xi] = rest {
        layer_norm(&layer.ln1, xi, h);
        linear_i8(&wq, h, acc, q);
        attn.context(q, 2 * pairs.len(), scores, probe, ctx);
        linear_residual(&wo, ctx, acc, xi);
        mlp(layer, &fc1, &fc2, xi, h, hidden, acc);
    }
}

/// One layer's attention over its stored keys and values: for a query, the scores, the
/// softmax (reported to the probe) and the requantised context.
struct Attention<'s, 'w> {
    kt: &'s [[i8; MAX_TOKENS]; DIM],
    v: &'s [[i8; DIM]; MAX_TOKENS],
    sums: &'s ValueSums,
    exp2: &'w [i32; weights::EXP2_TABLE],
    /// `[M_sm, s_sm, M_ctx, s_ctx]`.
    rq: [i32; 4],
    tokens: usize,
    layer: usize,
}

impl Attention<'_, '_> {
    #[inline(always)]
    fn context<P: Probe>(&self, q: &[i8; DIM], query: usize, scores: &mut [[i32; MAX_TOKENS]; HEADS], probe: &mut P, ctx: &mut [i8; DIM]) {
        let [m_sm, s_sm, m_ctx, s_ctx] = self.rq;
        attention_scores(q, self.kt, self.tokens, scores);
        for (head, sh) in scores.iter_mut().enumerate() {
            let row = sh.get_mut(..self.tokens).unwrap_or(&mut []);
            softmax(self.exp2, m_sm, s_sm, row);
            probe.attention_q15(self.layer, head, query, row);
        }
        for (c, &sc) in ctx.iter_mut().zip(attention_context(scores, self.v, self.sums, self.tokens).iter()) {
            *c = sat8(requant(sc, m_ctx, s_ctx));
        }
    }
}

/// The Fourier range encoding in integers (`docs/int8-spec.md`): the phases `B·r` in fixed point
/// index the shared sine table for `[cos, sin]`, then the range MLP (`fc1`, GELU, `fc2`) plus the
/// token's embeddings `add` into `out`.
#[inline(always)] // a call here costs the M7 ~1 % of the pass (measured); inlined, the walk is as before
fn range_encoding(
    enc: &weights::QRange<'_>,
    r_fixed: u32,
    gamma: &mut [i8; FOURIER_FEATURES],
    hidden: &mut [i8; RANGE_HIDDEN],
    acc: &mut [i32],
    add: &[i16; DIM],
    out: &mut [i16; DIM],
) {
    let (cos, sin) = gamma.split_at_mut(FOURIER);
    for ((ph, c), si) in enc.phase.iter().zip(cos.iter_mut()).zip(sin.iter_mut()) {
        let phase = (*ph as u32).wrapping_mul(r_fixed);
        let idx = (phase.wrapping_add(1 << 21) >> 22) as usize;
        *si = enc.sin.get(idx % SIN_TABLE).copied().unwrap_or(0);
        *c = enc.sin.get((idx + SIN_TABLE / 4) % SIN_TABLE).copied().unwrap_or(0);
    }
    linear_i8(&PreparedLinear::new(&enc.fc1), gamma, acc, hidden);
    gelu(enc.gelu, hidden);
    linear_embed(&Embedding::new(&enc.fc2), &hidden.map(i16::from), acc, add, out);
}

/// [`mlp`] on two tokens (the second's hidden row on the stack).
#[inline(always)]
fn mlp_pair(
    layer: &QLayer<'_>,
    fc1: &PreparedLinear<'_, '_, DIM, MLP_HIDDEN>,
    fc2: &PreparedLinear<'_, '_, MLP_HIDDEN, DIM>,
    x: [&mut [i16; DIM]; 2],
    h: [&mut [i8; DIM]; 2],
    hidden: &mut [i8; MLP_HIDDEN],
    acc: &mut [i32],
) {
    let ([xa, xb], [ha, hb]) = (x, h);
    let mut hidden_b = [0i8; MLP_HIDDEN];
    layer_norm(&layer.ln2, xa, ha);
    layer_norm(&layer.ln2, xb, hb);
    linear_i8_pair(fc1, [ha, hb], acc, [hidden, &mut hidden_b]);
    gelu(layer.gelu, hidden);
    gelu(layer.gelu, &mut hidden_b);
    linear_residual_pair(fc2, [hidden, &hidden_b], acc, [xa, xb]);
}

/// The encoder layer's MLP on one token: `x += fc2(GELU(fc1(LN2(x))))`.
#[inline(always)]
fn mlp(
    layer: &QLayer<'_>,
    fc1: &PreparedLinear<'_, '_, DIM, MLP_HIDDEN>,
    fc2: &PreparedLinear<'_, '_, MLP_HIDDEN, DIM>,
    x: &mut [i16; DIM],
    h: &mut [i8; DIM],
    hidden: &mut [i8; MLP_HIDDEN],
    acc: &mut [i32],
) {
    layer_norm(&layer.ln2, x, h);
    linear_i8(fc1, h, acc, hidden);
    gelu(layer.gelu, hidden);
    linear_residual(fc2, hidden, acc, x);
}
