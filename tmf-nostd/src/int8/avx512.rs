//! AVX-512 forms of the int8 kernels (linear layers, attention scores and context, softmax,
//! GELU), with the same integers as the portable forms: the bits are identical (tier 3, and
//! the `*_give_the_plain_sums` / `*_forms_agree` unit tests in `kernels.rs`, which test
//! whichever form the build or the process runs).
//!
//! Two kinds of build compile them (`cfg(tmf_avx512_kernels)`, `build.rs`):
//! - x86_64 builds that enable `avx512f`, `avx512bw` and `avx512vnni` at compile time
//!   (`cfg(tmf_avx512)`; e.g. `-C target-cpu=native` on Cascade Lake, Ice Lake, Zen 4 and
//!   later), where they always run, the GELU only where `avx512vbmi` is enabled too
//!   (`cfg(tmf_avx512_vbmi)`: not Cascade Lake);
//! - the host builds that select their kernels at run time (`cfg(tmf_dispatch)`,
//!   `crate::dispatch`), where they run in the AVX-512 tiers of a process that selected one.
//!
//! Each kernel is a method of a zero-sized token ([`Avx512`], [`Vnni`], [`Vbmi`]) whose
//! `get()` is the only constructor: `Some` where the build enables the features, or where
//! the process's tier has them; `None` elsewhere.
//!
//! **Why `unsafe` is allowed here (and only here).** LLVM auto-vectorises each output's dot
//! product but reduces each output horizontally on its own, which costs as many instructions
//! as its multiply-adds, and it never forms the 4-way `vpdpbusd` from the crate's loops
//! (`docs/perf/README.md`: without these kernels the linear layers are the largest part of the
//! native int8 pass).
//! Calling a `#[target_feature]` function from a function without the attribute is `unsafe`,
//! so each token method holds one `unsafe` call whose soundness rests on the token. The
//! intrinsics themselves are safe functions; loads and stores go through `bytemuck` (no
//! pointers). The Cortex-M7 and every other target compile none of this.

#![allow(unsafe_code)]

// In compile-time builds the tokens rest on these features being enabled for the whole
// build; a `cfg(tmf_avx512)` that disagreed with them (flags given to the last compile only)
// stops here.
#[cfg(tmf_avx512)]
const _: () = assert!(
    cfg!(target_feature = "avx512f") && cfg!(target_feature = "avx512bw") && cfg!(target_feature = "avx512vnni"),
    "cfg(tmf_avx512) without the AVX-512 features it stands for"
);
#[cfg(tmf_avx512_vbmi)]
const _: () = assert!(cfg!(target_feature = "avx512vbmi"), "cfg(tmf_avx512_vbmi) without avx512vbmi");

/// A token type: proof that the kernels of one feature set may run.
macro_rules! token {
    ($(#[$doc:meta])* $name:ident, compiled: $compiled:expr, tier: $tier:ident) => {
        $(#[$doc])*
        #[derive(Clone, Copy)]
        pub struct $name(());

        impl $name {
            /// The token, where this build (compile-time features) or this process (the
            /// selected run-time tier) runs these kernels; `None` elsewhere.
            #[inline(always)]
            pub fn get() -> Option<Self> {
                #[cfg(tmf_avx512)]
                let runs = $compiled;
                #[cfg(tmf_dispatch)]
                let runs = crate::dispatch::kernel_tier() >= crate::dispatch::KernelTier::$tier;
                runs.then_some($name(()))
            }
        }
    };
}

token!(
    /// AVX-512 F and BW: [`Avx512::softmax`], and in run-time builds `Avx512::linear`.
    Avx512, compiled: true, tier: Avx512
);
token!(
    /// AVX-512 F, BW and VNNI: the linear layers and attention, with their key and value layouts.
    Vnni, compiled: true, tier: Avx512Vnni
);
token!(
    /// AVX-512 F, BW and VBMI: [`Vbmi::gelu`].
    Vbmi, compiled: cfg!(tmf_avx512_vbmi), tier: Avx512Vbmi
);

use core::arch::x86_64::*;

use super::arith::{div_u48, softmax_probability, softmax_term};
use super::weights::EXP2_TABLE;
use super::weights::GELU_TABLE;
use crate::config::{DIM, HEADS, HEAD_DIM, MAX_TOKENS};

/// The key table as this build lays it out in the run state's `kt` bytes: `[DIM/4, tokens, 4]`
/// (four consecutive dimensions of a token together: `vpdpbusd`'s groups), each byte the key
/// plus 128 (`k ^ 0x80`, the unsigned operand). Written by [`Vnni::store_key`], read only by
/// [`Vnni::attention_scores`]; the portable form keeps `[DIM, tokens]`.
type KeyGroups = [[[u8; 4]; MAX_TOKENS]; DIM / 4];

impl Vnni {
    /// Store `key` as token `token` of the key table (the VNNI layout, [`KeyGroups`]).
    #[inline]
    pub fn store_key(self, kt: &mut [[i8; MAX_TOKENS]; DIM], token: usize, key: &[i8; DIM]) {
        let groups: &mut KeyGroups = bytemuck::must_cast_mut(kt);
        for (g, k4) in groups.iter_mut().zip(key.as_chunks::<4>().0.iter()) {
            if let Some(slot) = g.get_mut(token) {
                *slot = k4.map(|k| k as u8 ^ 0x80);
            }
        }
    }

    /// [`super::kernels::attention_scores`] from the [`KeyGroups`] layout: sixteen tokens of a head
    /// in one register, four `vpdpbusd` (one per group of four dimensions) against the query's
    /// groups broadcast. `Σ q (k + 128) − 128 Σ q = Σ q k`, exact.
    #[inline]
    pub fn attention_scores(self, q: &[i8; DIM], kt: &[[i8; MAX_TOKENS]; DIM], n: usize, s: &mut [[i32; MAX_TOKENS]; HEADS]) {
        // SAFETY: as for `linear`.
        unsafe { attention_scores_vnni(q, kt, n, s) }
    }
}

/// Groups of four dimensions per head.
const GROUPS: usize = HEAD_DIM / 4;

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
#[inline]
fn attention_scores_vnni(q: &[i8; DIM], kt: &[[i8; MAX_TOKENS]; DIM], n: usize, s: &mut [[i32; MAX_TOKENS]; HEADS]) {
    let n = n.min(MAX_TOKENS);
    let whole = n / LANES32;
    let groups: &KeyGroups = bytemuck::must_cast_ref(kt);
    let (qg, _) = q.as_chunks::<4>();
    for ((sh, gh), qh) in s.iter_mut().zip(groups.as_chunks::<GROUPS>().0.iter()).zip(qg.as_chunks::<GROUPS>().0.iter()) {
        let offset = _mm512_set1_epi32(128 * qh.iter().flatten().map(|&v| v as i32).sum::<i32>());
        let [g0, g1, g2, g3] = qh.map(|g| i32::from_le_bytes(g.map(|v| v as u8)));
        let [q0, q1, q2, q3] = [_mm512_set1_epi32(g0), _mm512_set1_epi32(g1), _mm512_set1_epi32(g2), _mm512_set1_epi32(g3)];
        // Each group's row as 64-byte chunks: sixteen tokens per register.
        let [r0, r1, r2, r3] = gh.each_ref().map(|g| bytemuck::must_cast_ref::<_, [u8; 4 * MAX_TOKENS]>(g).as_chunks::<LANES8>().0);
        let (sc, _) = sh.as_chunks_mut::<LANES32>();
        let chunks = sc.iter_mut().zip(r0.iter().zip(r1.iter())).zip(r2.iter().zip(r3.iter())).take(whole);
        for ((out, (k0, k1)), (k2, k3)) in chunks {
            // Two chains of two (the four dependent vpdpbusd were latency-bound).
            let a = _mm512_dpbusd_epi32(_mm512_dpbusd_epi32(_mm512_setzero_si512(), bytemuck::must_cast(*k0), q0), bytemuck::must_cast(*k1), q1);
            let b = _mm512_dpbusd_epi32(_mm512_dpbusd_epi32(_mm512_setzero_si512(), bytemuck::must_cast(*k2), q2), bytemuck::must_cast(*k3), q3);
            *out = bytemuck::must_cast(_mm512_sub_epi32(_mm512_add_epi32(a, b), offset));
        }
        // The last partial chunk (< 16 tokens) in scalar code (a register built from a padded
        // copy stalled store forwarding, four times per head).
        for (j, d) in sh.iter_mut().enumerate().take(n).skip(whole * LANES32) {
            *d = gh.iter().zip(qh.iter()).fold(0i32, |a, (g, q4)| {
                let k4 = g.get(j).copied().unwrap_or([128; 4]);
                k4.iter().zip(q4.iter()).fold(a, |a, (&k, &q)| a.wrapping_add((q as i32).wrapping_mul((k ^ 0x80) as i8 as i32)))
            });
        }
    }
}

/// Bytes per register.
const LANES8: usize = 64;
/// Outputs reduced together (one `i32` lane each).
const OUTS: usize = 16;

/// Input registers at most (I ≤ 256).
const MAX_IN_REGS: usize = 4;

/// Whether [`Vnni::linear`] and [`Vnni::linear_i16`] handle an `[O, I]` layer (else the portable forms do).
pub const fn handles(i: usize, o: usize) -> bool {
    i.is_multiple_of(LANES8) && i <= MAX_IN_REGS * LANES8 && o.is_multiple_of(OUTS)
}

impl Avx512 {
    /// [`super::kernels::softmax`] sixteen scores at a time: the same integers (the 64-bit
    /// requantisation as two `vpmuludq` halves, the `2^(-f/64)` table as two `vpermt2d` lookups).
    #[inline]
    pub fn softmax(self, exp2: &[i32; EXP2_TABLE], m: i32, s: i32, scores: &mut [i32]) {
        // SAFETY: `softmax_avx512` needs avx512f, which the token proves the CPU has.
        unsafe { softmax_avx512(exp2, m, s, scores) }
    }
}

/// Sixteen `i32` lanes.
const LANES32: usize = 16;

#[target_feature(enable = "avx512f")]
#[inline]
fn softmax_avx512(exp2: &[i32; EXP2_TABLE], m: i32, s: i32, scores: &mut [i32]) {
    let (whole, tail) = scores.as_chunks_mut::<LANES32>();
    // The last partial chunk (< 16 scores) in scalar code: building a register from a padded
    // copy would stall store forwarding once per row.
    let mut max = _mm512_set1_epi32(i32::MIN);
    for c in whole.iter() {
        max = _mm512_max_epi32(max, bytemuck::must_cast(*c));
    }
    let max = tail.iter().fold(_mm512_reduce_max_epi32(max), |a, &v| a.max(v));
    let max64 = max as i64;
    let max = _mm512_set1_epi32(max);
    // Δ · M < 2^50 and s ∈ [1, 62] (load-time checks), so each half is one unsigned
    // 32 × 32 → 64 product, then round half up.
    let mul = _mm512_set1_epi64(m as u32 as i64);
    let half_s = _mm512_set1_epi64(1i64.wrapping_shl((s as u32).wrapping_sub(1)));
    let shift = _mm512_set1_epi64(s as i64);
    let cap = _mm512_set1_epi64(2048);
    let (tc, _) = exp2.as_chunks::<LANES32>();
    let mut tab = [_mm512_setzero_si512(); 4];
    for (t, c) in tab.iter_mut().zip(tc.iter()) {
        *t = bytemuck::must_cast(*c);
    }
    let [t0, t1, t2, t3] = tab;
    let mut sum = _mm512_setzero_si512();
    for c in whole.iter_mut() {
        let delta = _mm512_sub_epi32(max, bytemuck::must_cast(*c));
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
        let e = _mm512_maskz_mov_epi32(_mm512_cmple_epu32_mask(k, _mm512_set1_epi32(31)), _mm512_srlv_epi32(_mm512_add_epi32(t, round), kk));
        sum = _mm512_add_epi32(sum, e);
        *c = bytemuck::must_cast(e);
    }
    let mut total = _mm512_reduce_add_epi32(sum) as u32;
    for v in tail.iter_mut() {
        let e = softmax_term(exp2, m, s, max64, *v);
        *v = e as i32;
        total = total.wrapping_add(e);
    }
    // 1 ≤ Σe < 2^23, as in the portable form.
    let recip = div_u48(1 << 46, total);
    let lo = _mm512_set1_epi64((recip & 0xffff_ffff) as i64);
    let hi = _mm512_set1_epi64((recip >> 32) as i64);
    let bias = _mm512_set1_epi64(1 << 30);
    for c in whole.iter_mut() {
        // (e·lo + (e·hi)·2^32 + 2^30) >> 31 < 2^30 per half: the odd half shifted back up.
        let p_of = |e: __m512i| {
            let prod = _mm512_add_epi64(_mm512_mul_epu32(e, lo), _mm512_slli_epi64::<32>(_mm512_mul_epu32(e, hi)));
            _mm512_srli_epi64::<31>(_mm512_add_epi64(prod, bias))
        };
        let e: __m512i = bytemuck::must_cast(*c);
        *c = bytemuck::must_cast(_mm512_or_si512(p_of(e), _mm512_slli_epi64::<32>(p_of(_mm512_srli_epi64::<32>(e)))));
    }
    for v in tail.iter_mut() {
        *v = softmax_probability(*v as u32, recip);
    }
}

/// Tokens whose values are stored in groups of four ([`Vnni::store_value`]); the rest (two of
/// `MAX_TOKENS` = 130) stay rows.
const GROUPED_TOKENS: usize = MAX_TOKENS / 4 * 4;

impl Vnni {
    /// Store `value` as token `token` of the value table, the VNNI layout: tokens below
    /// [`GROUPED_TOKENS`] in groups of four, `[token / 4][DIM][4]` (a head's sixteen columns for
    /// four tokens are one register: `vpdpbusd`'s groups run over tokens), the rest as rows, in
    /// the same bytes as the portable `[tokens, DIM]`.
    #[inline]
    pub fn store_value(self, v: &mut [[i8; DIM]; MAX_TOKENS], token: usize, value: &[i8; DIM]) {
        let Some((grouped, rows)) = v.split_at_mut_checked(GROUPED_TOKENS) else { return };
        if let Some(row) = token.checked_sub(GROUPED_TOKENS).and_then(|t| rows.get_mut(t)) {
            *row = *value;
        } else if let Some(group) = grouped.as_chunks_mut::<4>().0.get_mut(token / 4) {
            let group: &mut [[i8; 4]; DIM] = bytemuck::must_cast_mut(group);
            for (d, &x) in group.iter_mut().zip(value.iter()) {
                if let Some(slot) = d.get_mut(token % 4) {
                    *slot = x;
                }
            }
        }
    }

    /// [`super::kernels::attention_context`] from [`Vnni::store_value`]'s layout. The Q15 probability
    /// `p ≤ 2^15` of each token is split into bytes, `p = 256 p_hi + p_lo`, so both halves are
    /// `vpdpbusd`'s unsigned operand (four tokens per lane) against the values as its signed one:
    /// `c = 256 Σ p_hi v + Σ p_lo v`, exact (|c| < 2^23).
    #[inline]
    pub fn attention_context(self, p: &[[i32; MAX_TOKENS]; HEADS], v: &[[i8; DIM]; MAX_TOKENS], n: usize) -> [i32; DIM] {
        // SAFETY: as for `linear`.
        unsafe { attention_context_vnni(p, v, n) }
    }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
#[inline]
fn attention_context_vnni(p: &[[i32; MAX_TOKENS]; HEADS], v: &[[i8; DIM]; MAX_TOKENS], n: usize) -> [i32; DIM] {
    let n = n.min(MAX_TOKENS);
    // The probabilities' low and high bytes per head, zero past n (so the stale values of a
    // partial last group add nothing).
    let mut lo = [[0u8; GROUPED_TOKENS]; HEADS];
    let mut hi = [[0u8; GROUPED_TOKENS]; HEADS];
    let m = n.min(GROUPED_TOKENS);
    for ((l, h), ph) in lo.iter_mut().zip(hi.iter_mut()).zip(p.iter()) {
        let chunks = l.as_chunks_mut::<LANES32>().0.iter_mut().zip(h.as_chunks_mut::<LANES32>().0.iter_mut()).zip(ph.as_chunks::<LANES32>().0.iter());
        for (c, ((l, h), pc)) in chunks.enumerate() {
            let left = m.saturating_sub(c * LANES32).min(LANES32) as u32;
            let valid = 1u32.wrapping_shl(left).wrapping_sub(1);
            let x = _mm512_maskz_mov_epi32(valid as __mmask16, bytemuck::must_cast(*pc));
            *l = bytemuck::must_cast(_mm512_cvtepi32_epi8(_mm512_and_si512(x, _mm512_set1_epi32(255))));
            *h = bytemuck::must_cast(_mm512_cvtepi32_epi8(_mm512_srli_epi32::<8>(x)));
        }
    }
    let Some((grouped, rows)) = v.split_at_checked(GROUPED_TOKENS) else { return [0; DIM] };
    let zero = [_mm512_setzero_si512(); HEADS];
    let (mut acc_lo, mut acc_hi) = (zero, zero);
    for (c, group) in grouped.as_chunks::<4>().0.iter().enumerate().take(m.div_ceil(4)) {
        let group: &[[[i8; 4]; HEAD_DIM]; HEADS] = bytemuck::must_cast_ref(group);
        for ((((al, ah), vh), l), h) in acc_lo.iter_mut().zip(acc_hi.iter_mut()).zip(group.iter()).zip(lo.iter()).zip(hi.iter()) {
            let bytes = |plane: &[u8; GROUPED_TOKENS]| plane.as_chunks::<4>().0.get(c).map_or(0, |b| i32::from_le_bytes(*b));
            let vv: __m512i = bytemuck::must_cast(*vh);
            *al = _mm512_dpbusd_epi32(*al, _mm512_set1_epi32(bytes(l)), vv);
            *ah = _mm512_dpbusd_epi32(*ah, _mm512_set1_epi32(bytes(h)), vv);
        }
    }
    let mut sums = zero;
    for ((s, l), h) in sums.iter_mut().zip(acc_lo.iter()).zip(acc_hi.iter()) {
        *s = _mm512_add_epi32(_mm512_slli_epi32::<8>(*h), *l);
    }
    // Tokens past the groups: one multiply-add per head.
    for (j, row) in rows.iter().enumerate().take(n.saturating_sub(GROUPED_TOKENS)) {
        let (vh, _) = row.as_chunks::<HEAD_DIM>();
        for ((s, ph), vc) in sums.iter_mut().zip(p.iter()).zip(vh.iter()) {
            let pj = _mm512_set1_epi32(ph.get(GROUPED_TOKENS + j).copied().unwrap_or(0));
            *s = _mm512_add_epi32(*s, _mm512_mullo_epi32(_mm512_cvtepi8_epi32(bytemuck::must_cast(*vc)), pj));
        }
    }
    bytemuck::must_cast(sums)
}

impl Vbmi {
    /// [`super::kernels::gelu`] 64 bytes at a time: the 256-entry table as two 128-entry
    /// `vpermt2b` lookups, selected by the index's top bit.
    #[inline]
    pub fn gelu(self, table: &[i8; GELU_TABLE], x: &mut [i8]) {
        // SAFETY: `gelu_vbmi` needs avx512f, avx512bw and avx512vbmi, which the token proves the
        // CPU has.
        unsafe { gelu_vbmi(table, x) }
    }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
#[inline]
fn gelu_vbmi(table: &[i8; GELU_TABLE], x: &mut [i8]) {
    let (tc, _) = table.as_chunks::<LANES8>();
    let mut t = [_mm512_setzero_si512(); 4];
    for (t, c) in t.iter_mut().zip(tc.iter()) {
        *t = load(c);
    }
    let [t0, t1, t2, t3] = t;
    let (whole, tail) = x.as_chunks_mut::<LANES8>();
    for c in whole.iter_mut() {
        // x + 128 as the index: bit 7 picks the table half, bits 0-6 the entry.
        let idx = _mm512_xor_si512(load(c), _mm512_set1_epi8(i8::MIN));
        let lo = _mm512_permutex2var_epi8(t0, idx, t1);
        let hi = _mm512_permutex2var_epi8(t2, idx, t3);
        *c = bytemuck::must_cast(_mm512_mask_blend_epi8(_mm512_movepi8_mask(idx), lo, hi));
    }
    for v in tail.iter_mut() {
        *v = table.get((*v as u8 ^ 0x80) as usize).copied().unwrap_or(0);
    }
}

/// One register from 64 bytes.
#[inline(always)]
fn load(b: &[i8; LANES8]) -> __m512i {
    bytemuck::must_cast(*b)
}

/// Sixteen vectors to one: lane `o` of the result is the sum of the lanes of `t[o]` (a
/// transpose-and-add tree: 15 additions and 30 shuffles for all sixteen sums).
#[target_feature(enable = "avx512f,avx512bw")]
#[inline]
fn reduce16(t: &[__m512i; OUTS]) -> __m512i {
    // Pairs of 32-bit lanes: [o, o+1] interleaved within each 128-bit block.
    let mut l1 = [_mm512_setzero_si512(); 8];
    for (l, [a, b]) in l1.iter_mut().zip(t.as_chunks::<2>().0.iter()) {
        *l = _mm512_add_epi32(_mm512_unpacklo_epi32(*a, *b), _mm512_unpackhi_epi32(*a, *b));
    }
    // Each 128-bit block of l2[k] holds outputs 4k..4k+3, summed over that block's inputs.
    let mut l2 = [_mm512_setzero_si512(); 4];
    for (l, [a, b]) in l2.iter_mut().zip(l1.as_chunks::<2>().0.iter()) {
        *l = _mm512_add_epi32(_mm512_unpacklo_epi64(*a, *b), _mm512_unpackhi_epi64(*a, *b));
    }
    let [a, b, c, d] = l2;
    // Across the four 128-bit blocks.
    let ab = _mm512_add_epi32(_mm512_shuffle_i32x4::<0b01_00_01_00>(a, b), _mm512_shuffle_i32x4::<0b11_10_11_10>(a, b));
    let cd = _mm512_add_epi32(_mm512_shuffle_i32x4::<0b01_00_01_00>(c, d), _mm512_shuffle_i32x4::<0b11_10_11_10>(c, d));
    _mm512_add_epi32(_mm512_shuffle_i32x4::<0b10_00_10_00>(ab, cd), _mm512_shuffle_i32x4::<0b11_01_11_01>(ab, cd))
}

/// The bias of a layer with `128 · Σ_i w[o][i]` taken off: the `i8` kernels feed the inputs
/// as `vpdpbusd`'s unsigned operand, `x + 128` (a sign-bit flip once per input register, not
/// once per weight register), so `Σ (x + 128) w − 128 Σ w = Σ x w`, exact in `i32` (|Σ x w|,
/// 128 |Σ w| ≤ 2^22 for I ≤ 256). Computed once per layer ([`super::kernels::PreparedLinear::new`], for the layers [`handles`] accepts).
#[inline]
pub fn offset_bias<const I: usize, const O: usize>(w: &[[i8; I]; O], bias: &[i32; O]) -> [i32; O] {
    offset_by(w, bias, 128)
}

/// The bias for `i16` inputs ([`Vnni::linear_i16`]): `x = 256 x_hi + x_lo` with `x_lo = x & 255`
/// unsigned and `x_hi + 128` unsigned, so `Σ x w = 256 Σ (x_hi + 128) w + Σ x_lo w − 32768 Σ w`.
#[inline]
pub fn offset_bias_i16<const I: usize, const O: usize>(w: &[[i8; I]; O], bias: &[i32; O]) -> [i32; O] {
    offset_by(w, bias, 32768)
}

/// `bias_o − k Σ_i w[o][i]` (wrapping: the kernels' sums are exact modulo 2^32 and the true
/// result fits `i32`).
fn offset_by<const I: usize, const O: usize>(w: &[[i8; I]; O], bias: &[i32; O], k: i32) -> [i32; O] {
    core::array::from_fn(|o| {
        let sum = w.get(o).map_or(0, |row| row.iter().fold(0i32, |s, &v| s.wrapping_add(v as i32)));
        bias.get(o).copied().unwrap_or(0).wrapping_sub(sum.wrapping_mul(k))
    })
}

/// The block loop and the requantising output step, once per feature set: each kernel's
/// `row_sum` closure is inlined into them only where they have its features.
macro_rules! requantising_kernels {
    ($blocks:ident, $requantised:ident, $features:literal) => {
        /// The sixteen-output blocks of `offset + Σ_rows`, handed to `out(block, sums)` in order;
        /// `row_sum` turns one output's weights (64-byte chunks) into a register whose lanes sum to
        /// that output's dot product.
        #[target_feature(enable = $features)]
        #[inline]
        fn $blocks<const I: usize, const O: usize>(w: &[[i8; I]; O], offset: &[i32; O], row_sum: impl Fn(&[[i8; LANES8]]) -> __m512i, mut out: impl FnMut(usize, __m512i)) {
            if !handles(I, O) {
                return;
            }
            let (wb, _) = w.as_chunks::<OUTS>();
            let (ob, _) = offset.as_chunks::<OUTS>();
            for (k, (rows, b)) in wb.iter().zip(ob.iter()).enumerate() {
                let mut t = [_mm512_setzero_si512(); OUTS];
                for (t, row) in t.iter_mut().zip(rows.iter()) {
                    *t = row_sum(row.as_chunks::<LANES8>().0);
                }
                out(k, _mm512_add_epi32(reduce16(&t), bytemuck::must_cast(*b)));
            }
        }

        /// The requantised outputs of `offset + Σ_rows` (the block loop above) into `out`.
        #[target_feature(enable = $features)]
        #[inline]
        fn $requantised<const I: usize, const O: usize>(w: &[[i8; I]; O], offset: &[i32; O], rq: &[[i32; O]; 3], row_sum: impl Fn(&[[i8; LANES8]]) -> __m512i, out: Out<'_, O>) {
            let [_, m, s] = rq;
            let (mc, _) = m.as_chunks::<OUTS>();
            let (sc, _) = s.as_chunks::<OUTS>();
            let params = |k: usize| -> (__m512i, __m512i) {
                match (mc.get(k), sc.get(k)) {
                    (Some(m), Some(s)) => (bytemuck::must_cast(*m), bytemuck::must_cast(*s)),
                    _ => (_mm512_setzero_si512(), _mm512_set1_epi32(1)),
                }
            };
            // Joining an i16 stream: clamped to ±2^17 first, which changes no sat16(y + v) when |y| ≤ 2^15.
            let join = |base: __m256i, v: __m512i| -> __m256i { _mm512_cvtsepi32_epi16(_mm512_add_epi32(_mm512_cvtepi16_epi32(base), v)) };
            match out {
                Out::I8(y) => {
                    let (yc, _) = y.as_chunks_mut::<OUTS>();
                    $blocks(w, offset, row_sum, |k, sums| {
                        let (m, s) = params(k);
                        if let Some(d) = yc.get_mut(k) {
                            *d = bytemuck::must_cast(_mm512_cvtepi32_epi8(requant16(sums, m, s, i8::MIN as i64, i8::MAX as i64)));
                        }
                    });
                }
                Out::Residual(y) => {
                    let (yc, _) = y.as_chunks_mut::<OUTS>();
                    $blocks(w, offset, row_sum, |k, sums| {
                        let (m, s) = params(k);
                        if let Some(d) = yc.get_mut(k) {
                            *d = bytemuck::must_cast(join(bytemuck::must_cast(*d), requant16(sums, m, s, -(1 << 17), 1 << 17)));
                        }
                    });
                }
            }
        }
    };
}

requantising_kernels!(blocks_vnni, requantised_vnni, "avx512f,avx512bw,avx512vnni");
#[cfg(tmf_dispatch)]
requantising_kernels!(blocks_bw, requantised_bw, "avx512f,avx512bw");

/// `row_sum` for `i8` inputs: `Σ vpdpbusd(x + 128, w)`.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
#[inline]
fn i8_inputs<const I: usize>(x: &[i8; I]) -> impl Fn(&[[i8; LANES8]]) -> __m512i {
    let (xc, _) = x.as_chunks::<LANES8>();
    let flip = _mm512_set1_epi8(i8::MIN);
    let mut xu = [_mm512_setzero_si512(); MAX_IN_REGS];
    for (u, v) in xu.iter_mut().zip(xc.iter()) {
        *u = _mm512_xor_si512(load(v), flip);
    }
    move |row| {
        let mut s = _mm512_setzero_si512();
        for (wc, &xv) in row.iter().zip(xu.iter()) {
            s = _mm512_dpbusd_epi32(s, xv, load(wc));
        }
        s
    }
}

/// `row_sum` for `i16` inputs (see [`offset_bias_i16`]): `256 Σ vpdpbusd(x_hi + 128, w) +
/// Σ vpdpbusd(x_lo, w)`, wrapping in `i32` like the offset.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
#[inline]
fn i16_inputs<const I: usize>(x: &[i16; I]) -> impl Fn(&[[i8; LANES8]]) -> __m512i {
    let (xc, _) = x.as_chunks::<LANES8>();
    let flip = _mm512_set1_epi8(i8::MIN);
    // 64 inputs → their low bytes and their (flipped) high bytes, in input order.
    let bytes = |a: __m512i, b: __m512i| _mm512_inserti64x4::<1>(_mm512_castsi256_si512(_mm512_cvtepi16_epi8(a)), _mm512_cvtepi16_epi8(b));
    let mut planes = [(_mm512_setzero_si512(), _mm512_setzero_si512()); MAX_IN_REGS];
    for (plane, v) in planes.iter_mut().zip(xc.iter()) {
        let [a, b]: [[i16; LANES8 / 2]; 2] = bytemuck::must_cast(*v);
        let (a, b): (__m512i, __m512i) = (bytemuck::must_cast(a), bytemuck::must_cast(b));
        *plane = (bytes(a, b), _mm512_xor_si512(bytes(_mm512_srai_epi16::<8>(a), _mm512_srai_epi16::<8>(b)), flip));
    }
    move |row| {
        let (mut lo, mut hi) = (_mm512_setzero_si512(), _mm512_setzero_si512());
        for (wc, &(xl, xh)) in row.iter().zip(planes.iter()) {
            let wv = load(wc);
            (lo, hi) = (_mm512_dpbusd_epi32(lo, xl, wv), _mm512_dpbusd_epi32(hi, xh, wv));
        }
        _mm512_add_epi32(_mm512_slli_epi32::<8>(hi), lo)
    }
}

/// `row_sum` without VNNI (AVX-512 BW): the inputs as `i16` (the `i8` layers' widened),
/// `Σ vpmaddwd(x, w)` with each 64-byte weight chunk widened to two registers of 32 `i16`.
/// Signed products, so no offset: each pair sum is below 2^23 in magnitude and the total is
/// the portable sum modulo 2^32. (Run-time builds only: a compile-time build has VNNI.)
#[cfg(tmf_dispatch)]
#[target_feature(enable = "avx512f,avx512bw")]
#[inline]
fn bw_inputs<const I: usize>(x: &[i16; I]) -> impl Fn(&[[i8; LANES8]]) -> __m512i {
    let (xc, _) = x.as_chunks::<{ LANES8 / 2 }>();
    let mut xv = [[_mm512_setzero_si512(); 2]; MAX_IN_REGS];
    for (r, v) in xv.iter_mut().flatten().zip(xc.iter()) {
        *r = bytemuck::must_cast(*v);
    }
    move |row| {
        let (mut lo, mut hi) = (_mm512_setzero_si512(), _mm512_setzero_si512());
        for (wc, [x0, x1]) in row.iter().zip(xv.iter()) {
            let [w0, w1]: [[i8; LANES8 / 2]; 2] = bytemuck::must_cast(*wc);
            let (w0, w1): (__m256i, __m256i) = (bytemuck::must_cast(w0), bytemuck::must_cast(w1));
            lo = _mm512_add_epi32(lo, _mm512_madd_epi16(*x0, _mm512_cvtepi8_epi16(w0)));
            hi = _mm512_add_epi32(hi, _mm512_madd_epi16(*x1, _mm512_cvtepi8_epi16(w1)));
        }
        _mm512_add_epi32(lo, hi)
    }
}

#[cfg(tmf_dispatch)]
impl Avx512 {
    /// [`Vnni::linear`] and [`Vnni::linear_i16`] without VNNI (Skylake-SP): the inputs as `i16`,
    /// the sums by `vpmaddwd` ([`bw_inputs`]), the layer's own bias (for layers where [`handles`]
    /// holds; otherwise nothing is written).
    #[inline]
    pub fn linear<const I: usize, const O: usize>(self, w: &[[i8; I]; O], rq: &[[i32; O]; 3], x: &[i16; I], out: Out<'_, O>) {
        // SAFETY: `linear_bw` needs avx512f and avx512bw, which the token proves the CPU has.
        unsafe { linear_bw(w, rq, x, out) }
    }
}

#[cfg(tmf_dispatch)]
#[target_feature(enable = "avx512f,avx512bw")]
#[inline]
fn linear_bw<const I: usize, const O: usize>(w: &[[i8; I]; O], rq: &[[i32; O]; 3], x: &[i16; I], out: Out<'_, O>) {
    requantised_bw(w, &rq[0], rq, bw_inputs(x), out)
}

/// Where a linear layer's requantised outputs go.
pub enum Out<'y, const O: usize> {
    /// `y = sat8(requant(x W + b))`.
    I8(&'y mut [i8; O]),
    /// `y = sat16(y + requant(x W + b))`: a sublayer joining the residual stream (and a token
    /// embedding, with `y` first set to its positional + modality term).
    Residual(&'y mut [i16; O]),
}

impl Vnni {
    /// [`super::kernels::linear_i8`], [`super::kernels::linear_residual`] and
    /// [`super::kernels::linear_embed`] with the requantisation fused into each block of sixteen
    /// outputs, given `offset = offset_bias(w, rq[0])` (for layers where [`handles`] holds;
    /// otherwise nothing is written).
    #[inline]
    pub fn linear<const I: usize, const O: usize>(self, w: &[[i8; I]; O], offset: &[i32; O], rq: &[[i32; O]; 3], x: &[i8; I], out: Out<'_, O>) {
        // SAFETY: `linear_i8_vnni` needs avx512f, avx512bw and avx512vnni, which the token proves
        // the CPU has: either the build enables them (`cfg(tmf_avx512)`, and the `const` assertion
        // at the top of this file) or the process detected them (`crate::dispatch`). It has no
        // other precondition.
        unsafe { linear_i8_vnni(w, offset, rq, x, out) }
    }

    /// [`Vnni::linear`] for `i16` inputs (the patch embeddings), given `offset = offset_bias_i16(w, rq[0])`.
    #[inline]
    pub fn linear_i16<const I: usize, const O: usize>(self, w: &[[i8; I]; O], offset: &[i32; O], rq: &[[i32; O]; 3], x: &[i16; I], out: Out<'_, O>) {
        // SAFETY: as for `linear`.
        unsafe { linear_i16_vnni(w, offset, rq, x, out) }
    }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
#[inline]
fn linear_i8_vnni<const I: usize, const O: usize>(w: &[[i8; I]; O], offset: &[i32; O], rq: &[[i32; O]; 3], x: &[i8; I], out: Out<'_, O>) {
    requantised_vnni(w, offset, rq, i8_inputs(x), out)
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
#[inline]
fn linear_i16_vnni<const I: usize, const O: usize>(w: &[[i8; I]; O], offset: &[i32; O], rq: &[[i32; O]; 3], x: &[i16; I], out: Out<'_, O>) {
    requantised_vnni(w, offset, rq, i16_inputs(x), out)
}

/// `round_shift(a · m, s)` per lane (the scalar `requant`, in 64 bits as two `vpmuldq` halves),
/// clamped to `[lo, hi]` (which must lie in `i32`).
#[target_feature(enable = "avx512f")]
#[inline]
fn requant16(a: __m512i, m: __m512i, s: __m512i, lo: i64, hi: i64) -> __m512i {
    let (lo, hi, one, low32) = (_mm512_set1_epi64(lo), _mm512_set1_epi64(hi), _mm512_set1_epi64(1), _mm512_set1_epi64(0xffff_ffff));
    // Even lanes: the low 32 bits of each 64-bit lane (m ≥ 0, s ∈ [1, 62]; |a · m| < 2^62).
    let half = |a: __m512i, m: __m512i, s: __m512i| {
        let s = _mm512_and_si512(s, low32);
        let p = _mm512_add_epi64(_mm512_mul_epi32(a, m), _mm512_sllv_epi64(one, _mm512_sub_epi64(s, one)));
        _mm512_min_epi64(_mm512_max_epi64(_mm512_srav_epi64(p, s), lo), hi)
    };
    let even = half(a, m, s);
    let odd = half(_mm512_srli_epi64::<32>(a), _mm512_srli_epi64::<32>(m), _mm512_srli_epi64::<32>(s));
    _mm512_mask_blend_epi32(0xaaaa, even, _mm512_slli_epi64::<32>(odd))
}

