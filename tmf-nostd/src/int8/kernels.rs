//! The integer kernels of the int8 path (`docs/int8-spec.md`). Every operation is exact
//! integer arithmetic; the one rounding rule is [`round_shift`]. The load-time checks of
//! [`super::weights`] bound every intermediate, so the `wrapping_*` operations below never
//! actually wrap (they only keep panic paths out of debug builds).

use super::weights::{QLinear, QNorm, EXP2_TABLE, GELU_TABLE, NORM_PARAMS};
use crate::config::DIM;

/// The one rounding rule: `round_shift(x, s) = floor((x + 2^(s-1)) / 2^s)` for `s ≥ 1`
/// (round half up, arithmetic shift), and `x` for `s = 0`. `s` must be below 63.
#[inline(always)]
pub fn round_shift(x: i64, s: u32) -> i64 {
    if s == 0 {
        x
    } else {
        x.wrapping_add(1i64.wrapping_shl(s - 1)).wrapping_shr(s)
    }
}

/// Fixed-point requantisation: `round_shift(acc · m, s)`.
#[inline(always)]
pub fn requant(acc: i64, m: i32, s: i32) -> i64 {
    round_shift(acc.wrapping_mul(m as i64), s as u32)
}

/// Saturate to `i8`.
#[inline(always)]
pub fn sat8(v: i64) -> i8 {
    v.clamp(i8::MIN as i64, i8::MAX as i64) as i8
}

/// Saturate to `i16`.
#[inline(always)]
pub fn sat16(v: i64) -> i16 {
    v.clamp(i16::MIN as i64, i16::MAX as i64) as i16
}

/// Output channels per block of [`accumulate`].
pub const ROWS: usize = 4;

/// `Σ_i x_i · w_i` (exact in `i32` by the load-time bounds; order irrelevant).
///
/// LLVM maps a long `i16 × i8 → i32` reduction onto `vpmaddwd`/`vpdpwssd` chains on
/// AVX2-class x86, but on baseline x86-64 (SSE2) it vectorises it only as partial sums over
/// fixed 8-element chunks (measured: 1.3–2.0× and 1.9–2.1× over the `[in, out]` axpy tiles of
/// the first int8 layout, each build against itself). The bits do not depend on the form.
#[cfg(not(all(target_arch = "x86_64", not(target_feature = "avx2"))))]
#[inline(always)]
fn dot<const I: usize>(x: &[i16; I], w: &[i8; I]) -> i32 {
    x.iter().zip(w.iter()).fold(0i32, |s, (&a, &b)| s.wrapping_add((a as i32).wrapping_mul(b as i32)))
}

/// See the other definition.
#[cfg(all(target_arch = "x86_64", not(target_feature = "avx2")))]
#[inline(always)]
fn dot<const I: usize>(x: &[i16; I], w: &[i8; I]) -> i32 {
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

/// `acc_o = bias_o + Σ_i x_i · w[o][i]` (exact; order irrelevant), into `acc[..O]`.
///
/// The `[out, in]` layout makes each output a dot product over contiguous memory. On x86_64
/// each output of a block of [`ROWS`] is its own reduction (vectorised over the inputs); on
/// scalar cores such as the Cortex-M7 the block walks the inputs once with [`ROWS`]
/// accumulators in registers (each input loaded once per block). Integer sums are exact, so
/// both orders give the same bits.
#[inline]
pub fn accumulate<const I: usize, const O: usize, X: Copy + Into<i16>>(l: &QLinear<'_, I, O>, x: &[X; I], acc: &mut [i32]) {
    // Widened once per call: both loop forms read `i16` inputs.
    let x: [i16; I] = x.map(Into::into);
    let blocks = O / ROWS;
    for ((ab, wb), bb) in acc.chunks_exact_mut(ROWS).zip(l.w.chunks_exact(ROWS)).zip(l.rq[0].chunks_exact(ROWS)).take(blocks) {
        block(&x, wb, ab, bb);
    }
    // Outputs past the last whole block (the 3- and 4-wide heads): one dot product each.
    for ((a, w), b) in acc.iter_mut().zip(l.w.iter()).zip(l.rq[0].iter()).take(O).skip(blocks * ROWS) {
        *a = b.wrapping_add(dot(&x, w));
    }
}

/// One block of [`ROWS`] outputs: `acc_j = bias_j + x · w_j`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn block<const I: usize>(x: &[i16; I], w: &[[i8; I]], acc: &mut [i32], bias: &[i32]) {
    for ((a, w), b) in acc.iter_mut().zip(w.iter()).zip(bias.iter()) {
        *a = b.wrapping_add(dot(x, w));
    }
}

/// See the x86_64 definition.
#[cfg(not(target_arch = "x86_64"))]
#[inline(always)]
fn block<const I: usize>(x: &[i16; I], w: &[[i8; I]], acc: &mut [i32], bias: &[i32]) {
    let mut s = [0i32; ROWS];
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
        .map(|(&a, (&m, &s))| requant(a as i64, m, s))
}

/// `y = sat8(requant(x W + b))`.
#[inline]
pub fn linear_i8<const I: usize, const O: usize, X: Copy + Into<i16>>(l: &QLinear<'_, I, O>, x: &[X; I], acc: &mut [i32], y: &mut [i8; O]) {
    accumulate(l, x, acc);
    for (yo, v) in y.iter_mut().zip(rq_out(l, acc)) {
        *yo = sat8(v);
    }
}

/// `y = sat16(requant(x W + b) + add)`: a token embedding (`add` = positional + modality).
#[inline]
pub fn linear_embed<const I: usize, X: Copy + Into<i16>>(l: &QLinear<'_, I, DIM>, x: &[X; I], acc: &mut [i32], add: &[i16; DIM], y: &mut [i16; DIM]) {
    accumulate(l, x, acc);
    for ((yo, v), a) in y.iter_mut().zip(rq_out(l, acc)).zip(add.iter()) {
        *yo = sat16(v.wrapping_add(*a as i64));
    }
}

/// `x = sat16(x + requant(h W + b))`: a sublayer joining the residual stream.
#[inline]
pub fn linear_residual<const I: usize>(l: &QLinear<'_, I, DIM>, h: &[i8; I], acc: &mut [i32], x: &mut [i16; DIM]) {
    accumulate(l, h, acc);
    for (xo, v) in x.iter_mut().zip(rq_out(l, acc)) {
        *xo = sat16((*xo as i64).wrapping_add(v));
    }
}

/// `y = sat32(requant(h W + b))`: a head output in Q16 fixed point.
#[inline]
pub fn linear_q16<const I: usize, const O: usize>(l: &QLinear<'_, I, O>, h: &[i8; I], acc: &mut [i32], y: &mut [i32; O]) {
    accumulate(l, h, acc);
    for (yo, v) in y.iter_mut().zip(rq_out(l, acc)) {
        *yo = v.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
    }
}

/// GELU by table lookup in place: `x ← table[x + 128]`.
#[inline]
pub fn gelu(table: &[i8; GELU_TABLE], x: &mut [i8]) {
    for v in x.iter_mut() {
        *v = table.get((*v as u8 ^ 0x80) as usize).copied().unwrap_or(0);
    }
}

/// `⌊√n⌋`, bit by bit in a fixed 32 iterations without branches (exact for every `n < 2^62`).
#[inline]
pub fn isqrt(n: u64) -> u64 {
    let mut rem = n;
    let mut root = 0u64;
    let mut bit = 1u64 << 62;
    for _ in 0..32 {
        let trial = root.wrapping_add(bit);
        // Taken or not, the same instructions run (a mask, not a branch).
        let take = 0u64.wrapping_sub(u64::from(rem >= trial));
        rem = rem.wrapping_sub(trial & take);
        root = (root >> 1).wrapping_add(bit & take);
        bit >>= 2;
    }
    root
}

/// `⌊n / d⌋` for `n < 2^48` and `1 ≤ d < 2^24`: long division in base 2^8 with 32-bit
/// divisions, a fixed six steps (each remainder is below `d`, so `remainder · 2^8 + digit` fits
/// 32 bits). A 64-bit `/` is a library loop on 32-bit cores whose length depends on the
/// operands; this keeps the instruction count of the integer LayerNorm and softmax independent
/// of the data. (`d = 0` gives a meaningless value, never a panic; the callers' bounds exclude it.)
#[inline]
pub fn div_u48(n: u64, d: u32) -> u64 {
    let mut q = 0u64;
    let mut r = 0u32;
    for i in (0..6u32).rev() {
        let t = r.wrapping_shl(8) | ((n >> (8 * i)) & 0xff) as u32;
        let digit = t.checked_div(d).unwrap_or(0);
        r = t.wrapping_sub(digit.wrapping_mul(d));
        q = (q << 8) | u64::from(digit);
    }
    q
}

/// Integer LayerNorm of one residual token (`docs/int8-spec.md` §6).
#[inline]
pub fn layer_norm(n: &QNorm<'_>, x: &[i16; DIM], y: &mut [i8; DIM]) {
    let (g, rest) = n.p.split_at(DIM);
    let (b, tail) = rest.split_at(DIM);
    let e = tail.first().copied().unwrap_or(1) as i64;
    let q = tail.get(1).copied().unwrap_or(1) as u32;
    let sum: i64 = x.iter().fold(0i64, |s, &v| s.wrapping_add(v as i64));
    let dev = |v: i16| (DIM as i64).wrapping_mul(v as i64).wrapping_sub(sum);
    let var: i64 = x.iter().fold(0i64, |s, &v| {
        let d = dev(v);
        s.wrapping_add(d.wrapping_mul(d))
    });
    let den = isqrt(((var >> 6).wrapping_add(e)) as u64).max(1) as i64;
    // den < 2^23: ⌊V/64⌋ + E < 2^46 (V < 2^51, E < 2^31).
    let r = div_u48(1 << 40, den as u32) as i64;
    for (((yo, &xi), &gi), &bi) in y.iter_mut().zip(x.iter()).zip(g.iter()).zip(b.iter()) {
        let nq = round_shift(dev(xi).wrapping_mul(r), 24);
        *yo = sat8(round_shift(nq.wrapping_mul(gi as i64).wrapping_add(bi as i64), q));
    }
}

const _: () = assert!(NORM_PARAMS == 2 * DIM + 2);

/// Integer softmax in place over `scores[..n]` (`docs/int8-spec.md` §7): raw `q·k` dot
/// products in, Q15 probabilities out.
#[inline]
pub fn softmax(exp2: &[i32; EXP2_TABLE], m: i32, s: i32, scores: &mut [i32]) {
    let max = scores.iter().fold(i32::MIN, |a, &v| a.max(v)) as i64;
    let mut sum = 0i64;
    for v in scores.iter_mut() {
        // requant(Δ, M, s) with the product formed unsigned: 0 ≤ Δ ≤ 2^19 (|q·k| ≤ 16 · 2^14)
        // and 0 ≤ M < 2^31 both fit u32, so it is one 32 × 32 → 64 multiply (cheaper than a
        // signed 64-bit one on the M7: 1.7 M instructions per fusion frame).
        let delta = max.wrapping_sub(*v as i64) as u32 as u64;
        let u = round_shift(delta.wrapping_mul(m as u32 as u64) as i64, s as u32);
        let k = u >> 6;
        let t = exp2.get((u & 63) as usize).copied().unwrap_or(0) as u32;
        // e = rs(t, k) for k ≤ 31, else 0, evaluated the same way for every k (32-bit: t ≤ 2^15,
        // so t + 2^30 fits), so that the cost of a row does not depend on its scores.
        let kk = (k as u32) & 31;
        let keep = 0u32.wrapping_sub(u32::from(k <= 31));
        let e = (t.wrapping_add(1u32.wrapping_shl(kk) >> 1).wrapping_shr(kk)) & keep;
        *v = e as i32;
        sum = sum.wrapping_add(e as i64);
    }
    // 1 ≤ Σe ≤ tokens · 2^15 < 2^23 (the maximum contributes exp2[0] ≥ 1).
    let recip = div_u48(1 << 46, sum as u32) as i64;
    for v in scores.iter_mut() {
        *v = round_shift((*v as i64).wrapping_mul(recip), 31) as i32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_shift_is_round_half_up() {
        let r: [i64; 6] = [5, 6, 7, -5, -6, -7].map(|x| round_shift(x, 1));
        assert_eq!(r, [3, 3, 4, -2, -3, -3]);
        assert_eq!(round_shift(-3, 0), -3);
        assert_eq!(round_shift(1 << 40, 40), 1);
        assert_eq!(round_shift((1 << 39) - 1, 40), 0);
    }

    #[test]
    fn requant_multiplies_by_m_over_two_to_the_s() {
        // 0.75 = (3 · 2^29) / 2^31
        assert_eq!(requant(1000, 3 << 29, 31), 750);
        assert_eq!(requant(-1000, 3 << 29, 31), -750);
        assert_eq!(requant(1, 3 << 29, 31), 1); // 0.75 rounds up
    }

    #[test]
    fn isqrt_is_exact_floor() {
        for n in (0u64..5000).chain([u32::MAX as u64, (1 << 51) - 1, 1 << 51, 999_999_999_999]) {
            let r = isqrt(n);
            assert!(r * r <= n && (r + 1) * (r + 1) > n, "{n}: {r}");
        }
    }

    #[test]
    fn div_u48_is_exact_floor_division() {
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        let edges = [(1u64 << 46, 1u32), (1 << 46, (1 << 24) - 1), (1 << 40, 1), ((1 << 48) - 1, 1), ((1 << 48) - 1, (1 << 24) - 1), (0, 7)];
        for (n, d) in edges.into_iter().chain((0..20_000).map(|_| (next() >> 16, (next() % ((1 << 24) - 1)) as u32 + 1))) {
            assert_eq!(div_u48(n, d), n / d as u64, "{n} / {d}");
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
