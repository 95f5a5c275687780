//! The scalar integer arithmetic every int8 kernel shares, portable and AVX-512 alike: the one
//! rounding rule ([`round_shift`]), requantisation, saturation, the constant-cost integer square
//! root and division, and the integer softmax's per-score term and probability
//! (`docs/int8-spec.md`). Below `int8::kernels` and `int8::avx512`, which both use it.

use super::weights::EXP2_TABLE;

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

/// Fixed-point requantisation: `round_shift(acc · m, s)` (the product is exact in `i64`).
///
/// On 32-bit cores (the Cortex-M7) the usual shifts, `s ≥ 33`, take `requant_high_word`: the
/// same value from the product's high word alone, without 64-bit shifts.
#[inline(always)]
pub fn requant(acc: i32, m: i32, s: i32) -> i64 {
    #[cfg(target_pointer_width = "32")]
    if (33..=62).contains(&s) {
        return requant_high_word(acc, m, s) as i64;
    }
    round_shift((acc as i64).wrapping_mul(m as i64), s as u32)
}

/// [`requant`] for `33 ≤ s ≤ 62` in 32-bit operations: with `x = acc · m` (`|x| < 2^62`, so
/// `x + 2^(s-1)` does not overflow), `round_shift(x, s) = ⌊(⌊x / 2^(s-1)⌋ + 1) / 2⌋`, and
/// `⌊x / 2^(s-1)⌋` is the high word shifted right by `s − 33` (`|·| < 2^30`, so `+ 1` fits).
/// Compiled everywhere so that the host tests check it against [`round_shift`].
#[cfg_attr(all(not(target_pointer_width = "32"), not(test)), allow(dead_code))]
#[inline(always)]
fn requant_high_word(acc: i32, m: i32, s: i32) -> i32 {
    let high = ((acc as i64).wrapping_mul(m as i64) >> 32) as i32;
    (high.wrapping_shr(s.wrapping_sub(33) as u32).wrapping_add(1)) >> 1
}

/// Saturate to `i8`. On 32-bit cores a value that fits `i32` (every requantised one,
/// `requant_high_word`) is clamped in 32 bits (one `SSAT` on the M7), not in 64.
#[inline(always)]
pub fn sat8(v: i64) -> i8 {
    #[cfg(target_pointer_width = "32")]
    if let Ok(v) = i32::try_from(v) {
        return v.clamp(i8::MIN as i32, i8::MAX as i32) as i8;
    }
    v.clamp(i8::MIN as i64, i8::MAX as i64) as i8
}

/// Saturate to `i16` (in 32 bits where the value fits, as [`sat8`]).
#[inline(always)]
pub fn sat16(v: i64) -> i16 {
    #[cfg(target_pointer_width = "32")]
    if let Ok(v) = i32::try_from(v) {
        return v.clamp(i16::MIN as i32, i16::MAX as i32) as i16;
    }
    v.clamp(i16::MIN as i64, i16::MAX as i64) as i16
}

/// `⌊√n⌋`, exact for every `n < 2^62`.
///
/// Scalar cores (the Cortex-M7): bit by bit in a fixed 32 iterations without branches, so the
/// instruction count does not depend on `n` (the int8 pass's 0 % spread). x86_64: the hardware
/// square root of `n` as f64, then corrected by one either way (`n` may round in f64, the root
/// may round up to an integer), also branch-free; half of the integer LayerNorm's time went to
/// the 32 iterations there. Both give the same bits (`isqrt_is_exact_floor`).
#[inline]
pub fn isqrt(n: u64) -> u64 {
    #[cfg(target_arch = "x86_64")]
    let r = isqrt_hardware(n);
    #[cfg(not(target_arch = "x86_64"))]
    let r = isqrt_fixed(n);
    r
}

/// [`isqrt`] through the hardware square root (x86_64).
#[cfg(target_arch = "x86_64")]
#[inline]
fn isqrt_hardware(n: u64) -> u64 {
    // ≤ 2^31 for n < 2^62, so the squares below fit u64.
    let r = (libm::sqrt(n as f64) as u64).min(1 << 31);
    let r = r.wrapping_sub(u64::from(r.wrapping_mul(r) > n));
    let up = r.wrapping_add(1);
    r.wrapping_add(u64::from(up.wrapping_mul(up) <= n))
}

/// [`isqrt`] in 32 fixed steps (scalar cores; compiled everywhere so the host tests it).
#[cfg_attr(all(target_arch = "x86_64", not(test)), allow(dead_code))]
#[inline]
fn isqrt_fixed(n: u64) -> u64 {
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

/// `⌊n / d⌋` for `n < 2^48` and `1 ≤ d < 2^24` (`d = 0` gives a meaningless value, never a
/// panic; the callers' bounds exclude it).
///
/// Scalar cores: long division in base 2^8 with 32-bit divisions, a fixed six steps (each
/// remainder is below `d`, so `remainder · 2^8 + digit` fits 32 bits). A 64-bit `/` is a
/// library loop on 32-bit cores whose length depends on the operands; this keeps the
/// instruction count of the integer LayerNorm and softmax independent of the data. x86_64: the
/// one hardware 64-bit division. Same bits (`div_u48_is_exact_floor_division`).
#[inline]
pub fn div_u48(n: u64, d: u32) -> u64 {
    #[cfg(target_arch = "x86_64")]
    let q = n.checked_div(u64::from(d)).unwrap_or(0);
    #[cfg(not(target_arch = "x86_64"))]
    let q = div_u48_fixed(n, d);
    q
}

/// [`div_u48`] in six fixed 32-bit steps (scalar cores; compiled everywhere so the host tests it).
#[cfg_attr(all(target_arch = "x86_64", not(test)), allow(dead_code))]
#[inline]
fn div_u48_fixed(n: u64, d: u32) -> u64 {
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

/// `round_shift(x, s)` of a product `x < 2^62` formed unsigned (so `≥ 0`), for `softmax_term`:
/// on 32-bit cores the usual shifts (`33 ≤ s ≤ 62`) from the high word alone, as
/// [`requant_high_word`] (`⌊(⌊x / 2^(s-1)⌋ + 1) / 2⌋`, `⌊x / 2^(s-1)⌋ < 2^30`).
#[inline(always)]
fn unsigned_round_shift(x: u64, s: i32) -> u64 {
    #[cfg(target_pointer_width = "32")]
    if (33..=62).contains(&s) {
        return unsigned_high_word(x, s) as u64;
    }
    round_shift(x as i64, s as u32).max(0) as u64
}

/// The high-word form of [`unsigned_round_shift`] (compiled everywhere, for the host tests).
#[cfg_attr(all(not(target_pointer_width = "32"), not(test)), allow(dead_code))]
#[inline(always)]
fn unsigned_high_word(x: u64, s: i32) -> u32 {
    (((x >> 32) as u32).wrapping_shr(s.wrapping_sub(33) as u32).wrapping_add(1)) >> 1
}

/// One score's term `e = 2^(-u/64)` in Q15 (`docs/int8-spec.md` §7), given the row maximum.
#[inline(always)]
pub(crate) fn softmax_term(exp2: &[i32; EXP2_TABLE], m: i32, s: i32, max: i64, v: i32) -> u32 {
    // requant(Δ, M, s) with the product formed unsigned: 0 ≤ Δ ≤ 2^19 (|q·k| ≤ 16 · 2^14)
    // and 0 ≤ M < 2^31 both fit u32, so it is one 32 × 32 → 64 multiply (cheaper than a
    // signed 64-bit one on the M7: 1.7 M instructions per fusion frame).
    let delta = max.wrapping_sub(v as i64) as u32 as u64;
    let prod = delta.wrapping_mul(m as u32 as u64);
    // u ≥ 0. Clamped to 2048 (k = 32, still past 31, so still e = 0) the rest is 32-bit
    // (16 lanes per AVX-512 register instead of 8).
    let u = unsigned_round_shift(prod, s).min(2048) as u32;
    let k = u >> 6;
    let t = exp2.get((u & 63) as usize).copied().unwrap_or(0) as u32;
    // e = rs(t, k) for k ≤ 31, else 0, evaluated the same way for every k (32-bit: t ≤ 2^15,
    // so t + 2^30 fits), so that the cost of a row does not depend on its scores.
    let kk = k & 31;
    let keep = 0u32.wrapping_sub(u32::from(k <= 31));
    (t.wrapping_add(1u32.wrapping_shl(kk) >> 1).wrapping_shr(kk)) & keep
}

/// A term's Q15 probability `rs(e · recip, 31)`, `recip = ⌊2^46 / Σe⌋`.
#[inline(always)]
pub(crate) fn softmax_probability(e: u32, recip: u64) -> i32 {
    // e · recip ≤ 2^15 · 2^46 as two 32 × 32 → 64 products (recip's high part < 2^15), exact
    // in u64; rs(·, 31) of a non-negative value is (· + 2^30) >> 31.
    let (lo, hi) = (recip & 0xffff_ffff, recip >> 32);
    let e = e as u64;
    let prod = e.wrapping_mul(lo).wrapping_add(e.wrapping_mul(hi) << 32);
    (prod.wrapping_add(1 << 30) >> 31) as i32
}

#[cfg(test)]
#[allow(clippy::indexing_slicing, clippy::unwrap_used)] // a test may panic: that is how it fails
pub(crate) mod tests {
    use super::*;

    /// A xorshift64 stream: reproducible test inputs (also for `int8::kernels`' tests).
    pub(crate) fn xorshift(mut seed: u64) -> impl FnMut() -> u64 {
        move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        }
    }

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
    fn the_high_word_requant_is_the_rounding_rule() {
        // Every shift it takes, the extremes of both operands (m < 2^31 by the load-time
        // checks, either sign for the test) and random ones.
        let mut rng = xorshift(0x243f_6a88_85a3_08d3);
        for s in 33..=62 {
            let edges = [(i32::MIN, i32::MAX), (i32::MAX, i32::MAX), (i32::MIN, i32::MIN + 1), (-1, 1), (1, 1), (0, 7), (-7, 1 << 30)];
            let random = (0..2000).map(|_| ((rng() >> 32) as i32, (rng() >> 33) as i32));
            for (acc, m) in edges.into_iter().chain(random) {
                let want = round_shift((acc as i64) * (m as i64), s as u32);
                assert_eq!(requant_high_word(acc, m, s) as i64, want, "acc {acc} m {m} s {s}");
                assert_eq!(requant(acc, m, s), want);
            }
        }
    }

    #[test]
    fn the_unsigned_high_word_shift_is_the_rounding_rule() {
        // The softmax's products: Δ < 2^20 times M < 2^31, and the edges.
        let mut rng = xorshift(0x1319_8a2e_0370_7344);
        for s in 33..=62 {
            let random = (0..2000).map(|_| (rng() >> 44) * (rng() >> 33));
            for x in [0u64, 1, (1 << 50) - 1, (1 << 62) - 1, 1 << (s - 1), (1 << (s - 1)) - 1].into_iter().chain(random) {
                let want = round_shift(x as i64, s as u32);
                assert_eq!(unsigned_high_word(x, s) as i64, want, "x {x} s {s}");
                assert_eq!(unsigned_round_shift(x, s) as i64, want);
            }
        }
    }

    #[test]
    fn isqrt_is_exact_floor() {
        // Around every square m² the root changes; f64 rounds n from 2^53 on and the root from
        // well below: test both sides of squares up to the contract's 2^62.
        let near_squares = (0u64..=31).flat_map(|b| {
            let m = 1u64 << b;
            [m - 1, m, m + 1, (m * 3) / 2, m + (m >> 1) + 7].into_iter().filter(|&m| (1..1 << 31).contains(&m))
        });
        let around = near_squares.flat_map(|m| [m * m - 1, m * m, m * m + 1, m * m + 2 * m]);
        let odd = [(1u64 << 62) - 1, (1 << 53) + 1, (1 << 53) - 1, 4_611_686_014_132_420_609];
        for n in (0u64..5000).chain([u32::MAX as u64, (1 << 51) - 1, 1 << 51, 999_999_999_999]).chain(around).chain(odd) {
            for r in [isqrt(n), isqrt_fixed(n)] {
                assert!(r * r <= n && (r + 1) * (r + 1) > n, "{n}: {r}");
            }
        }
    }

    #[test]
    fn div_u48_is_exact_floor_division() {
        let mut next = xorshift(0x9e37_79b9_7f4a_7c15);
        let edges = [(1u64 << 46, 1u32), (1 << 46, (1 << 24) - 1), (1 << 40, 1), ((1 << 48) - 1, 1), ((1 << 48) - 1, (1 << 24) - 1), (0, 7)];
        for (n, d) in edges.into_iter().chain((0..20_000).map(|_| (next() >> 16, (next() % ((1 << 24) - 1)) as u32 + 1))) {
            assert_eq!(div_u48(n, d), n / d as u64, "{n} / {d}");
            assert_eq!(div_u48_fixed(n, d), n / d as u64, "{n} / {d}");
        }
    }
}
