//! The integer kernels of the int8 path (`docs/int8-spec.md`). Every operation is exact
//! integer arithmetic (the scalar helpers, with the one rounding rule [`round_shift`], are in
//! `int8::arith`). The load-time checks of
//! [`super::weights`] bound every intermediate, so the `wrapping_*` operations below never
//! actually wrap (they only keep panic paths out of debug builds). Where `int8::avx512` runs
//! (`cfg(tmf_avx512)` builds, and the AVX-512 tiers of `crate::dispatch`) most kernels hand
//! over to it; its `i16`-input sums may wrap in `i32` on the way to a result that fits (exact
//! modulo 2^32; see `avx512::i16_inputs`).

pub use super::arith::{div_u48, isqrt, requant, round_shift, sat16, sat8};
use super::arith::{softmax_probability, softmax_term};
use super::weights::{QLinear, QNorm, EXP2_TABLE, GELU_TABLE, NORM_PARAMS};
use crate::config::{DIM, HEADS, HEAD_DIM, MAX_TOKENS};

/// Output channels per block of [`accumulate`]: eight accumulators fit the Cortex-M7's registers
/// (four leave registers idle, sixteen spill: both cost more instructions, `tmf-fw/README.md`);
/// x86 is indifferent. The bits do not depend on it.
pub const CHANNEL_BLOCK: usize = 8;

/// `Σ_i x_i · w_i` (exact in `i32` by the load-time bounds; order irrelevant).
///
/// LLVM maps a long `i16 × i8 → i32` reduction onto `vpmaddwd`/`vpdpwssd` chains on
/// AVX2-class x86, but on baseline x86-64 (SSE2) it vectorises it only as partial sums over
/// fixed 8-element chunks (measured: 1.3–2.0× and 1.9–2.1× over the `[in, out]` axpy tiles of
/// the first int8 layout, each build against itself). The bits do not depend on the form.
#[cfg(not(tmf_arm_dsp))]
#[inline(always)]
fn dot<const I: usize, const FOLD: bool>(x: &[i16; I], w: &[i8; I]) -> i32 {
    if FOLD { dot_fold(x, w) } else { dot_chunks(x, w) }
}

/// Whether this build's [`dot`] is the plain fold (AVX2-class x86 and scalar cores) or the
/// chunked partial sums (baseline x86-64). The run-time tiers above the baseline
/// (`crate::dispatch`) fold.
#[cfg(not(tmf_arm_dsp))]
const FOLD: bool = !cfg!(all(target_arch = "x86_64", not(target_feature = "avx2")));

/// [`dot`] as one reduction over the inputs.
#[cfg(not(tmf_arm_dsp))]
#[inline(always)]
fn dot_fold<const I: usize>(x: &[i16; I], w: &[i8; I]) -> i32 {
    x.iter().zip(w.iter()).fold(0i32, |s, (&a, &b)| s.wrapping_add((a as i32).wrapping_mul(b as i32)))
}

/// [`dot`] as partial sums over 8-element chunks (what baseline x86-64 vectorises).
#[cfg(not(tmf_arm_dsp))]
#[inline(always)]
fn dot_chunks<const I: usize>(x: &[i16; I], w: &[i8; I]) -> i32 {
    const { assert!(I.is_multiple_of(8)) };
    let (xc, _) = x.as_chunks::<8>();
    let (wc, _) = w.as_chunks::<8>();
    xc.iter().zip(wc.iter()).fold(0i32, |s, (xc, wc)| {
        let mut p = [0i32; 8];
        for ((p, &a), &b) in p.iter_mut().zip(xc.iter()).zip(wc.iter()) {
            *p = (a as i32).wrapping_mul(b as i32);
        }
        p.iter().fold(s, |s, &v| s.wrapping_add(v))
    })
}

/// See the other definition: on `thumbv7em` the inputs come reordered by
/// [`super::dsp::pair_inputs`] and the sum is `SMLAD`'s.
#[cfg(tmf_arm_dsp)]
#[inline(always)]
fn dot<const I: usize>(x: &super::dsp::Paired<I>, w: &[i8; I]) -> i32 {
    super::dsp::dot(x, w)
}

/// `acc_o = bias_o + Σ_i x_i · w[o][i]` (exact; order irrelevant), into `acc[..O]`.
///
/// The `[out, in]` layout makes each output a dot product over contiguous memory. On x86_64
/// each output of a block of [`CHANNEL_BLOCK`] is its own reduction (vectorised over the inputs); on
/// scalar cores such as the Cortex-M7 the block walks the inputs once with [`CHANNEL_BLOCK`]
/// accumulators in registers (each input loaded once per block). Integer sums are exact, so
/// both orders give the same bits.
#[inline]
pub fn accumulate<const I: usize, const O: usize, X: Copy + Into<i16>>(l: &QLinear<'_, I, O>, x: &[X; I], acc: &mut [i32]) {
    // On Armv7E-M the DSP kernel reads the inputs in SMLAD's pair order.
    #[cfg(tmf_arm_dsp)]
    return accumulate_with(l, &super::dsp::pair_inputs(&x.map(Into::into)), acc, block, dot);
    #[cfg(not(tmf_arm_dsp))]
    accumulate_body::<I, O, X, FOLD>(l, x, acc);
}

/// [`accumulate`] with its dot products as [`dot`]`::<FOLD>` (inlined into each tier's entry
/// point).
#[cfg(not(tmf_arm_dsp))]
#[inline(always)]
pub(crate) fn accumulate_body<const I: usize, const O: usize, X: Copy + Into<i16>, const FOLD: bool>(l: &QLinear<'_, I, O>, x: &[X; I], acc: &mut [i32]) {
    // Widened once per call: both loop forms read `i16` inputs.
    let x: [i16; I] = x.map(Into::into);
    accumulate_with(l, &x, acc, block::<I, FOLD>, dot::<I, FOLD>);
}

/// The loop of [`accumulate`] over blocks of [`CHANNEL_BLOCK`] outputs, for the inputs `x` as
/// this target's `block` and `dot` read them.
#[inline(always)]
fn accumulate_with<const I: usize, const O: usize, T>(
    l: &QLinear<'_, I, O>,
    x: &T,
    acc: &mut [i32],
    block: impl Fn(&T, &[[i8; I]], &mut [i32], &[i32]),
    dot: impl Fn(&T, &[i8; I]) -> i32,
) {
    let blocks = O / CHANNEL_BLOCK;
    for ((ab, wb), bb) in acc.chunks_exact_mut(CHANNEL_BLOCK).zip(l.w.chunks_exact(CHANNEL_BLOCK)).zip(l.rq[0].chunks_exact(CHANNEL_BLOCK)).take(blocks) {
        block(x, wb, ab, bb);
    }
    // Outputs past the last whole block (the 3- and 4-wide heads): one dot product each.
    for ((a, w), b) in acc.iter_mut().zip(l.w.iter()).zip(l.rq[0].iter()).take(O).skip(blocks * CHANNEL_BLOCK) {
        *a = b.wrapping_add(dot(x, w));
    }
}

/// An `i8`-input linear layer ready to be applied to many tokens: where `int8::avx512`'s VNNI
/// kernels run it holds the bias they need (computed once, here), elsewhere just the layer.
/// The encoder builds one per layer and sublayer; one-off uses build it in place.
pub struct PreparedLinear<'l, 'a, const I: usize, const O: usize> {
    l: &'l QLinear<'a, I, O>,
    /// `[O]` bias − 128 · `Σ_i w[o][i]` (zeros where the VNNI kernels do not run).
    #[cfg(tmf_avx512_kernels)]
    offset: [i32; O],
}

impl<'l, 'a, const I: usize, const O: usize> PreparedLinear<'l, 'a, I, O> {
    /// Prepare `l`.
    #[inline]
    pub fn new(l: &'l QLinear<'a, I, O>) -> Self {
        PreparedLinear {
            l,
            // Only for the layers the AVX-512 kernel takes (the heads' 3- and 4-wide outputs
            // and the range MLP's 32-input layer stay portable).
            #[cfg(tmf_avx512_kernels)]
            offset: if super::avx512::Vnni::get().is_some() && super::avx512::handles(I, O) { super::avx512::offset_bias(l.w, &l.rq[0]) } else { [0; O] },
        }
    }
}

/// One block of [`CHANNEL_BLOCK`] outputs: `acc_j = bias_j + x · w_j`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn block<const I: usize, const FOLD: bool>(x: &[i16; I], w: &[[i8; I]], acc: &mut [i32], bias: &[i32]) {
    for ((a, w), b) in acc.iter_mut().zip(w.iter()).zip(bias.iter()) {
        *a = b.wrapping_add(dot::<I, FOLD>(x, w));
    }
}

/// See the x86_64 definition: on `thumbv7em` (`cfg(tmf_arm_dsp)`) the block's rows are walked
/// four inputs at a time with `SXTB16` + `SMLAD` (`int8::dsp`).
#[cfg(tmf_arm_dsp)]
#[inline(always)]
fn block<const I: usize>(x: &super::dsp::Paired<I>, w: &[[i8; I]], acc: &mut [i32], bias: &[i32]) {
    const R: usize = super::dsp::ROWS;
    for ((a, w), b) in acc.chunks_exact_mut(R).zip(w.chunks_exact(R)).zip(bias.chunks_exact(R)) {
        if let (Ok(a), Ok(w), Ok(b)) = (<&mut [i32; R]>::try_from(a), <&[[i8; I]; R]>::try_from(w), <&[i32; R]>::try_from(b)) {
            super::dsp::block_rows(x, w, a, b);
        }
    }
}

/// See the x86_64 definition.
#[cfg(not(any(target_arch = "x86_64", tmf_arm_dsp)))]
#[inline(always)]
fn block<const I: usize, const FOLD: bool>(x: &[i16; I], w: &[[i8; I]], acc: &mut [i32], bias: &[i32]) {
    let mut s = [0i32; CHANNEL_BLOCK];
    for (s, b) in s.iter_mut().zip(bias.iter()) {
        *s = *b;
    }
    for (i, &xi) in x.iter().enumerate() {
        for (s, w) in s.iter_mut().zip(w.iter()) {
            *s = s.wrapping_add((xi as i32).wrapping_mul(w.get(i).copied().unwrap_or(0) as i32));
        }
    }
    for (a, s) in acc.iter_mut().zip(s.iter()) {
        *a = *s;
    }
}

/// Requantised value of output `o` of an accumulated linear layer (before saturation).
#[inline(always)]
fn rq_out<'x, const I: usize, const O: usize>(l: &'x QLinear<'_, I, O>, acc: &'x [i32]) -> impl Iterator<Item = i64> + 'x {
    acc.iter()
        .zip(l.rq[1].iter().zip(l.rq[2].iter()))
        .map(|(&a, (&m, &s))| requant(a, m, s))
}

/// `y = sat8(requant(x W + b))`.
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn linear_i8<const I: usize, const O: usize>(l: &PreparedLinear<'_, '_, I, O>, x: &[i8; I], acc: &mut [i32], y: &mut [i8; O]) {
    #[cfg(tmf_avx512_kernels)]
    if let (Some(vnni), true) = (super::avx512::Vnni::get(), super::avx512::handles(I, O)) {
        return vnni.linear(l.l.w, &l.offset, l.l.rq, x, super::avx512::Out::I8(y));
    }
    #[cfg(tmf_dispatch)]
    if let (Some(avx512), true) = (super::avx512::Avx512::get(), super::avx512::handles(I, O)) {
        return avx512.linear(l.l.w, l.l.rq, &x.map(i16::from), super::avx512::Out::I8(y));
    }
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.int8_linear(l.l, x, acc, |acc| out_i8(l.l, acc, y));
    }
    accumulate(l.l, x, acc);
    out_i8(l.l, acc, y);
}

/// [`linear_i8`]'s output step from the accumulators.
#[inline(always)]
fn out_i8<const I: usize, const O: usize>(l: &QLinear<'_, I, O>, acc: &[i32], y: &mut [i8; O]) {
    for (yo, v) in y.iter_mut().zip(rq_out(l, acc)) {
        *yo = sat8(v);
    }
}

/// A token embedding (`i16` inputs: patch pixels or thermal counts less their zero points,
/// the range MLP's hidden layer) ready for many tokens: a [`PreparedLinear`] whose AVX-512 bias is the
/// one `int8::avx512::linear_i16` needs (`− 32768 · Σ_i w[o][i]` instead of `− 128 · …`).
pub struct Embedding<'l, 'a, const I: usize>(PreparedLinear<'l, 'a, I, DIM>);

impl<'l, 'a, const I: usize> Embedding<'l, 'a, I> {
    /// Prepare `l`.
    #[inline]
    pub fn new(l: &'l QLinear<'a, I, DIM>) -> Self {
        Embedding(PreparedLinear {
            l,
            #[cfg(tmf_avx512_kernels)]
            offset: if super::avx512::Vnni::get().is_some() && super::avx512::handles(I, DIM) { super::avx512::offset_bias_i16(l.w, &l.rq[0]) } else { [0; DIM] },
        })
    }
}

/// `y = sat16(requant(x W + b) + add)`: a token embedding (`add` = positional + modality).
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn linear_embed<const I: usize>(l: &Embedding<'_, '_, I>, x: &[i16; I], acc: &mut [i32], add: &[i16; DIM], y: &mut [i16; DIM]) {
    let Embedding(l) = l;
    #[cfg(tmf_avx512_kernels)]
    if let (Some(vnni), true) = (super::avx512::Vnni::get(), super::avx512::handles(I, DIM)) {
        // sat16(add + v): the residual form on y = add.
        *y = *add;
        return vnni.linear_i16(l.l.w, &l.offset, l.l.rq, x, super::avx512::Out::Residual(y));
    }
    #[cfg(tmf_dispatch)]
    if let (Some(avx512), true) = (super::avx512::Avx512::get(), super::avx512::handles(I, DIM)) {
        *y = *add;
        return avx512.linear(l.l.w, l.l.rq, x, super::avx512::Out::Residual(y));
    }
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.int8_linear(l.l, x, acc, |acc| out_embed(l.l, acc, add, y));
    }
    accumulate(l.l, x, acc);
    out_embed(l.l, acc, add, y);
}

/// [`linear_embed`]'s output step from the accumulators.
#[inline(always)]
fn out_embed<const I: usize>(l: &QLinear<'_, I, DIM>, acc: &[i32], add: &[i16; DIM], y: &mut [i16; DIM]) {
    for ((yo, v), a) in y.iter_mut().zip(rq_out(l, acc)).zip(add.iter()) {
        *yo = sat16(v.wrapping_add(*a as i64));
    }
}

/// `x = sat16(x + requant(h W + b))`: a sublayer joining the residual stream.
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn linear_residual<const I: usize>(l: &PreparedLinear<'_, '_, I, DIM>, h: &[i8; I], acc: &mut [i32], x: &mut [i16; DIM]) {
    #[cfg(tmf_avx512_kernels)]
    if let (Some(vnni), true) = (super::avx512::Vnni::get(), super::avx512::handles(I, DIM)) {
        return vnni.linear(l.l.w, &l.offset, l.l.rq, h, super::avx512::Out::Residual(x));
    }
    #[cfg(tmf_dispatch)]
    if let (Some(avx512), true) = (super::avx512::Avx512::get(), super::avx512::handles(I, DIM)) {
        return avx512.linear(l.l.w, l.l.rq, &h.map(i16::from), super::avx512::Out::Residual(x));
    }
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.int8_linear(l.l, h, acc, |acc| out_residual(l.l, acc, x));
    }
    accumulate(l.l, h, acc);
    out_residual(l.l, acc, x);
}

/// [`linear_residual`]'s output step from the accumulators.
#[inline(always)]
fn out_residual<const I: usize>(l: &QLinear<'_, I, DIM>, acc: &[i32], x: &mut [i16; DIM]) {
    for (xo, v) in x.iter_mut().zip(rq_out(l, acc)) {
        *xo = sat16((*xo as i64).wrapping_add(v));
    }
}

/// `y = sat32(requant(h W + b))`: a head output in Q16 fixed point.
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn linear_q16<const I: usize, const O: usize>(l: &PreparedLinear<'_, '_, I, O>, h: &[i8; I], acc: &mut [i32], y: &mut [i32; O]) {
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.int8_linear(l.l, h, acc, |acc| out_q16(l.l, acc, y));
    }
    accumulate(l.l, h, acc);
    out_q16(l.l, acc, y);
}

/// [`linear_q16`]'s output step from the accumulators.
#[inline(always)]
fn out_q16<const I: usize, const O: usize>(l: &QLinear<'_, I, O>, acc: &[i32], y: &mut [i32; O]) {
    for (yo, v) in y.iter_mut().zip(rq_out(l, acc)) {
        *yo = v.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
    }
}

/// [`accumulate`] for two tokens of one layer (`acc[t][o] = bias_o + x_t · w[o]`): on
/// `thumbv7em` each weight word, once unpacked, serves both tokens (`int8::dsp`); elsewhere the
/// `*_pair` kernels below are two single calls (this form is compiled there for the tests).
#[cfg(any(tmf_arm_dsp, test))]
#[inline(always)]
fn accumulate_pair<const I: usize, const O: usize, X: Copy + Into<i16>>(l: &QLinear<'_, I, O>, x: [&[X; I]; 2], acc: [&mut [i32]; 2]) {
    use super::dsp::{block_rows_pair, pair_two, PAIR_ROWS};
    const { assert!(O.is_multiple_of(PAIR_ROWS)) };
    let [x0, x1] = x;
    let [a0, a1] = acc;
    let xp = pair_two(&x0.map(Into::into), &x1.map(Into::into));
    for (((c0, c1), w), b) in a0.chunks_exact_mut(PAIR_ROWS).zip(a1.chunks_exact_mut(PAIR_ROWS)).zip(l.w.chunks_exact(PAIR_ROWS)).zip(l.rq[0].chunks_exact(PAIR_ROWS)) {
        if let (Ok(w), Ok(b)) = (<&[[i8; I]; PAIR_ROWS]>::try_from(w), <&[i32; PAIR_ROWS]>::try_from(b)) {
            let mut rt = [[0i32; 2]; PAIR_ROWS];
            block_rows_pair(&xp, w, &mut rt, b);
            for ((o0, o1), [t0, t1]) in c0.iter_mut().zip(c1.iter_mut()).zip(rt) {
                (*o0, *o1) = (t0, t1);
            }
        }
    }
}

/// [`linear_i8`] on two tokens (`y_t = sat8(requant(x_t W + b))`), the pair's second
/// accumulators on the stack.
#[inline]
pub fn linear_i8_pair<const I: usize, const O: usize>(l: &PreparedLinear<'_, '_, I, O>, x: [&[i8; I]; 2], acc: &mut [i32], y: [&mut [i8; O]; 2]) {
    let [y0, y1] = y;
    #[cfg(tmf_arm_dsp)]
    {
        let mut acc1 = [0i32; O];
        accumulate_pair(l.l, x, [&mut *acc, &mut acc1[..]]);
        out_i8(l.l, acc, y0);
        out_i8(l.l, &acc1, y1);
    }
    #[cfg(not(tmf_arm_dsp))]
    {
        linear_i8(l, x[0], acc, y0);
        linear_i8(l, x[1], acc, y1);
    }
}

/// [`linear_residual`] on two tokens.
#[inline]
pub fn linear_residual_pair<const I: usize>(l: &PreparedLinear<'_, '_, I, DIM>, h: [&[i8; I]; 2], acc: &mut [i32], x: [&mut [i16; DIM]; 2]) {
    let [x0, x1] = x;
    #[cfg(tmf_arm_dsp)]
    {
        let mut acc1 = [0i32; DIM];
        accumulate_pair(l.l, h, [&mut *acc, &mut acc1[..]]);
        out_residual(l.l, acc, x0);
        out_residual(l.l, &acc1, x1);
    }
    #[cfg(not(tmf_arm_dsp))]
    {
        linear_residual(l, h[0], acc, x0);
        linear_residual(l, h[1], acc, x1);
    }
}

/// [`linear_embed`] on two tokens.
#[inline]
pub fn linear_embed_pair<const I: usize>(l: &Embedding<'_, '_, I>, x: [&[i16; I]; 2], acc: &mut [i32], add: [&[i16; DIM]; 2], y: [&mut [i16; DIM]; 2]) {
    let [y0, y1] = y;
    #[cfg(tmf_arm_dsp)]
    {
        let Embedding(l) = l;
        let mut acc1 = [0i32; DIM];
        accumulate_pair(l.l, x, [&mut *acc, &mut acc1[..]]);
        out_embed(l.l, acc, add[0], y0);
        out_embed(l.l, &acc1, add[1], y1);
    }
    #[cfg(not(tmf_arm_dsp))]
    {
        linear_embed(l, x[0], acc, add[0], y0);
        linear_embed(l, x[1], acc, add[1], y1);
    }
}

/// Tokens per register tile of [`attention_scores_portable`]: 64 `i32` sums on x86_64 (four
/// AVX-512 registers per head), 4 on scalar cores. The bits do not depend on it.
#[cfg(target_arch = "x86_64")]
pub const SCORE_TILE: usize = 64;
/// See the x86_64 definition.
#[cfg(not(target_arch = "x86_64"))]
pub const SCORE_TILE: usize = 4;

/// Raw attention scores of one query against the first `n` tokens, every head at once:
/// `s[h][j] = Σ_{d ∈ head h} q_d · kt[d][j]` (exact: |s| ≤ 16 · 2^14). [`SCORE_TILE`] tokens
/// at a time in local sums, each key row loaded once; tokens past the last whole tile one by one.
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn attention_scores(q: &[i8; DIM], kt: &[[i8; MAX_TOKENS]; DIM], n: usize, s: &mut [[i32; MAX_TOKENS]; HEADS]) {
    #[cfg(tmf_avx512_kernels)]
    if let Some(vnni) = super::avx512::Vnni::get() {
        return vnni.attention_scores(q, kt, n, s);
    }
    #[cfg(tmf_arm_dsp)]
    return super::dsp::attention_scores(q, kt, n, s);
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.int8_attention_scores(q, kt, n, s);
    }
    #[cfg(not(tmf_arm_dsp))]
    attention_scores_portable(q, kt, n, s)
}

/// Store `key` as token `token` of the key table `kt`, in the layout [`attention_scores`] of
/// this build and process reads: `[DIM, tokens]` ([`crate::kernels::store_key_column`]), or
/// groups of four dimensions where `int8::avx512`'s VNNI kernels run.
#[inline]
pub fn store_key(kt: &mut [[i8; MAX_TOKENS]; DIM], token: usize, key: &[i8; DIM]) {
    #[cfg(tmf_avx512_kernels)]
    if let Some(vnni) = super::avx512::Vnni::get() {
        return vnni.store_key(kt, token, key);
    }
    #[cfg(tmf_arm_dsp)]
    return super::dsp::store_key(kt, token, key);
    #[cfg(not(tmf_arm_dsp))]
    crate::kernels::store_key_column(kt, token, key)
}

/// Store `value` as token `token` of the value table `v`, in the layout [`attention_context`]
/// of this build and process reads: `[tokens, DIM]`, or groups of four tokens where
/// `int8::avx512`'s VNNI kernels run.
#[inline]
pub fn store_value(v: &mut [[i8; DIM]; MAX_TOKENS], token: usize, value: &[i8; DIM]) {
    #[cfg(tmf_avx512_kernels)]
    if let Some(vnni) = super::avx512::Vnni::get() {
        return vnni.store_value(v, token, value);
    }
    #[cfg(tmf_arm_dsp)]
    return super::dsp::store_value(v, token, value);
    #[cfg(not(tmf_arm_dsp))]
    if let Some(row) = v.get_mut(token) {
        *row = *value;
    }
}

/// The portable form of [`attention_scores`] (`kt` as `[DIM, tokens]`).
///
/// Inlined always where the run-time tiers (`crate::dispatch`) compile it once per tier.
#[cfg_attr(tmf_dispatch, inline(always))]
#[cfg_attr(not(tmf_dispatch), inline)]
pub fn attention_scores_portable(q: &[i8; DIM], kt: &[[i8; MAX_TOKENS]; DIM], n: usize, s: &mut [[i32; MAX_TOKENS]; HEADS]) {
    let n = n.min(MAX_TOKENS);
    let whole = n / SCORE_TILE;
    for ((sh, qh), kh) in s.iter_mut().zip(q.chunks_exact(HEAD_DIM)).zip(kt.chunks_exact(HEAD_DIM)) {
        for t in 0..whole {
            let cols = t * SCORE_TILE..(t + 1) * SCORE_TILE;
            let mut acc = [0i32; SCORE_TILE];
            for (&qd, kd) in qh.iter().zip(kh.iter()) {
                let Some(Ok(k)) = kd.get(cols.clone()).map(<&[i8; SCORE_TILE]>::try_from) else { continue };
                for (a, &kj) in acc.iter_mut().zip(k) {
                    *a = a.wrapping_add((qd as i32).wrapping_mul(kj as i32));
                }
            }
            if let Some(Ok(out)) = sh.get_mut(cols).map(<&mut [i32; SCORE_TILE]>::try_from) {
                *out = acc;
            }
        }
        for j in whole * SCORE_TILE..n {
            let dot = qh.iter().zip(kh.iter()).fold(0i32, |a, (&qd, kd)| a.wrapping_add((qd as i32).wrapping_mul(kd.get(j).copied().unwrap_or(0) as i32)));
            if let Some(sj) = sh.get_mut(j) {
                *sj = dot;
            }
        }
    }
}

/// Attention context sums of one query: `c_d = Σ_j p[h(d)][j] · v_j[d]` over the first `n`
/// tokens (`h(d)` the head of column `d`), head by head, the head's sums in registers. i32 is
/// exact: P_j ≥ 0 and Σ_j P_j ≤ 2^15 + tokens/2 (each P_j is e_j·⌊2^46/Σe⌋/2^31 rounded), so
/// |c_d| ≤ 128 · (2^15 + 65) < 2^23.
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn attention_context(p: &[[i32; MAX_TOKENS]; HEADS], v: &[[i8; DIM]; MAX_TOKENS], sums: &ValueSums, n: usize) -> [i32; DIM] {
    #[cfg(tmf_avx512_kernels)]
    if let Some(vnni) = super::avx512::Vnni::get() {
        return vnni.attention_context(p, v, n);
    }
    #[cfg(tmf_arm_dsp)]
    return super::dsp::attention_context(p, v, &sums.0, n);
    #[cfg(not(tmf_arm_dsp))]
    {
        let _ = sums;
        #[cfg(tmf_dispatch)]
        if let Some(simd) = crate::dispatch::Simd::detected() {
            return simd.int8_attention_context(p, v, n);
        }
        attention_context_portable(p, v, n)
    }
}

/// What this build's [`attention_context`] needs of the value table once per layer, after the
/// values are stored: on `thumbv7em` the column sums (`int8::dsp::ValueSums`), elsewhere
/// nothing.
pub struct ValueSums(#[cfg(tmf_arm_dsp)] super::dsp::ValueSums);

impl ValueSums {
    /// From the value table `v` (laid out by [`store_value`]) and its first `n` tokens.
    #[inline(always)]
    pub fn new(v: &[[i8; DIM]; MAX_TOKENS], n: usize) -> Self {
        #[cfg(tmf_arm_dsp)]
        return ValueSums(super::dsp::ValueSums::new(v, n));
        #[cfg(not(tmf_arm_dsp))]
        {
            let _ = (v, n);
            ValueSums()
        }
    }
}

/// The portable form of [`attention_context`].
///
/// Inlined always where the run-time tiers (`crate::dispatch`) compile it once per tier.
#[cfg_attr(tmf_dispatch, inline(always))]
#[cfg_attr(not(tmf_dispatch), inline)]
pub fn attention_context_portable(p: &[[i32; MAX_TOKENS]; HEADS], v: &[[i8; DIM]; MAX_TOKENS], n: usize) -> [i32; DIM] {
    let mut acc = [0i32; DIM];
    for (head, (ah, ph)) in acc.chunks_exact_mut(HEAD_DIM).zip(p.iter()).enumerate() {
        let cols = head * HEAD_DIM..(head + 1) * HEAD_DIM;
        let mut sums = [0i32; HEAD_DIM];
        for (&pj, vj) in ph.iter().zip(v.iter()).take(n) {
            for (sc, &vc) in sums.iter_mut().zip(vj.get(cols.clone()).unwrap_or(&[])) {
                *sc = sc.wrapping_add(pj.wrapping_mul(vc as i32));
            }
        }
        for (a, s) in ah.iter_mut().zip(sums) {
            *a = s;
        }
    }
    acc
}

/// GELU by table lookup in place: `x ← table[x + 128]`.
#[inline]
pub fn gelu(table: &[i8; GELU_TABLE], x: &mut [i8]) {
    #[cfg(tmf_avx512_kernels)]
    if let Some(vbmi) = super::avx512::Vbmi::get() {
        return vbmi.gelu(table, x);
    }
    gelu_portable(table, x)
}

/// The portable form of [`gelu`].
#[inline]
pub fn gelu_portable(table: &[i8; GELU_TABLE], x: &mut [i8]) {
    for v in x.iter_mut() {
        *v = table.get((*v as u8 ^ 0x80) as usize).copied().unwrap_or(0);
    }
}


/// Integer LayerNorm of one residual token (`docs/int8-spec.md` §6).
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn layer_norm(n: &QNorm<'_>, x: &[i16; DIM], y: &mut [i8; DIM]) {
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.int8_layer_norm(n, x, y);
    }
    layer_norm_body::<{ cfg!(target_pointer_width = "32") }>(n, x, y);
}

/// The body of [`layer_norm`], its outputs in 32-bit steps ([`layer_norm_output_32`]) when
/// `W32` (inlined into each tier's entry point).
#[inline(always)]
pub(crate) fn layer_norm_body<const W32: bool>(n: &QNorm<'_>, x: &[i16; DIM], y: &mut [i8; DIM]) {
    let (g, rest) = n.p.split_at(DIM);
    let (b, tail) = rest.split_at(DIM);
    let e = tail.first().copied().unwrap_or(1) as i64;
    let q = tail.get(1).copied().unwrap_or(1) as u32;
    // |S| < 2^21 and |d_i| < 2^22 fit i32; V < 2^51 does not.
    let sum: i32 = x.iter().fold(0i32, |s, &v| s.wrapping_add(v as i32));
    let dev = |v: i16| (DIM as i32).wrapping_mul(v as i32).wrapping_sub(sum);
    let var: i64 = x.iter().fold(0i64, |s, &v| {
        let d = dev(v) as i64;
        s.wrapping_add(d.wrapping_mul(d))
    });
    let den = isqrt(((var >> 6).wrapping_add(e)) as u64).max(1);
    // den < 2^23: ⌊V/64⌋ + E < 2^46 (V < 2^51, E < 2^31).
    let r = div_u48(1 << 40, den as u32);
    for (((yo, &xi), &gi), &bi) in y.iter_mut().zip(x.iter()).zip(g.iter()).zip(b.iter()) {
        *yo = if W32 { layer_norm_output_32(dev(xi), r, gi, bi, q) } else { layer_norm_output(dev(xi), r, gi, bi, q) };
    }
}

/// One LayerNorm output: `sat8(rs(rs(d · R, 24) · G + B, Q))` (`docs/int8-spec.md` §6) for
/// `|d| < 2^22`, `R ≤ 2^40`, `Q ∈ [1, 62]`.
#[inline(always)]
fn layer_norm_output(d: i32, r: u64, g: i32, b: i32, q: u32) -> i8 {
    let n = round_shift((d as i64).wrapping_mul(r as i64), 24);
    sat8(round_shift(n.wrapping_mul(g as i64).wrapping_add(b as i64), q))
}

/// [`layer_norm_output`] in 32-bit steps (the Cortex-M7; compiled everywhere so that the host
/// tests check it against the definition):
/// - `d · R` (`|·| < 2^62`) as a high and a low word: the unsigned product of `d` with `R`'s low
///   word, less `R_lo · 2^32` for a negative `d`, plus `d · R_hi · 2^32`;
/// - `n = rs(·, 24) = ⌊(⌊· / 2^23⌋ + 1) / 2⌋`, and `⌊· / 2^23⌋` fits i32 because `|n| ≤ 2^20`
///   (§6: `|d_i| ≤ √V ≤ 8·D`);
/// - `n · G + B` exactly in `i64` (`|·| < 2^52`) and `rs(·, Q) = ⌊(⌊· / 2^(Q−1)⌋ + 1) / 2⌋`.
#[inline(always)]
fn layer_norm_output_32(d: i32, r: u64, g: i32, b: i32, q: u32) -> i8 {
    let (r_lo, r_hi) = (r as u32, (r >> 32) as u32);
    let low = (d as u32 as u64).wrapping_mul(r_lo as u64);
    let hi = ((low >> 32) as u32).wrapping_sub(r_lo & ((d >> 31) as u32)).wrapping_add((d as u32).wrapping_mul(r_hi));
    let t = (((low as u32) >> 23) | (hi << 9)) as i32;
    let n = (t >> 1).wrapping_add(t & 1);
    let m = (n as i64).wrapping_mul(g as i64).wrapping_add(b as i64);
    let t = m.wrapping_shr(q.wrapping_sub(1));
    sat8((t >> 1).wrapping_add(t & 1))
}

const _: () = assert!(NORM_PARAMS == 2 * DIM + 2);

/// Integer softmax in place over `scores[..n]` (`docs/int8-spec.md` §7): raw `q·k` dot
/// products in, Q15 probabilities out.
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn softmax(exp2: &[i32; EXP2_TABLE], m: i32, s: i32, scores: &mut [i32]) {
    #[cfg(tmf_avx512_kernels)]
    if let Some(avx512) = super::avx512::Avx512::get() {
        return avx512.softmax(exp2, m, s, scores);
    }
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.int8_softmax(exp2, m, s, scores);
    }
    softmax_portable(exp2, m, s, scores)
}

/// The portable form of [`softmax`] (the definition the AVX-512 form is tested against).
///
/// Inlined always where the run-time tiers (`crate::dispatch`) compile it once per tier;
/// elsewhere a hint, as the other kernels (on the Cortex-M7 a forced inline here cost 2 M
/// instructions per fusion inference).
#[cfg_attr(tmf_dispatch, inline(always))]
#[cfg_attr(not(tmf_dispatch), inline)]
pub fn softmax_portable(exp2: &[i32; EXP2_TABLE], m: i32, s: i32, scores: &mut [i32]) {
    let max = scores.iter().fold(i32::MIN, |a, &v| a.max(v)) as i64;
    let mut sum = 0u32;
    for v in scores.iter_mut() {
        let e = softmax_term(exp2, m, s, max, *v);
        *v = e as i32;
        sum = sum.wrapping_add(e);
    }
    // 1 ≤ Σe ≤ tokens · 2^15 < 2^23 (the maximum contributes exp2[0] ≥ 1).
    let recip = div_u48(1 << 46, sum);
    for v in scores.iter_mut() {
        *v = softmax_probability(*v as u32, recip);
    }
}


#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::config::{MLP_HIDDEN, PATCH_DIM as PATCH};

    use crate::int8::arith::tests::xorshift;


    /// One layer's accumulators (the portable [`accumulate`]; the AVX-512 linear kernels are
    /// checked through their outputs, `check_requant`), against the definition.
    #[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
    fn check_linear<const I: usize, const O: usize>(next: &mut impl FnMut() -> i8) {
        let mut w = [[0i8; I]; O];
        for (o, row) in w.iter_mut().enumerate() {
            for (i, wi) in row.iter_mut().enumerate() {
                // The extremes (both signs of full scale on one row each) and random bytes.
                *wi = match o {
                    0 => -128,
                    1 => 127,
                    _ if i % 7 == 0 => -128,
                    _ => next(),
                };
            }
        }
        let rq: [[i32; O]; 3] = [core::array::from_fn(|o| o as i32 * 1000 - 7), [1; O], [1; O]];
        let l = QLinear { w: &w, rq: &rq };
        for x in [[-128i8; I], [127; I], core::array::from_fn(|_| next())] {
            let mut acc = [i32::MIN; O];
            accumulate(&l, &x, &mut acc);
            for (o, &a) in acc.iter().enumerate() {
                let want = rq[0][o] + x.iter().zip(w[o].iter()).map(|(&a, &b)| a as i32 * b as i32).sum::<i32>();
                assert_eq!(a, want, "[{O}, {I}] output {o}");
            }
        }
    }

    #[test]
    #[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
    fn gelu_forms_agree() {
        let table: [i8; GELU_TABLE] = core::array::from_fn(|i| (i as u8).wrapping_mul(37).wrapping_add(11) as i8);
        // Every byte, in a 256-long row (whole registers) and a 70-long one (a tail too).
        let all: [i8; 256] = core::array::from_fn(|i| i as u8 as i8);
        for n in [256, 70, 64, 5] {
            let (mut a, mut b) = (all, all);
            gelu(&table, &mut a[..n]);
            gelu_portable(&table, &mut b[..n]);
            assert_eq!(a, b, "n {n}");
            assert_eq!(a[..n].iter().zip(all.iter()).filter(|(y, x)| **y != table[(**x as u8 ^ 0x80) as usize]).count(), 0);
        }
    }

    #[test]
    #[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
    fn softmax_forms_agree() {
        // The shipped exp2 table: round(2^15 · 2^(-f/64)).
        let shipped: [i32; EXP2_TABLE] = core::array::from_fn(|f| libm::round(32768.0 * libm::exp2(-(f as f64) / 64.0)) as i32);
        let mut rng = xorshift(0xd1b5_4a32_d192_ed03);
        // Any table the load-time check accepts (entries in [1, 2^15]).
        let random: [i32; EXP2_TABLE] = core::array::from_fn(|_| 1 + (rng() % (1 << 15)) as i32);
        let cases = [(1, 1 << 30, 20), (15, 1_518_500_250, 24), (16, 123_456_789, 18), (17, i32::MAX, 30), (65, 987_654_321, 22), (MAX_TOKENS, 1 << 30, 21), (MAX_TOKENS, 77, 1), (33, i32::MAX, 31), (MAX_TOKENS, i32::MAX, 40), (100, i32::MAX, 62), (20, 0, 9)];
        for ((n, m, s), exp2) in cases.iter().copied().flat_map(|c| [(c, shipped), (c, random)]) {
            for spread in [0u64, 1 << 8, 1 << 14, 1 << 19] {
                let mut a = [0i32; MAX_TOKENS];
                for v in a.iter_mut().take(n) {
                    // Raw scores within the bound |q·k| ≤ 2^18.
                    *v = (rng() % (spread + 1)) as i32 - (spread / 2) as i32;
                }
                let mut b = a;
                softmax(&exp2, m, s, &mut a[..n]);
                softmax_portable(&exp2, m, s, &mut b[..n]);
                assert_eq!(a, b, "n {n} m {m} s {s} spread {spread}");
            }
        }
    }

    /// The requantised outputs of [`linear_i8`] and [`linear_residual`] (fused into the
    /// AVX-512 kernel where the build has it) against the scalar definitions, saturation included.
    #[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
    fn check_requant<const I: usize, const O: usize>(rng: &mut impl FnMut() -> u64) {
        let w: [[i8; I]; O] = core::array::from_fn(|_| core::array::from_fn(|_| (rng() >> 56) as i8));
        // Multipliers and shifts at their limits on a few outputs (0 and 2^31 − 1; 1 and 62),
        // biases up to ±2^29, the rest random around the values real layers use.
        let rq: [[i32; O]; 3] = [
            core::array::from_fn(|o| match o % 5 {
                0 => (1 << 29) - (rng() % 1000) as i32,
                1 => -(1 << 29) + (rng() % 1000) as i32,
                _ => (rng() % 200_001) as i32 - 100_000,
            }),
            core::array::from_fn(|o| match o % 7 {
                0 => 0,
                1 => i32::MAX,
                _ => (rng() % (1 << 31)) as i32,
            }),
            core::array::from_fn(|o| match o % 11 {
                0 => 1,
                1 => 62,
                _ => 24 + (rng() % 16) as i32,
            }),
        ];
        let l = QLinear { w: &w, rq: &rq };
        let lin = PreparedLinear::new(&l);
        for _ in 0..8 {
            let x: [i8; I] = core::array::from_fn(|_| (rng() >> 56) as i8);
            let res: [i16; O] = core::array::from_fn(|_| (rng() >> 48) as i16);
            let want = |o: usize| requant(rq[0][o] + x.iter().zip(w[o].iter()).map(|(&a, &b)| a as i32 * b as i32).sum::<i32>(), rq[1][o], rq[2][o]);
            let (mut acc, mut y) = ([0i32; MLP_HIDDEN], [0i8; O]);
            linear_i8(&lin, &x, &mut acc, &mut y);
            for (o, &v) in y.iter().enumerate() {
                assert_eq!(v, sat8(want(o)), "[{O}, {I}] i8 output {o}");
            }
            if O == DIM {
                let mut r = [0i16; DIM];
                r.iter_mut().zip(res.iter()).for_each(|(d, s)| *d = *s);
                let lr = QLinear { w: bytemuck::cast_ref::<_, [[i8; I]; DIM]>(&w), rq: bytemuck::cast_ref::<_, [[i32; DIM]; 3]>(&rq) };
                linear_residual(&PreparedLinear::new(&lr), &x, &mut acc, &mut r);
                for (o, &v) in r.iter().enumerate() {
                    assert_eq!(v, sat16(res[o] as i64 + want(o)), "[{O}, {I}] residual output {o}");
                }
            }
        }
    }

    #[test]
    fn embeddings_are_the_requantised_sums() {
        let mut rng = xorshift(0x1405_7b7e_f767_814f);
        check_embedding::<PATCH>(&mut rng); // the patch projections
        check_embedding::<DIM>(&mut rng); // the range MLP's output layer (widened i8 inputs)
    }

    #[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
    fn check_embedding<const I: usize>(rng: &mut impl FnMut() -> u64) {
        let w: [[i8; I]; DIM] = core::array::from_fn(|_| core::array::from_fn(|_| (rng() >> 56) as i8));
        let rq: [[i32; DIM]; 3] = [
            core::array::from_fn(|_| (rng() % 200_001) as i32 - 100_000),
            core::array::from_fn(|_| (rng() % (1 << 31)) as i32),
            core::array::from_fn(|_| 30 + (rng() % 12) as i32),
        ];
        let l = QLinear { w: &w, rq: &rq };
        let emb = Embedding::new(&l);
        let full: [i16; I] = core::array::from_fn(|_| (rng() >> 48) as i16);
        // Full-scale i16 (wider than any input the model sees), the extremes, visible-like bytes.
        for x in [full, [i16::MIN; I], [i16::MAX; I], full.map(|v| v >> 8)] {
            let add: [i16; DIM] = core::array::from_fn(|_| (rng() >> 48) as i16);
            let (mut acc, mut y) = ([0i32; MLP_HIDDEN], [0i16; DIM]);
            linear_embed(&emb, &x, &mut acc, &add, &mut y);
            for (o, &v) in y.iter().enumerate() {
                let sum = rq[0][o] as i64 + x.iter().zip(w[o].iter()).map(|(&a, &b)| a as i64 * b as i64).sum::<i64>();
                // The sum is exact in i32 (the kernel's premise): check it, then requantise it.
                assert!(i32::try_from(sum).is_ok(), "output {o}: the sum leaves i32");
                assert_eq!(v, sat16(requant(sum as i32, rq[1][o], rq[2][o]) + add[o] as i64), "output {o}");
            }
        }
    }

    #[test]
    fn linear_outputs_are_the_requantised_sums() {
        let mut rng = xorshift(0x5851_f42d_4c95_7f2d);
        check_requant::<DIM, DIM>(&mut rng);
        check_requant::<DIM, MLP_HIDDEN>(&mut rng);
        check_requant::<MLP_HIDDEN, DIM>(&mut rng);
    }

    /// `scripts/test.sh` sets `TMF_EXPECT_AVX512` for its native builds on a CPU with AVX-512
    /// VNNI (`vnni`) or VNNI and VBMI (`vnni+vbmi`), so that a `build.rs` or flag change cannot
    /// silently test only the portable forms there.
    #[test]
    fn the_avx512_kernels_are_built_where_expected() {
        let expected = option_env!("TMF_EXPECT_AVX512").unwrap_or("");
        // Through black_box: these are constants of the build, which is the point.
        let (vnni, vbmi) = core::hint::black_box((cfg!(tmf_avx512), cfg!(tmf_avx512_vbmi)));
        match expected {
            "vnni" => assert!(vnni && !vbmi, "TMF_EXPECT_AVX512=vnni: cfg(tmf_avx512) {vnni}, cfg(tmf_avx512_vbmi) {vbmi}"),
            "vnni+vbmi" => assert!(vnni && vbmi, "TMF_EXPECT_AVX512=vnni+vbmi: cfg(tmf_avx512) {vnni}, cfg(tmf_avx512_vbmi) {vbmi}"),
            _ => assert!(vnni || !vbmi, "cfg(tmf_avx512_vbmi) without cfg(tmf_avx512)"),
        }
    }

    #[test]
    fn linear_kernels_give_the_plain_sums() {
        let mut rng = xorshift(0x9e37_79b9_7f4a_7c15);
        let mut next = move || (rng() >> 56) as i8;
        check_linear::<DIM, DIM>(&mut next);
        check_linear::<DIM, MLP_HIDDEN>(&mut next);
        check_linear::<MLP_HIDDEN, DIM>(&mut next);
        check_linear::<32, DIM>(&mut next);
        check_linear::<DIM, 4>(&mut next);
    }

    /// One layout's attention forms (how keys and values are stored, the scores, the context)
    /// against the plain sums, over whole tiles, blocks and passes and their remainders (130,
    /// 65, 129), fewer tokens than one of them, one token, and the AVX-512 layouts' boundaries
    /// (16 tokens per chunk; 128 grouped values); probabilities at both ends of Q15 and between.
    #[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
    pub(in crate::int8) fn check_attention(
        store_key: impl Fn(&mut [[i8; MAX_TOKENS]; DIM], usize, &[i8; DIM]),
        scores: impl Fn(&[i8; DIM], &[[i8; MAX_TOKENS]; DIM], usize, &mut [[i32; MAX_TOKENS]; HEADS]),
        store_value: impl Fn(&mut [[i8; DIM]; MAX_TOKENS], usize, &[i8; DIM]),
        context: impl Fn(&[[i32; MAX_TOKENS]; HEADS], &[[i8; DIM]; MAX_TOKENS], usize) -> [i32; DIM],
    ) {
        let mut rng = xorshift(0x2545_f491_4f6c_dd1d);
        let mut next = move || (rng() >> 56) as i8;
        let k: [[i8; DIM]; MAX_TOKENS] = core::array::from_fn(|_| core::array::from_fn(|_| next()));
        let v: [[i8; DIM]; MAX_TOKENS] = core::array::from_fn(|_| core::array::from_fn(|_| next()));
        let mut q: [i8; DIM] = core::array::from_fn(|_| next());
        q[0] = -128;
        let (mut kt, mut vt) = ([[0i8; MAX_TOKENS]; DIM], [[0i8; DIM]; MAX_TOKENS]);
        for j in 0..MAX_TOKENS {
            store_key(&mut kt, j, &k[j]);
            store_value(&mut vt, j, &v[j]);
        }
        let p: [[i32; MAX_TOKENS]; HEADS] = core::array::from_fn(|h| core::array::from_fn(|j| match (h + j) % 5 {
            0 => 0,
            1 => 1 << 15,
            _ => ((h * 977 + j * 131) % 32769) as i32,
        }));
        for n in [MAX_TOKENS, 65, 3, 1, 7, 8, 16, 128, 129] {
            let mut s = [[i32::MIN; MAX_TOKENS]; HEADS];
            scores(&q, &kt, n, &mut s);
            for (h, sh) in s.iter().enumerate() {
                for (j, &sj) in sh.iter().enumerate().take(n) {
                    let want: i32 = (h * HEAD_DIM..(h + 1) * HEAD_DIM).map(|d| q[d] as i32 * k[j][d] as i32).sum();
                    assert_eq!(sj, want, "n {n} head {h} token {j}");
                }
            }
            for (d, &cd) in context(&p, &vt, n).iter().enumerate() {
                let want: i32 = (0..n).map(|j| p[d / HEAD_DIM][j] * v[j][d] as i32).sum();
                assert_eq!(cd, want, "n {n} column {d}");
            }
        }
    }

    #[test]
    fn attention_kernels_give_the_plain_sums() {
        // This build's and process's forms (portable, or AVX-512 where they run).
        check_attention(store_key, attention_scores, store_value, |p, v, n| attention_context(p, v, &ValueSums::new(v, n), n));
    }

    #[test]
    #[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
    fn the_paired_accumulation_gives_each_token_its_sums() {
        let mut rng = xorshift(0x082e_fa98_ec4e_6c89);
        let mut next = move || (rng() >> 56) as i8;
        let w: [[i8; MLP_HIDDEN]; DIM] = core::array::from_fn(|_| core::array::from_fn(|_| next()));
        let rq: [[i32; DIM]; 3] = [core::array::from_fn(|o| o as i32 * 1000 - 7), [1; DIM], [1; DIM]];
        let l = QLinear { w: &w, rq: &rq };
        let (x0, x1): ([i8; MLP_HIDDEN], [i8; MLP_HIDDEN]) = (core::array::from_fn(|_| next()), [-128; MLP_HIDDEN]);
        let (mut a0, mut a1, mut want) = ([0i32; DIM], [0i32; DIM], [0i32; DIM]);
        accumulate_pair(&l, [&x0, &x1], [&mut a0, &mut a1]);
        accumulate(&l, &x0, &mut want);
        assert_eq!(a0, want);
        accumulate(&l, &x1, &mut want);
        assert_eq!(a1, want);
    }

    #[test]
    fn the_32_bit_layer_norm_output_is_the_definition() {
        // The whole ranges of §6 (|d| < 2^22, 1 ≤ R ≤ 2^40, G and B any i32, Q ∈ [1, 62]) with
        // |n| ≤ 2^20 as the square root guarantees, and their edges.
        let mut rng = xorshift(0xa409_3822_299f_31d0);
        let mut count = 0;
        while count < 20_000 {
            let r = match count % 4 {
                0 => 1 + (rng() >> 24),
                1 => 1 << 40,
                2 => 1 + (rng() >> 40),
                _ => 1 + (rng() >> 33),
            };
            // |d| up to its range or to where |n| reaches 2^20.
            let d_max = ((1u64 << 44) / r).min((1 << 22) - 1);
            let d = (rng() % (2 * d_max + 1)) as i64 as i32 - d_max as i32;
            let n = ((d as i64 * r as i64) + (1 << 23)) >> 24;
            if n.abs() > 1 << 20 {
                continue;
            }
            let g = (rng() >> 32) as i32;
            let b = if count % 3 == 0 { i32::MIN } else { (rng() >> 32) as i32 };
            let q = 1 + (rng() % 62) as u32;
            let want = sat8(round_shift(n * g as i64 + b as i64, q));
            assert_eq!(layer_norm_output_32(d, r, g, b, q), want, "d {d} r {r} g {g} b {b} q {q}");
            count += 1;
        }
    }

    #[test]
    fn saturation() {
        assert_eq!((sat8(200), sat8(-200), sat8(-5)), (127, -128, -5));
        assert_eq!((sat16(1 << 20), sat16(-(1 << 20))), (32767, -32768));
    }

    #[test]
    fn softmax_of_equal_scores_is_uniform_and_ordered_otherwise() {
        let exp2: [i32; EXP2_TABLE] = core::array::from_fn(|f| libm::round(32768.0 * libm::pow(2.0, -(f as f64) / 64.0)) as i32);
        let mut s = [7i32; 4];
        softmax(&exp2, 1 << 30, 30, &mut s);
        assert_eq!(s, [8192; 4]);
        // Gaps of 64 units = one halving each (M/2^s = 1 unit per unit of score).
        let mut s = [0i32, -64, -128];
        softmax(&exp2, 1 << 30, 30, &mut s);
        // 1 : 1/2 : 1/4 of 7/4 → 4/7, 2/7, 1/7 of 2^15.
        assert_eq!(s, [18725, 9362, 4681]);
    }
}
