//! AVX-512 VNNI forms of the int8 linear kernel, for x86_64 builds that enable `avx512f`,
//! `avx512bw` and `avx512vnni` at compile time (e.g. `-C target-cpu=native` on Zen 4 or Ice
//! Lake and later). Same integers as the portable form: every sum is exact, so the bits are
//! identical (tier 3, and `tests::vnni_accumulate_is_the_plain_sum`).
//!
//! **Why `unsafe` is allowed here (and only here).** LLVM auto-vectorises each output's dot
//! product but reduces each output horizontally on its own, which costs as many instructions
//! as its multiply-adds, and it never forms the 4-way `vpdpbusd` from the crate's loops
//! (`docs/perf/README.md`, fifth pass: the linear layers were 43 % of the native int8 pass).
//! Calling a `#[target_feature]` function from a function without the attribute is `unsafe`
//! in Rust even when the build enables the features globally, so each entry point below holds
//! one `unsafe` call whose soundness rests on this module's `cfg`. The intrinsics themselves
//! are safe functions; loads and stores go through `bytemuck` (no pointers). The Cortex-M7
//! and every other target compile none of this.

#![allow(unsafe_code)]

use core::arch::x86_64::*;

use super::kernels::div_u48;
use super::weights::EXP2_TABLE;

/// Bytes per register.
const LANES8: usize = 64;
/// Outputs reduced together (one `i32` lane each).
const OUTS: usize = 16;

/// Whether [`accumulate`] handles an `[O, I]` layer (else the portable form does).
pub const fn handles(i: usize, o: usize) -> bool {
    i.is_multiple_of(LANES8) && o.is_multiple_of(OUTS)
}

/// `acc_o = bias_o + Σ_i x_i · w[o][i]` for `o < O`, exact, for layers where [`handles`] holds
/// (otherwise `acc` is left unchanged; the caller dispatches at compile time).
#[inline]
pub fn accumulate<const I: usize, const O: usize>(w: &[[i8; I]; O], bias: &[i32; O], x: &[i8; I], acc: &mut [i32]) {
    // SAFETY: `accumulate_vnni` needs avx512f, avx512bw and avx512vnni; this module is compiled
    // only when the build enables all three (`#[cfg]` on `mod avx512`), i.e. the binary was
    // built for CPUs that have them. It has no other precondition.
    unsafe { accumulate_vnni(w, bias, x, acc) }
}

/// [`super::kernels::softmax`] sixteen scores at a time: the same integers (the 64-bit
/// requantisation as two `vpmuludq` halves, the `2^(-f/64)` table as two `vpermt2d` lookups).
#[inline]
pub fn softmax(exp2: &[i32; EXP2_TABLE], m: i32, s: i32, scores: &mut [i32]) {
    // SAFETY: as for `accumulate`: `softmax_avx512` needs avx512f, which this module's `cfg`
    // guarantees the build enables.
    unsafe { softmax_avx512(exp2, m, s, scores) }
}

/// Sixteen `i32` lanes.
const LANES32: usize = 16;

#[target_feature(enable = "avx512f")]
#[inline]
fn softmax_avx512(exp2: &[i32; EXP2_TABLE], m: i32, s: i32, scores: &mut [i32]) {
    let (whole, tail) = scores.as_chunks_mut::<LANES32>();
    // The last partial chunk in a padded copy; `valid` masks its padding out of the sum.
    let mut pad = [i32::MIN; LANES32];
    for (p, t) in pad.iter_mut().zip(tail.iter()) {
        *p = *t;
    }
    let valid: __mmask16 = (1u32 << tail.len()).wrapping_sub(1) as __mmask16;
    let max = whole.iter().fold(bytemuck::cast::<_, __m512i>(pad), |a, c| _mm512_max_epi32(a, bytemuck::cast(*c)));
    let max = _mm512_set1_epi32(_mm512_reduce_max_epi32(max));
    // Δ · M < 2^50 and s ∈ [1, 62] (load-time checks), so each half is one unsigned
    // 32 × 32 → 64 product, then round half up.
    let mul = _mm512_set1_epi64(m as u32 as i64);
    let half_s = _mm512_set1_epi64(1i64.wrapping_shl((s as u32).wrapping_sub(1)));
    let shift = _mm512_set1_epi64(s as i64);
    let cap = _mm512_set1_epi64(2048);
    let (tc, _) = exp2.as_chunks::<LANES32>();
    let tab: [__m512i; 4] = core::array::from_fn(|i| tc.get(i).map_or(_mm512_setzero_si512(), |c| bytemuck::cast(*c)));
    let [t0, t1, t2, t3] = tab;
    let exps = |v: __m512i| -> __m512i {
        let delta = _mm512_sub_epi32(max, v);
        let u_of = |d: __m512i| _mm512_min_epu64(_mm512_srlv_epi64(_mm512_add_epi64(_mm512_mul_epu32(d, mul), half_s), shift), cap);
        // Both halves ≤ 2048: the odd one shifted into the high 32 bits of each 64-bit lane.
        let u = _mm512_or_si512(u_of(delta), _mm512_slli_epi64::<32>(u_of(_mm512_srli_epi64::<32>(delta))));
        let k = _mm512_srli_epi32::<6>(u);
        let f = _mm512_and_si512(u, _mm512_set1_epi32(63));
        let t = _mm512_mask_blend_epi32(
            _mm512_test_epi32_mask(f, _mm512_set1_epi32(32)),
            _mm512_permutex2var_epi32(t0, f, t1),
            _mm512_permutex2var_epi32(t2, f, t3),
        );
        let kk = _mm512_and_si512(k, _mm512_set1_epi32(31));
        let round = _mm512_srli_epi32::<1>(_mm512_sllv_epi32(_mm512_set1_epi32(1), kk));
        let e = _mm512_srlv_epi32(_mm512_add_epi32(t, round), kk);
        _mm512_maskz_mov_epi32(_mm512_cmple_epu32_mask(k, _mm512_set1_epi32(31)), e)
    };
    let mut sum = _mm512_setzero_si512();
    for c in whole.iter_mut() {
        let e = exps(bytemuck::cast(*c));
        sum = _mm512_add_epi32(sum, e);
        *c = bytemuck::cast(e);
    }
    let e = _mm512_maskz_mov_epi32(valid, exps(bytemuck::cast(pad)));
    sum = _mm512_add_epi32(sum, e);
    pad = bytemuck::cast(e);
    // 1 ≤ Σe < 2^23, as in the portable form.
    let recip = div_u48(1 << 46, _mm512_reduce_add_epi32(sum) as u32);
    let lo = _mm512_set1_epi64((recip & 0xffff_ffff) as i64);
    let hi = _mm512_set1_epi64((recip >> 32) as i64);
    let bias = _mm512_set1_epi64(1 << 30);
    let probs = |e: __m512i| -> __m512i {
        // (e·lo + (e·hi)·2^32 + 2^30) >> 31 < 2^30 per half: the odd half shifted back up.
        let p_of = |e: __m512i| {
            let prod = _mm512_add_epi64(_mm512_mul_epu32(e, lo), _mm512_slli_epi64::<32>(_mm512_mul_epu32(e, hi)));
            _mm512_srli_epi64::<31>(_mm512_add_epi64(prod, bias))
        };
        _mm512_or_si512(p_of(e), _mm512_slli_epi64::<32>(p_of(_mm512_srli_epi64::<32>(e))))
    };
    for c in whole.iter_mut() {
        *c = bytemuck::cast(probs(bytemuck::cast(*c)));
    }
    pad = bytemuck::cast(probs(bytemuck::cast(pad)));
    for (t, p) in tail.iter_mut().zip(pad.iter()) {
        *t = *p;
    }
}

/// One register from 64 bytes.
#[inline(always)]
fn load(b: &[i8; LANES8]) -> __m512i {
    bytemuck::cast(*b)
}

/// Sixteen vectors to one: lane `o` of the result is the sum of the lanes of `t[o]` (a
/// transpose-and-add tree: 15 additions and 30 shuffles for all sixteen sums).
#[target_feature(enable = "avx512f,avx512bw")]
#[inline]
fn reduce16(t: &[__m512i; OUTS]) -> __m512i {
    // Pairs of 32-bit lanes: [o, o+1] interleaved within each 128-bit block.
    let l1: [__m512i; 8] = core::array::from_fn(|k| {
        let (a, b) = (t.get(2 * k).copied().unwrap_or(_mm512_setzero_si512()), t.get(2 * k + 1).copied().unwrap_or(_mm512_setzero_si512()));
        _mm512_add_epi32(_mm512_unpacklo_epi32(a, b), _mm512_unpackhi_epi32(a, b))
    });
    // Each 128-bit block of l2[k] holds outputs 4k..4k+3, summed over that block's inputs.
    let l2: [__m512i; 4] = core::array::from_fn(|k| {
        let (a, b) = (l1.get(2 * k).copied().unwrap_or(_mm512_setzero_si512()), l1.get(2 * k + 1).copied().unwrap_or(_mm512_setzero_si512()));
        _mm512_add_epi32(_mm512_unpacklo_epi64(a, b), _mm512_unpackhi_epi64(a, b))
    });
    let [a, b, c, d] = l2;
    // Across the four 128-bit blocks.
    let ab = _mm512_add_epi32(_mm512_shuffle_i32x4::<0b01_00_01_00>(a, b), _mm512_shuffle_i32x4::<0b11_10_11_10>(a, b));
    let cd = _mm512_add_epi32(_mm512_shuffle_i32x4::<0b01_00_01_00>(c, d), _mm512_shuffle_i32x4::<0b11_10_11_10>(c, d));
    _mm512_add_epi32(_mm512_shuffle_i32x4::<0b10_00_10_00>(ab, cd), _mm512_shuffle_i32x4::<0b11_01_11_01>(ab, cd))
}

/// `vpdpbusd` multiplies unsigned by signed bytes, so the weights enter as `w + 128` (a sign-bit
/// flip) and `128 · Σx` comes off once per call: `Σ (w + 128) x − 128 Σ x = Σ w x`, exact in
/// `i32` (|Σ w x|, 128 |Σ x| ≤ 2^22 for I ≤ 256).
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
#[inline]
fn accumulate_vnni<const I: usize, const O: usize>(w: &[[i8; I]; O], bias: &[i32; O], x: &[i8; I], acc: &mut [i32]) {
    if !handles(I, O) {
        return;
    }
    let (xc, _) = x.as_chunks::<LANES8>();
    let flip = _mm512_set1_epi8(i8::MIN);
    let sum_x = xc.iter().fold(_mm512_setzero_si512(), |s, c| _mm512_dpbusd_epi32(s, _mm512_set1_epi8(1), load(c)));
    let offset = _mm512_set1_epi32(_mm512_reduce_add_epi32(sum_x).wrapping_mul(128));
    let (wb, _) = w.as_chunks::<OUTS>();
    let (bb, _) = bias.as_chunks::<OUTS>();
    let (ab, _) = acc.as_chunks_mut::<OUTS>();
    for ((rows, b), a) in wb.iter().zip(bb.iter()).zip(ab.iter_mut()) {
        let t: [__m512i; OUTS] = core::array::from_fn(|r| {
            let row: &[[i8; LANES8]] = rows.get(r).map_or(&[], |row| row.as_chunks::<LANES8>().0);
            row.iter().zip(xc.iter()).fold(_mm512_setzero_si512(), |s, (wc, xv)| _mm512_dpbusd_epi32(s, _mm512_xor_si512(load(wc), flip), load(xv)))
        });
        let sums = _mm512_sub_epi32(_mm512_add_epi32(reduce16(&t), bytemuck::cast(*b)), offset);
        *a = bytemuck::cast(sums);
    }
}
