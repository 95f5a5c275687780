//! The f32 kernels. Each fixes its operation order (tier 2, docs/architecture.md): sums run in
//! increasing index order, no fused multiply-add, transcendental functions from `libm`.

use crate::config::{DIM, HEAD_DIM, MAX_TOKENS};
use crate::weights::{Conv3x3, Linear, Norm};

/// One output row of a 3×3, stride-2, zero-padded convolution over rows of `[column][channel]`:
/// output column `x` reads input columns `2x − 1 ..= 2x + 1` of the three input rows `rows`
/// (`None`: a padding row). Every output is `(0 + Σ taps) + b_o`, the taps in the order kernel row,
/// kernel column, input channel; padding taps are skipped (they would add `+0`).
#[inline]
pub fn conv3x3_s2_row<const I: usize, const O: usize, const WI: usize, const WO: usize>(
    c: &Conv3x3<'_, I, O>,
    rows: [Option<&[[f32; I]; WI]>; 3],
    out: &mut [[f32; O]; WO],
) {
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.conv3x3_s2_row(c, rows, out);
    }
    conv3x3_s2_body(c, rows, out);
}

/// The body of [`conv3x3_s2_row`] (inlined into each tier's entry point).
#[inline(always)]
pub(crate) fn conv3x3_s2_body<const I: usize, const O: usize, const WI: usize, const WO: usize>(
    c: &Conv3x3<'_, I, O>,
    rows: [Option<&[[f32; I]; WI]>; 3],
    out: &mut [[f32; O]; WO],
) {
    for (x, o) in out.iter_mut().enumerate() {
        // Sixteen outputs at a time, each chunk's sums in one local accumulator over all the taps
        // (a vector register; a whole row of outputs lived in memory, every tap waiting on a store).
        let (o_chunks, o_rest) = o.as_chunks_mut::<16>();
        let (b_chunks, b_rest) = c.b.as_chunks::<16>();
        for (t, (oc, bc)) in o_chunks.iter_mut().zip(b_chunks).enumerate() {
            let mut acc = [0.0f32; 16];
            for_each_tap(rows, c.w, x, |p, wr| {
                if let Some(wc) = wr.as_chunks::<16>().0.get(t) {
                    for (a, &wv) in acc.iter_mut().zip(wc) {
                        *a += p * wv;
                    }
                }
            });
            for ((d, a), &b) in oc.iter_mut().zip(acc).zip(bc) {
                *d = a + b;
            }
        }
        // Outputs past the last whole chunk (no stem width has any), one at a time.
        let first = O - o_rest.len();
        for (k, (d, &b)) in o_rest.iter_mut().zip(b_rest).enumerate() {
            let mut a = 0.0f32;
            for_each_tap(rows, c.w, x, |p, wr| a += p * wr.get(first + k).copied().unwrap_or(0.0));
            *d = a + b;
        }
    }
}

/// `f(input, weight row)` for every tap of output column `x` in the order kernel row, kernel
/// column, input channel, padding taps skipped.
#[inline(always)]
fn for_each_tap<const I: usize, const O: usize, const WI: usize>(
    rows: [Option<&[[f32; I]; WI]>; 3],
    w: &[[[f32; O]; I]; 9],
    x: usize,
    mut f: impl FnMut(f32, &[f32; O]),
) {
    for (row, taps) in rows.iter().zip(w.chunks_exact(3)) {
        let Some(row) = row else { continue };
        for (kx, w) in taps.iter().enumerate() {
            let Some(px) = (2 * x + kx).checked_sub(1).and_then(|col| row.get(col)) else { continue };
            for (&p, wr) in px.iter().zip(w) {
                f(p, wr);
            }
        }
    }
}

/// `y = x W + b`: every output is `((0 + x_0 w_0o) + x_1 w_1o) + … + b_o`, inputs in
/// increasing order, then the bias. One row of [`linear_rows`].
#[inline]
pub fn linear<const I: usize, const O: usize>(l: &Linear<'_, I, O>, x: &[f32; I], y: &mut [f32; O]) {
    linear_rows(l, core::array::from_ref(x), core::array::from_mut(y));
}

/// `y[r] = x[r] W + b` for `R` rows (tokens) at once, each output summed exactly as
/// [`linear`] sums it.
///
/// Outputs are produced [`TILE`] at a time for all `R` rows, with the `R × TILE` accumulators
/// in registers for the whole pass over the inputs: each weight is loaded once per `R` rows
/// (the `[in, out]` layout makes each tile row contiguous) and the `R × TILE` sums are
/// independent chains. The order of operations per output is the plain loop's, so the bits are
/// the same for any `R` and `TILE`.
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn linear_rows<const I: usize, const O: usize, const R: usize>(l: &Linear<'_, I, O>, x: &[[f32; I]; R], y: &mut [[f32; O]; R]) {
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.linear_rows(l, x, y);
    }
    linear_tiled::<I, O, R, TILE>(l, x, y);
}

/// [`linear_rows`] with the tile width as a parameter (so tests can check every target's, and
/// the run-time tiers, `crate::dispatch`, can compile it with theirs).
#[inline(always)]
pub(crate) fn linear_tiled<const I: usize, const O: usize, const R: usize, const T: usize>(l: &Linear<'_, I, O>, x: &[[f32; I]; R], y: &mut [[f32; O]; R]) {
    let tiles = O / T;
    for t in 0..tiles {
        let cols = t * T..(t + 1) * T;
        let mut acc = [[0.0f32; T]; R];
        for (i, row) in l.w.iter().enumerate() {
            let w = row.get(cols.clone()).unwrap_or(&[]);
            for (a, xr) in acc.iter_mut().zip(x.iter()) {
                let xi = xr.get(i).copied().unwrap_or(0.0);
                for (a, w) in a.iter_mut().zip(w) {
                    *a += xi * w;
                }
            }
        }
        for (yr, a) in y.iter_mut().zip(acc.iter()) {
            for (d, a) in yr.iter_mut().skip(t * T).zip(a.iter()) {
                *d = *a;
            }
        }
    }
    for (yr, xr) in y.iter_mut().zip(x.iter()) {
        // Outputs past the last whole tile (the 3- and 4-wide heads): the plain loop.
        for (o, yo) in yr.iter_mut().enumerate().skip(tiles * T) {
            *yo = xr.iter().zip(l.w.iter()).fold(0.0f32, |s, (xi, row)| s + xi * row.get(o).copied().unwrap_or(0.0));
        }
        for (yo, b) in yr.iter_mut().zip(l.b.iter()) {
            *yo += b;
        }
    }
}

/// Outputs per register tile of [`linear_rows`], chosen per target so that the
/// `TOKEN_BLOCK × TILE` accumulators fill the vector registers without spilling: four AVX-512
/// registers per row, two AVX, two SSE, and four scalar FPU registers elsewhere (Cortex-M7).
/// The bits do not depend on it.
#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
pub const TILE: usize = 64;
/// See the AVX-512 definition.
#[cfg(all(target_arch = "x86_64", target_feature = "avx", not(target_feature = "avx512f")))]
pub const TILE: usize = 16;
/// See the AVX-512 definition.
#[cfg(all(target_arch = "x86_64", not(target_feature = "avx")))]
pub const TILE: usize = 8;
/// See the AVX-512 definition.
#[cfg(not(target_arch = "x86_64"))]
pub const TILE: usize = 4;

/// Tokens per block of [`linear_rows`] in the encoder and the patch embedding.
pub const TOKEN_BLOCK: usize = 4;

/// LayerNorm over one token: biased variance, `((x - mean) * rstd) * g + b`. One row of
/// [`layer_norm_rows`].
#[inline]
pub fn layer_norm(n: &Norm<'_>, eps: f32, x: &[f32; DIM], y: &mut [f32; DIM]) {
    layer_norm_rows(n, eps, core::array::from_ref(x), core::array::from_mut(y));
}

/// LayerNorm over `R` tokens at once, each exactly as [`layer_norm`]: the mean and the
/// variance are sums in increasing index order per token, interleaved across the `R` tokens
/// so their serial chains of additions run side by side.
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn layer_norm_rows<const R: usize>(n: &Norm<'_>, eps: f32, x: &[[f32; DIM]; R], y: &mut [[f32; DIM]; R]) {
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.layer_norm_rows(n, eps, x, y);
    }
    layer_norm_body(n, eps, x, y);
}

/// The body of [`layer_norm_rows`] (inlined into each tier's entry point).
#[inline(always)]
pub(crate) fn layer_norm_body<const R: usize>(n: &Norm<'_>, eps: f32, x: &[[f32; DIM]; R], y: &mut [[f32; DIM]; R]) {
    let inv = 1.0 / DIM as f32;
    let mut mean = [0.0f32; R];
    for i in 0..DIM {
        for (m, xr) in mean.iter_mut().zip(x) {
            *m += xr.get(i).copied().unwrap_or(0.0);
        }
    }
    let mean = mean.map(|m| m * inv);
    let mut var = [0.0f32; R];
    for i in 0..DIM {
        for ((s, xr), m) in var.iter_mut().zip(x).zip(mean) {
            let d = xr.get(i).copied().unwrap_or(0.0) - m;
            *s += d * d;
        }
    }
    for (((yr, xr), m), v) in y.iter_mut().zip(x).zip(mean).zip(var) {
        let rstd = 1.0 / libm::sqrtf(v * inv + eps);
        for (((yo, xi), g), b) in yr.iter_mut().zip(xr).zip(n.g.iter()).zip(n.b.iter()) {
            *yo = (xi - m) * rstd * g + b;
        }
    }
}

/// Exact (erf) GELU in place: `x * 0.5 * (1 + erf(x / √2))`, erf exactly as `libm::erff`.
///
/// On x86_64, two passes per chunk of 64: most pre-activations (93 % in the shipped model)
/// fall in `libm::erff`'s first interval, `2^-28 ≤ |u| < 0.84375`, where it returns
/// `u + u·P(u²)/Q(u²)`; the first pass evaluates that for every element without a branch (it
/// vectorises) and keeps it where it applies; the second calls `libm::erff` for the rest. Same
/// bits as the call on each element: `tests/expf.rs` checks all 2^32 inputs. Scalar cores
/// call `libm::erff` on each element: there the extra pass cost more instructions and more
/// input-dependence than it saved (Cortex-M7, `tmf-fw/README.md`).
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn gelu(x: &mut [f32]) {
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.gelu(x);
    }
    gelu_body(x);
}

/// The body of [`gelu`] (inlined into each tier's entry point).
#[inline(always)]
pub(crate) fn gelu_body(x: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        const CHUNK: usize = 64;
        for chunk in x.chunks_mut(CHUNK) {
            let mut rest = [false; CHUNK];
            for (v, r) in chunk.iter_mut().zip(rest.iter_mut()) {
                let u = *v * core::f32::consts::FRAC_1_SQRT_2;
                let ix = u.to_bits() & 0x7fff_ffff;
                *r = !(0x3180_0000..0x3f58_0000).contains(&ix);
                let e = erf_first_interval(u);
                if !*r {
                    *v = *v * 0.5 * (1.0 + e);
                }
            }
            for (v, r) in chunk.iter_mut().zip(rest) {
                if r {
                    *v = gelu_libm(*v);
                }
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    for v in x.iter_mut() {
        *v = gelu_libm(*v);
    }
}

/// GELU of one value through `libm::erff`: the definition the fast path must reproduce.
#[inline(always)]
fn gelu_libm(v: f32) -> f32 {
    v * 0.5 * (1.0 + libm::erff(v * core::f32::consts::FRAC_1_SQRT_2))
}

/// `libm::erff(u)` for `2^-28 ≤ |u| < 0.84375` (FreeBSD `s_erff.c`: the same constants and
/// operations in the same order): `u + u · P(u²) / Q(u²)`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn erf_first_interval(u: f32) -> f32 {
    let c = f32::from_bits;
    let z = u * u;
    let r = c(0x3e03_75d4) + z * (c(0xbea6_6beb) + z * (c(0xbce9_528f) + z * (c(0xbbbd_1489) + z * c(0xb7c7_56b1))));
    let s = 1.0 + z * (c(0x3ecb_bbce) + z * (c(0x3d85_2a63) + z * (c(0x3ba6_8116) + z * (c(0x390a_ee49) + z * c(0xb684_e21a)))));
    u + u * (r / s)
}

/// Softmax in place over the first `n` entries of each of `R` rows: subtract the row's
/// maximum, [`expf`], divide by the row's sum.
///
/// Each row is exactly the one-row softmax: the maximum is order-free, the exponentials have
/// no dependency between elements (they vectorise), and each row's sum runs in increasing
/// index order. The rows are interleaved so that their `R` sums, each a serial chain of
/// additions, run side by side.
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn softmax_rows<const R: usize>(rows: &mut [[f32; MAX_TOKENS]; R], n: usize) {
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.softmax_rows(rows, n);
    }
    softmax_body::<R, VECTOR_TRUNC>(rows, n);
}

/// The body of [`softmax_rows`], its exponential truncating as [`expf_with`]`::<MAGIC>`
/// (inlined into each tier's entry point).
#[inline(always)]
pub(crate) fn softmax_body<const R: usize, const MAGIC: bool>(rows: &mut [[f32; MAX_TOKENS]; R], n: usize) {
    let n = n.min(MAX_TOKENS);
    let mut max = [f32::NEG_INFINITY; R];
    for (m, row) in max.iter_mut().zip(rows.iter()) {
        *m = row_max(row.get(..n).unwrap_or(&[]));
    }
    for (row, m) in rows.iter_mut().zip(max) {
        for v in row.get_mut(..n).unwrap_or(&mut []) {
            *v = expf_with::<MAGIC>(*v - m);
        }
    }
    let mut sum = [0.0f32; R];
    for j in 0..n {
        for (s, row) in sum.iter_mut().zip(rows.iter()) {
            *s += row.get(j).copied().unwrap_or(0.0);
        }
    }
    for (row, s) in rows.iter_mut().zip(sum) {
        for v in row.get_mut(..n).unwrap_or(&mut []) {
            *v /= s;
        }
    }
}

/// The largest non-NaN entry (`-inf` if none), as `if v > m { v } else { m }` over the row.
///
/// x86_64: in [`MAX_LANES`] interleaved partial maxima (a serial chain of compare-selects does
/// not vectorise). The maximum of a set does not depend on the order, except which of `+0` and
/// `-0` is kept when both are the maximum; the softmax only subtracts it from each entry and
/// exponentiates, where the two give the same bits (`expf(±0) = 1`, `v − ±0 = v` otherwise).
/// Scalar cores: the serial fold (on the M7 the partial maxima cost instructions and widen the
/// f32 instruction spread across inputs; `tmf-fw/README.md`).
#[cfg(not(target_arch = "x86_64"))]
#[inline]
fn row_max(row: &[f32]) -> f32 {
    row.iter().fold(f32::NEG_INFINITY, |m, &v| if v > m { v } else { m })
}

/// Partial maxima of [`row_max`] on x86_64: one AVX-512 register of `f32`.
#[cfg(target_arch = "x86_64")]
const MAX_LANES: usize = 16;

/// See the other definition.
#[cfg(target_arch = "x86_64")]
#[inline]
fn row_max(row: &[f32]) -> f32 {
    let (chunks, tail) = row.as_chunks::<MAX_LANES>();
    let mut m = [f32::NEG_INFINITY; MAX_LANES];
    for c in chunks {
        for (m, &v) in m.iter_mut().zip(c.iter()) {
            *m = if v > *m { v } else { *m };
        }
    }
    m.iter().chain(tail.iter()).fold(f32::NEG_INFINITY, |m, &v| if v > m { v } else { m })
}

/// `t` truncated toward zero, as C's `(int)t` in libm's `expf`, exact for `|t| < 2^22`, which
/// covers every `t` whose `k` [`expf`] keeps (|x| ≤ 104, so |t| ≤ 151); other values (NaN,
/// huge) give some integer, never a panic, and `expf` selects its special result for them.
///
/// The form for x86_64 with AVX2 (AVX2 builds and the run-time AVX2 and AVX-512 tiers): through the
/// `1.5 · 2^23` rounding constant and a correction toward zero, all vector-friendly
/// operations. Rust's saturating `as i32` is lowered lane by lane there (scalar conversions,
/// NaN and range fix-ups, re-insertion), which made the exponential the softmax's largest
/// cost. Elsewhere, the cast ([`trunc_i32`]): one instruction on the M7, and on baseline
/// x86-64 (SSE2) the constant form was slower for the whole pass.
#[inline(always)]
fn trunc_i32_magic(t: f32) -> i32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2^23: t + MAGIC holds round(t) in its low bits
    let r = (t + MAGIC) - MAGIC; // nearest integer (|t| < 2^22)
    let r = if t >= 0.0 {
        if r > t { r - 1.0 } else { r }
    } else if r < t {
        r + 1.0
    } else {
        r
    };
    ((r + MAGIC).to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32)
}

/// Whether this build's [`expf`] truncates through [`trunc_i32_magic`] (AVX2 builds) or the
/// cast (elsewhere). The run-time tiers above the baseline (`crate::dispatch`) use the magic form too.
const VECTOR_TRUNC: bool = cfg!(all(target_arch = "x86_64", target_feature = "avx2"));

/// The truncation of [`expf_with`]: [`trunc_i32_magic`] or the cast, the same integer for
/// every `t` whose `k` is kept.
#[inline(always)]
fn trunc_i32<const MAGIC: bool>(t: f32) -> i32 {
    if MAGIC { trunc_i32_magic(t) } else { t as i32 }
}

/// `e^x`, bit-identical to `libm::expf` for every `f32` (FreeBSD `e_expf.c`: the same
/// constants and the same operations in the same order), with the branches turned into
/// selects: no call, so a loop over it vectorises, and on scalar cores the full evaluation is
/// forced for every input (`computed`: `core::hint::black_box`), so its cost does not depend
/// on the input. `tests/expf.rs` compares all 2^32 inputs.
#[inline(always)]
pub fn expf(x: f32) -> f32 {
    expf_with::<VECTOR_TRUNC>(x)
}

/// [`expf`] with the truncation chosen by `MAGIC` (`trunc_i32`): the same bits either way
/// (`tests/expf.rs` checks both forms on all 2^32 inputs).
#[inline(always)]
pub fn expf_with<const MAGIC: bool>(x: f32) -> f32 {
    // The bit patterns of libm's constants (ln 2 split hi/lo, 1/ln 2, the rational-approximation
    // coefficients).
    const LN2_HI: f32 = f32::from_bits(0x3f31_7200);
    const LN2_LO: f32 = f32::from_bits(0x35bf_be8e);
    const INV_LN2: f32 = f32::from_bits(0x3fb8_aa3b);
    const P1: f32 = f32::from_bits(0x3e2a_aa8f); // 0xaaaa8f.0p-26
    const P2: f32 = f32::from_bits(0xbb35_5215); // -0xb55215.0p-32
    let bits = x.to_bits();
    let negative = bits >> 31 != 0;
    let hx = bits & 0x7fff_ffff;
    // Argument reduction x = k ln2 + r, |r| ≤ ln2 / 2 (k = 0 near zero gives hi = x, lo = 0).
    let half = if negative { -0.5 } else { 0.5 };
    let k_far = trunc_i32::<MAGIC>(INV_LN2 * x + half); // |x| > 1.5 ln2
    let k_near = if negative { -1 } else { 1 }; // 0.5 ln2 < |x| ≤ 1.5 ln2
    let k = if hx > 0x3f85_1592 { k_far } else if hx > 0x3eb1_7218 { k_near } else { 0 };
    let kf = k as f32;
    let hi = x - kf * LN2_HI;
    let lo = kf * LN2_LO;
    let r = hi - lo;
    let xx = r * r;
    let c = r - xx * (P1 + xx * P2);
    let y = 1.0 + (r * c / (2.0 - c) - lo + hi);
    // scalbnf(y, k): a pre-scale when 2^k is not a normal f32, then one multiply (as libm).
    let pow2 = |n: i32| f32::from_bits(((0x7f + n.clamp(-126, 127)) as u32) << 23);
    let (pre, n) = if k < -126 {
        (f32::from_bits(0x0c80_0000), k + 102) // 2^-102
    } else if k > 127 {
        (f32::from_bits(0x7f00_0000), k - 127) // 2^127
    } else {
        (1.0, k)
    };
    // `k = 0` scales by 1 · 1: exactly `y`, as libm returns it.
    let scaled = computed((y * pre) * pow2(n));
    if hx > 0x7f80_0000 {
        x // NaN
    } else if hx >= 0x42b1_7218 && !negative {
        x * f32::from_bits(0x7f00_0000) // overflow: +inf
    } else if hx >= 0x42cf_f1b5 && negative {
        0.0 // underflow to zero
    } else if hx <= 0x3900_0000 {
        1.0 + x // |x| ≤ 2^-14
    } else {
        scaled
    }
}

/// `v`, computed on every path: on scalar cores through [`core::hint::black_box`], so that LLVM
/// cannot move the work behind a value into the branches that use it. In [`expf`] it did, and
/// the inputs that select a cheap result (`|x| ≤ 2^-14`: every softmax row's maximum, and all
/// the equal scores of a flat image) skip the evaluation, and the Cortex-M7's f32 instruction
/// count would vary with the image by more than the 1 % budget (`docs/architecture.md`; figures
/// in `tmf-fw/README.md`). `black_box` is best-effort by its own contract and
/// changes no value, only what is computed: `tmf-fw/report.sh` measures the spread and fails
/// over 1 %. On x86_64 the identity: there the softmax's loop over [`expf`] vectorises, which an
/// opaque value would prevent, and the budget is the M7's.
#[inline(always)]
fn computed<T>(v: T) -> T {
    #[cfg(not(target_arch = "x86_64"))]
    return core::hint::black_box(v);
    #[cfg(target_arch = "x86_64")]
    v
}

/// Store `key` as column `token` of the transposed key table `kt` (`[DIM, tokens]`); f32 and
/// int8 keys alike.
#[inline]
pub fn store_key_column<T: Copy>(kt: &mut [[T; MAX_TOKENS]; DIM], token: usize, key: &[T; DIM]) {
    for (row, kd) in kt.iter_mut().zip(key.iter()) {
        if let Some(slot) = row.get_mut(token) {
            *slot = *kd;
        }
    }
}

/// Attention scores of `R` queries (one head each) against the first `n` tokens:
/// `rows[r][j] = (Σ_d q[r][d] kt[d][j]) · scale`, `d` increasing from 0 — a dot product per
/// token, bit for bit. [`TILE`] tokens at a time for all `R` queries, in local accumulators
/// (registers): each key row is loaded once for the `R` queries and the `R × TILE` sums are
/// independent chains. `kt_head` is the head's `HEAD_DIM` rows of the transposed key table.
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn attention_scores_rows<const R: usize>(
    q: &[[f32; HEAD_DIM]; R],
    kt_head: &[[f32; MAX_TOKENS]; HEAD_DIM],
    scale: f32,
    rows: &mut [[f32; MAX_TOKENS]; R],
    n: usize,
) {
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.attention_scores_rows(q, kt_head, scale, rows, n);
    }
    attention_scores_tiled::<R, TILE>(q, kt_head, scale, rows, n);
}

/// [`attention_scores_rows`] with the tile width `T` as a parameter (inlined into each tier's
/// entry point).
#[inline(always)]
pub(crate) fn attention_scores_tiled<const R: usize, const T: usize>(
    q: &[[f32; HEAD_DIM]; R],
    kt_head: &[[f32; MAX_TOKENS]; HEAD_DIM],
    scale: f32,
    rows: &mut [[f32; MAX_TOKENS]; R],
    n: usize,
) {
    let n = n.min(MAX_TOKENS);
    let whole = n / T;
    for t in 0..whole {
        let cols = t * T..(t + 1) * T;
        let mut acc = [[0.0f32; T]; R];
        for (d, kd) in kt_head.iter().enumerate() {
            let Some(Ok(k)) = kd.get(cols.clone()).map(<&[f32; T]>::try_from) else { continue };
            for (ar, qr) in acc.iter_mut().zip(q) {
                let qd = qr.get(d).copied().unwrap_or(0.0);
                for (a, kj) in ar.iter_mut().zip(k) {
                    *a += qd * kj;
                }
            }
        }
        for (row, ar) in rows.iter_mut().zip(acc) {
            for (sj, a) in row.get_mut(cols.clone()).unwrap_or(&mut []).iter_mut().zip(ar) {
                *sj = a * scale;
            }
        }
    }
    // Tokens past the last whole tile: the plain dot product.
    for j in whole * T..n {
        for (row, qr) in rows.iter_mut().zip(q) {
            let dot = qr.iter().zip(kt_head).fold(0.0f32, |s, (qd, kd)| s + qd * kd.get(j).copied().unwrap_or(0.0));
            if let Some(sj) = row.get_mut(j) {
                *sj = dot * scale;
            }
        }
    }
}

/// Attention contexts of `R` queries for one head: `Σ_j p[r][j] v_j[head]` over the first `n`
/// tokens, `j` increasing, summed in local arrays (registers); each value row is loaded once
/// for the `R` queries and their `R` sums are independent chains.
#[cfg_attr(target_arch = "x86_64", inline(never))]
#[cfg_attr(not(target_arch = "x86_64"), inline)]
pub fn attention_context_rows<const R: usize>(p: &[[f32; MAX_TOKENS]; R], n: usize, v: &[[f32; DIM]], head: usize) -> [[f32; HEAD_DIM]; R] {
    #[cfg(tmf_dispatch)]
    if let Some(simd) = crate::dispatch::Simd::detected() {
        return simd.attention_context_rows(p, n, v, head);
    }
    attention_context_body(p, n, v, head)
}

/// The body of [`attention_context_rows`] (inlined into each tier's entry point).
#[inline(always)]
pub(crate) fn attention_context_body<const R: usize>(p: &[[f32; MAX_TOKENS]; R], n: usize, v: &[[f32; DIM]], head: usize) -> [[f32; HEAD_DIM]; R] {
    let cols = head * HEAD_DIM..(head + 1) * HEAD_DIM;
    let mut acc = [[0.0f32; HEAD_DIM]; R];
    for (j, vj) in v.iter().enumerate().take(n) {
        let Some(Ok(vh)) = vj.get(cols.clone()).map(<&[f32; HEAD_DIM]>::try_from) else { continue };
        let pj: [f32; R] = core::array::from_fn(|r| p.get(r).and_then(|pr| pr.get(j)).copied().unwrap_or(0.0));
        for (ar, pj) in acc.iter_mut().zip(pj) {
            for (c, vv) in ar.iter_mut().zip(vh) {
                *c += pj * vv;
            }
        }
    }
    acc
}

/// `Σ a_i b_i` in increasing `i`.
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).fold(0.0f32, |s, (x, y)| s + x * y)
}

/// `x += y` elementwise.
#[inline]
pub fn add_assign(x: &mut [f32], y: &[f32]) {
    for (a, b) in x.iter_mut().zip(y) {
        *a += b;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The convolution's definition, one output at a time: `(0 + Σ taps) + b`, taps in the order
    /// kernel row, kernel column, input channel, padding skipped.
    #[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
    fn conv_reference<const I: usize, const O: usize, const WI: usize, const WO: usize>(
        c: &Conv3x3<'_, I, O>,
        rows: [Option<&[[f32; I]; WI]>; 3],
    ) -> [[f32; O]; WO] {
        let mut out = [[0.0f32; O]; WO];
        for (x, o) in out.iter_mut().enumerate() {
            for (oc, d) in o.iter_mut().enumerate() {
                let mut a = 0.0f32;
                for (ky, row) in rows.iter().enumerate() {
                    let Some(row) = row else { continue };
                    for kx in 0..3 {
                        let Some(col) = (2 * x + kx).checked_sub(1) else { continue };
                        for ch in 0..I {
                            a += row[col][ch] * c.w[3 * ky + kx][ch][oc];
                        }
                    }
                }
                *d = a + c.b[oc];
            }
        }
        out
    }

    #[test]
    fn the_stem_convolution_sums_as_its_definition_in_whole_chunks_and_the_rest() {
        // 20 outputs: one 16-output chunk and four left over; 3 input channels; 10 columns → 5.
        let v = |i: usize| ((i * 7919) % 211) as f32 / 37.0 - 2.8;
        let w: [[[f32; 20]; 3]; 9] = core::array::from_fn(|k| core::array::from_fn(|c| core::array::from_fn(|o| v(k * 60 + c * 20 + o))));
        let b: [f32; 20] = core::array::from_fn(|o| v(1000 + o));
        let conv = Conv3x3 { w: &w, b: &b };
        let input: [[[f32; 3]; 10]; 3] = core::array::from_fn(|r| core::array::from_fn(|x| core::array::from_fn(|c| v(2000 + r * 30 + x * 3 + c))));
        for rows in [[Some(&input[0]), Some(&input[1]), Some(&input[2])], [None, Some(&input[0]), Some(&input[1])], [Some(&input[2]), None, None]] {
            let mut got = [[f32::NAN; 20]; 5];
            conv3x3_s2_row(&conv, rows, &mut got);
            let want = conv_reference(&conv, rows);
            assert_eq!(got.map(|r| r.map(f32::to_bits)), want.map(|r| r.map(f32::to_bits)));
        }
    }

    #[test]
    #[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
    fn softmax_sums_to_one_and_orders() {
        let mut rows = [[0.0f32; MAX_TOKENS]; 1];
        rows[0][..3].copy_from_slice(&[1.0, 2.0, 3.0]);
        softmax_rows(&mut rows, 3);
        let x = &rows[0][..3];
        assert!((x.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(x[0] < x[1] && x[1] < x[2]);
        // Known value: e^1 / (e^1 + e^2 + e^3) = 0.09003057.
        assert!((x[0] - 0.090_030_57).abs() < 1e-7);
    }

    #[test]
    fn gelu_known_values() {
        let mut x = [0.0f32, 1.0, -1.0, 3.0];
        gelu(&mut x);
        // GELU(1) = 0.8413447, GELU(-1) = -0.1586553, GELU(3) = 2.9959502.
        assert_eq!(x[0], 0.0);
        assert!((x[1] - 0.841_344_7).abs() < 1e-6);
        assert!((x[2] + 0.158_655_3).abs() < 1e-6);
        assert!((x[3] - 2.995_950_2).abs() < 1e-6);
    }

    #[test]
    fn linear_is_x_w_plus_b() {
        let w = [[1.0f32, 2.0], [3.0, 4.0], [5.0, 6.0]];
        let b = [0.5f32, -0.5];
        let l = Linear::<3, 2> { w: &w, b: &b };
        let mut y = [9.0f32; 2];
        linear(&l, &[1.0, 0.0, -1.0], &mut y);
        assert_eq!(y, [1.0 - 5.0 + 0.5, 2.0 - 6.0 - 0.5]);
    }

    #[test]
    #[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
    fn linear_rows_gives_each_row_the_bits_of_linear() {
        // Values with long mantissas, so that any change in the order of the additions shows.
        let w: [[f32; 67]; 5] = core::array::from_fn(|i| core::array::from_fn(|o| 1.0 / (1.0 + (i * 67 + o) as f32) - 0.3));
        let b: [f32; 67] = core::array::from_fn(|o| 0.1 / (3.0 + o as f32));
        let l = Linear::<5, 67> { w: &w, b: &b };
        let x: [[f32; 5]; TOKEN_BLOCK] = core::array::from_fn(|r| core::array::from_fn(|i| 1.7 / (1.0 + (r * 5 + i) as f32) - 0.4));
        // Every target's tile width, whichever this build uses.
        let mut tiled = [[[0.0f32; 67]; TOKEN_BLOCK]; 5];
        linear_rows(&l, &x, &mut tiled[0]);
        linear_tiled::<5, 67, TOKEN_BLOCK, 4>(&l, &x, &mut tiled[1]);
        linear_tiled::<5, 67, TOKEN_BLOCK, 8>(&l, &x, &mut tiled[2]);
        linear_tiled::<5, 67, TOKEN_BLOCK, 16>(&l, &x, &mut tiled[3]);
        linear_tiled::<5, 67, TOKEN_BLOCK, 64>(&l, &x, &mut tiled[4]);
        for (r, xr) in x.iter().enumerate() {
            let mut one = [0.0f32; 67];
            linear(&l, xr, &mut one);
            let plain: [f32; 67] = core::array::from_fn(|o| w.iter().zip(xr).fold(0.0f32, |s, (wi, xi)| s + xi * wi[o]) + b[o]);
            assert_eq!(one.map(f32::to_bits), plain.map(f32::to_bits));
            for rows in &tiled {
                assert_eq!(rows[r].map(f32::to_bits), plain.map(f32::to_bits));
            }
        }
    }

    #[test]
    #[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
    fn attention_kernels_give_the_bits_of_the_plain_sums() {
        let q: [[f32; HEAD_DIM]; TOKEN_BLOCK] = core::array::from_fn(|r| core::array::from_fn(|d| 0.9 / (1.0 + (d + 5 * r) as f32) - 0.2));
        let kt: [[f32; MAX_TOKENS]; HEAD_DIM] =
            core::array::from_fn(|d| core::array::from_fn(|j| 1.3 / (2.0 + (d * MAX_TOKENS + j) as f32) - 0.01));
        let v: [[f32; DIM]; MAX_TOKENS] = core::array::from_fn(|j| core::array::from_fn(|c| 0.7 / (1.0 + (j + 3 * c) as f32) - 0.05));
        // Whole tiles, a remainder, no whole tile at all, and every model's token count.
        for n in [1, TILE - 1, TILE, TILE + 1, 2 * TILE + 3, 65, MAX_TOKENS].map(|n| n.min(MAX_TOKENS)) {
            let mut rows = [[f32::NAN; MAX_TOKENS]; TOKEN_BLOCK];
            attention_scores_rows(&q, &kt, 0.25, &mut rows, n);
            let mut one = [[f32::NAN; MAX_TOKENS]; 1];
            attention_scores_rows(core::array::from_ref(&q[TOKEN_BLOCK - 1]), &kt, 0.25, &mut one, n);
            assert_eq!(one[0].map(f32::to_bits), rows[TOKEN_BLOCK - 1].map(f32::to_bits), "one row = the block's row");
            for (r, row) in rows.iter().enumerate() {
                for (j, &got) in row[..n].iter().enumerate() {
                    let plain = q[r].iter().zip(&kt).fold(0.0f32, |s, (qd, kd)| s + qd * kd[j]) * 0.25;
                    assert_eq!(got.to_bits(), plain.to_bits(), "n = {n}, row {r}, token {j}");
                }
                assert!(row[n..].iter().all(|x| x.is_nan()), "wrote past the token count");
            }
            for head in 0..DIM / HEAD_DIM {
                let got = attention_context_rows(&rows, n, &v, head);
                for (r, gr) in got.iter().enumerate() {
                    for (c, g) in gr.iter().enumerate() {
                        let plain = rows[r][..n].iter().zip(&v).fold(0.0f32, |s, (p, vj)| s + p * vj[head * HEAD_DIM + c]);
                        assert_eq!(g.to_bits(), plain.to_bits(), "n = {n}, row {r}, head {head}, column {c}");
                    }
                }
            }
        }
    }

    #[test]
    fn layer_norm_standardises() {
        let g = [1.0f32; DIM];
        let b = [0.0f32; DIM];
        let n = Norm { g: &g, b: &b };
        let mut x = [0.0f32; DIM];
        for (i, v) in x.iter_mut().enumerate() {
            *v = i as f32;
        }
        let mut y = [0.0f32; DIM];
        layer_norm(&n, 1e-5, &x, &mut y);
        let mean: f32 = y.iter().sum::<f32>() / DIM as f32;
        let var: f32 = y.iter().map(|v| v * v).sum::<f32>() / DIM as f32;
        assert!(mean.abs() < 1e-5);
        assert!((var - 1.0).abs() < 1e-4);
    }
}
