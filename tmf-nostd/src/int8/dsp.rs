//! Armv7E-M DSP forms of the int8 kernels' multiply-accumulates (`SXTB16` + `SMLAD`: two
//! `i16 × i16` products per instruction): the linear layers, the attention scores and the
//! attention context, with the key and value tables in the layouts they read. The kernels use
//! them only under `cfg(tmf_arm_dsp)` (`build.rs`: `thumbv7em-*` targets, whose cores all have
//! the DSP extension). The same integers as the portable kernels: every sum is exact in `i32`
//! by the load-time bounds, so the order of the additions does not change the bits (tier 3 on
//! the target; on every host the tests below run these forms with portable stand-ins for the
//! instructions and for the one `asm!` loop, against the plain sums).
//!
//! **The packing.** `SXTB16 w` sign-extends bytes 0 and 2 of a word into two `i16` lanes,
//! `SXTB16 w, ROR #8` bytes 1 and 3; `SMLAD a, b, acc` adds `a.lo·b.lo + a.hi·b.hi` to `acc`.
//! Four consecutive `i8` of one row (a layer's weights, a head's key, a value column) are one
//! word, so their products pair with the inputs `(x0, x2)` and `(x1, x3)`: [`pair_inputs`]
//! reorders the `i16` inputs that way once per call, and each group of four then costs one load,
//! two `SXTB16` and two `SMLAD` per row (CMSIS-NN's `arm_nn_mat_mult_kernel_s8_s16` reads its
//! weights the same way).
//!
//! **The attention context** multiplies Q15 probabilities `P ∈ [0, 2^15]` (one more than `i16`
//! holds) by values: as `Σ_j (P_j − 2^14) v_j + 2^14 Σ_j v_j`, the offset probabilities fit
//! `i16` and the column sums ([`ValueSums`]) are taken once per layer.
//!
//! **Why `unsafe` is allowed here (and only here on this target).** `core::arch::arm`'s DSP
//! intrinsics are unstable and LLVM forms no `SMLAD` from `i8` code (none in the images before this module),
//! so each instruction is one stable `asm!` statement on registers, and the inner loop one
//! `asm!` block ([`rows_strided`]) whose reads are bounded by checks before it. `SMLAD` may set
//! the sticky Q flag on an `i32` overflow, which the load-time bounds rule out and nothing in
//! the crate reads; it is declared as touching the flags all the same.

#![cfg_attr(tmf_arm_dsp, allow(unsafe_code))]

use crate::config::{DIM, HEADS, HEAD_DIM, MAX_TOKENS};

/// Inputs per packed group: one word of four `i8`.
pub const GROUP: usize = 4;

/// Rows per [`rows_strided`] call: four accumulators, the two input pairs, the weight word and
/// its unpacked half stay in the M7's registers (eight rows spill accumulators to the stack in
/// every group: measured, more instructions).
pub const ROWS: usize = 4;
const _: () = assert!(super::kernels::CHANNEL_BLOCK.is_multiple_of(ROWS));

/// Inputs per pass of [`rows_strided`]'s loop: two groups.
const PASS: usize = 2 * GROUP;

/// Inputs in [`pair_inputs`] order, 4-byte aligned for `LDRD`.
#[repr(C, align(4))]
pub struct Paired<const N: usize>(pub [i16; N]);

/// `x` reordered for the packed sums: in each group of four, `[x0, x2, x1, x3]`, so that the
/// group's input pairs are the `i16` pairs `(x0, x2)` and `(x1, x3)` (a tail shorter than a
/// group keeps its order).
#[inline(always)]
pub fn pair_inputs<const N: usize>(x: &[i16; N]) -> Paired<N> {
    let mut p = *x;
    let (groups, _) = p.as_chunks_mut::<GROUP>();
    for g in groups {
        g.swap(1, 2);
    }
    Paired(p)
}

/// `Σ_i x_i · w_i` with `xp = pair_inputs(x)` (exact in `i32` by the load-time bounds): one
/// output of a linear layer (the heads' 3- and 4-wide outputs, past the last block of rows).
#[inline(always)]
pub fn dot<const I: usize>(xp: &Paired<I>, w: &[i8; I]) -> i32 {
    let (xg, xt) = xp.0.as_chunks::<GROUP>();
    let (wg, wt) = w.as_chunks::<GROUP>();
    let mut s = 0i32;
    for (x, w) in xg.iter().zip(wg.iter()) {
        s = group(s, word_i16(x[0], x[1]), word_i16(x[2], x[3]), u32::from_le_bytes(w.map(|b| b as u8)));
    }
    xt.iter().zip(wt.iter()).fold(s, |s, (&a, &b)| s.wrapping_add((a as i32).wrapping_mul(b as i32)))
}

/// `acc = bias + x · w_r` for [`ROWS`] rows of a linear layer ([`rows_strided`] over all its
/// inputs), `xp = pair_inputs(x)`.
#[inline(always)]
pub fn block_rows<const I: usize>(xp: &Paired<I>, w: &[[i8; I]; ROWS], acc: &mut [i32; ROWS], bias: &[i32; ROWS]) {
    const { assert!(I.is_multiple_of(PASS) && I > 0, "whole passes of two groups") };
    *acc = *bias;
    rows_strided::<I, I>(xp, I / PASS, w.as_flattened(), acc);
}

/// Two tokens' inputs for [`rows_strided_pair`], interleaved group by group: group `g` of
/// token `t` (in [`pair_inputs`] order) at `8g + 4t .. 8g + 4t + 4` of the flattened array.
#[repr(C, align(4))]
pub struct PairedTwo<const I: usize>(pub [[i16; I]; 2]);

/// `a` and `b` interleaved as [`PairedTwo`] (whole groups only: `I` a multiple of 8).
#[inline(always)]
pub fn pair_two<const I: usize>(a: &[i16; I], b: &[i16; I]) -> PairedTwo<I> {
    const { assert!(I.is_multiple_of(PASS), "whole passes of two groups") };
    let mut p = PairedTwo([[0i16; I]; 2]);
    let (dst, _) = p.0.as_flattened_mut().as_chunks_mut::<PASS>();
    let (ga, _) = a.as_chunks::<GROUP>();
    let (gb, _) = b.as_chunks::<GROUP>();
    for ((d, a), b) in dst.iter_mut().zip(ga.iter()).zip(gb.iter()) {
        *d = [a[0], a[2], a[1], a[3], b[0], b[2], b[1], b[3]];
    }
    p
}

/// Output rows per [`rows_strided_pair`] call (for each of its two tokens).
pub const PAIR_ROWS: usize = 2;

/// `acc[t] = bias + x_t · w_r` for [`PAIR_ROWS`] rows of a linear layer and two tokens
/// (`acc[r][t]`), the weights unpacked once for both.
#[inline(always)]
pub fn block_rows_pair<const I: usize>(xp: &PairedTwo<I>, w: &[[i8; I]; PAIR_ROWS], acc: &mut [[i32; 2]; PAIR_ROWS], bias: &[i32; PAIR_ROWS]) {
    const { assert!(I.is_multiple_of(PASS) && I > 0, "whole passes of two groups") };
    *acc = bias.map(|b| [b; 2]);
    rows_strided_pair::<I, I>(xp, I / PASS, w.as_flattened(), acc);
}

/// Store `key` as token `token` of the key table in the layout [`attention_scores`] reads:
/// token-major (`[tokens, DIM]` in the table's bytes), so that a head's key is 16 contiguous
/// bytes.
#[inline(always)]
pub fn store_key(kt: &mut [[i8; MAX_TOKENS]; DIM], token: usize, key: &[i8; DIM]) {
    if let Some(row) = kt.as_flattened_mut().get_mut(token * DIM..(token + 1) * DIM) {
        row.copy_from_slice(key);
    }
}

/// Raw attention scores of one query against the first `n` tokens, every head
/// (`s[h][j] = Σ_{d ∈ h} q_d · k_j[d]`), with the keys as [`store_key`] lays them out: [`ROWS`]
/// tokens per [`rows_strided`] call over the head's 16 dimensions, the tokens past the last
/// whole block one by one.
#[inline(always)]
pub fn attention_scores(q: &[i8; DIM], kt: &[[i8; MAX_TOKENS]; DIM], n: usize, s: &mut [[i32; MAX_TOKENS]; HEADS]) {
    let n = n.min(MAX_TOKENS);
    let k = kt.as_flattened();
    let (qh, _) = q.as_chunks::<HEAD_DIM>();
    for (h, (sh, qh)) in s.iter_mut().zip(qh.iter()).enumerate() {
        let xp = pair_inputs(&qh.map(i16::from));
        let whole = n / ROWS * ROWS;
        let (blocks, _) = sh.as_chunks_mut::<ROWS>();
        for (b, out) in blocks.iter_mut().enumerate().take(whole / ROWS) {
            let mut acc = [0i32; ROWS];
            rows_strided::<HEAD_DIM, DIM>(&xp, HEAD_DIM / PASS, k.get(b * ROWS * DIM + h * HEAD_DIM..).unwrap_or(&[]), &mut acc);
            *out = acc;
        }
        for (j, sj) in sh.iter_mut().enumerate().take(n).skip(whole) {
            let kj = k.get(j * DIM + h * HEAD_DIM..).unwrap_or(&[]);
            *sj = qh.iter().zip(kj.iter()).fold(0i32, |a, (&qd, &kd)| a.wrapping_add((qd as i32).wrapping_mul(kd as i32)));
        }
    }
}

/// Store `value` as token `token` of the value table in the layout [`attention_context`] reads:
/// transposed (`[DIM, MAX_TOKENS]` in the table's bytes), so that a column's values over the
/// tokens are contiguous.
#[inline(always)]
pub fn store_value(v: &mut [[i8; DIM]; MAX_TOKENS], token: usize, value: &[i8; DIM]) {
    let vt = v.as_flattened_mut();
    for (d, &x) in value.iter().enumerate() {
        if let Some(slot) = vt.get_mut(d * MAX_TOKENS + token) {
            *slot = x;
        }
    }
}

/// The value table's column sums over the first `n` tokens (`Σ_j v_j[d]`, exact: `|·| ≤ 2^7 ·
/// MAX_TOKENS`), taken once per layer for [`attention_context`]'s offset.
pub struct ValueSums(pub [i32; DIM]);

impl ValueSums {
    /// The sums of `v` (laid out by [`store_value`]) over its first `n` tokens.
    #[inline(always)]
    pub fn new(v: &[[i8; DIM]; MAX_TOKENS], n: usize) -> Self {
        let (columns, _) = v.as_flattened().as_chunks::<MAX_TOKENS>();
        let mut s = [0i32; DIM];
        for (sd, col) in s.iter_mut().zip(columns.iter()) {
            *sd = col.iter().take(n).fold(0i32, |a, &x| a.wrapping_add(x as i32));
        }
        ValueSums(s)
    }
}

/// Offset of the probabilities: `P − 2^14 ∈ [−2^14, 2^14]` fits `i16`.
const P_OFFSET: i32 = 1 << 14;

/// Attention context sums of one query (`c_d = Σ_j P[h(d)][j] · v_j[d]` over the first `n`
/// tokens) with the values as [`store_value`] lays them out and `sums` their column sums:
/// `Σ_j (P_j − 2^14) v_j[d]` by [`rows_strided`] over the tokens, [`ROWS`] columns per call,
/// the tokens past the last whole pass one by one, plus `2^14 · sums_d` (exact in `i32`:
/// `|Σ (P − 2^14) v| ≤ MAX_TOKENS · 2^21`, and the context itself is below 2^23).
#[inline(always)]
pub fn attention_context(p: &[[i32; MAX_TOKENS]; HEADS], v: &[[i8; DIM]; MAX_TOKENS], sums: &ValueSums, n: usize) -> [i32; DIM] {
    let n = n.min(MAX_TOKENS);
    let vt = v.as_flattened();
    let passes = n / PASS;
    let mut out = [0i32; DIM];
    let (out_heads, _) = out.as_chunks_mut::<HEAD_DIM>();
    let (sum_heads, _) = sums.0.as_chunks::<HEAD_DIM>();
    for (h, ((oh, sh), ph)) in out_heads.iter_mut().zip(sum_heads.iter()).zip(p.iter()).enumerate() {
        let mut po = [0i16; MAX_TOKENS];
        for (o, &pj) in po.iter_mut().zip(ph.iter()).take(n) {
            *o = pj.wrapping_sub(P_OFFSET) as i16;
        }
        let xp = pair_inputs(&po);
        let (oc, _) = oh.as_chunks_mut::<ROWS>();
        let (sc, _) = sh.as_chunks::<ROWS>();
        for (c, (o, s)) in oc.iter_mut().zip(sc.iter()).enumerate() {
            let first = (h * HEAD_DIM + c * ROWS) * MAX_TOKENS;
            let mut acc = [0i32; ROWS];
            rows_strided::<MAX_TOKENS, MAX_TOKENS>(&xp, passes, vt.get(first..).unwrap_or(&[]), &mut acc);
            for (r, ((o, a), s)) in o.iter_mut().zip(acc.iter()).zip(s.iter()).enumerate() {
                let col = vt.get(first + r * MAX_TOKENS..).unwrap_or(&[]);
                let tail = po.iter().zip(col.iter()).take(n).skip(passes * PASS).fold(*a, |t, (&pj, &vj)| t.wrapping_add((pj as i32).wrapping_mul(vj as i32)));
                *o = tail.wrapping_add(s.wrapping_mul(P_OFFSET));
            }
        }
    }
    out
}

#[cfg(tmf_arm_dsp)]
#[inline(always)]
pub fn rows_strided<const N: usize, const STRIDE: usize>(xp: &Paired<N>, passes: usize, w: &[i8], acc: &mut [i32; ROWS]) {
    const { assert!(3 * STRIDE + 4 <= 4095, "row offsets within LDR's 12-bit immediate") };
    if !fits(passes, N, 3 * STRIDE, w.len()) {
        return;
    }
    let [mut a0, mut a1, mut a2, mut a3] = *acc;
    let x = xp.0.as_ptr();
    // SAFETY: the loop runs `passes ≥ 1` times and reads, per pass, 16 bytes of `xp` (two LDRD
    // of two words: `8 · passes ≤ N` i16 in all, 4-byte aligned by `Paired`, as LDRD needs)
    // and from each row `r < 4` the two words at `w + r·STRIDE + 8p` and `+ 4` (inside `w`:
    // `3·STRIDE + 8·passes ≤ w.len()`, checked above; LDR needs no alignment on the M7). It
    // writes only the registers named, uses no stack, and leaves when the input pointer
    // reaches `x + 8 · passes`.
    unsafe {
        core::arch::asm!(
            "2:",
            "ldrd {x02}, {x13}, [{x}], #8",
            "ldr {w}, [{wp}]",
            "sxtb16 {t}, {w}",
            "smlad {a0}, {t}, {x02}, {a0}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {a0}, {w}, {x13}, {a0}",
            "ldr {w}, [{wp}, #{r1}]",
            "sxtb16 {t}, {w}",
            "smlad {a1}, {t}, {x02}, {a1}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {a1}, {w}, {x13}, {a1}",
            "ldr {w}, [{wp}, #{r2}]",
            "sxtb16 {t}, {w}",
            "smlad {a2}, {t}, {x02}, {a2}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {a2}, {w}, {x13}, {a2}",
            "ldr {w}, [{wp}, #{r3}]",
            "sxtb16 {t}, {w}",
            "smlad {a3}, {t}, {x02}, {a3}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {a3}, {w}, {x13}, {a3}",
            "ldrd {x02}, {x13}, [{x}], #8",
            "ldr {w}, [{wp}, #4]",
            "sxtb16 {t}, {w}",
            "smlad {a0}, {t}, {x02}, {a0}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {a0}, {w}, {x13}, {a0}",
            "ldr {w}, [{wp}, #{r1b}]",
            "sxtb16 {t}, {w}",
            "smlad {a1}, {t}, {x02}, {a1}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {a1}, {w}, {x13}, {a1}",
            "ldr {w}, [{wp}, #{r2b}]",
            "sxtb16 {t}, {w}",
            "smlad {a2}, {t}, {x02}, {a2}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {a2}, {w}, {x13}, {a2}",
            "ldr {w}, [{wp}, #{r3b}]",
            "sxtb16 {t}, {w}",
            "smlad {a3}, {t}, {x02}, {a3}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {a3}, {w}, {x13}, {a3}",
            "adds {wp}, #8",
            "cmp {x}, {end}",
            "bne 2b",
            x = inout(reg) x => _,
            end = in(reg) x.wrapping_add(2 * GROUP * passes),
            wp = inout(reg) w.as_ptr() => _,
            a0 = inout(reg) a0,
            a1 = inout(reg) a1,
            a2 = inout(reg) a2,
            a3 = inout(reg) a3,
            x02 = out(reg) _,
            x13 = out(reg) _,
            w = out(reg) _,
            t = out(reg) _,
            r1 = const STRIDE,
            r2 = const 2 * STRIDE,
            r3 = const 3 * STRIDE,
            r1b = const STRIDE + 4,
            r2b = const 2 * STRIDE + 4,
            r3b = const 3 * STRIDE + 4,
            options(readonly, nostack),
        );
    }
    *acc = [a0, a1, a2, a3];
}

/// `acc[r][t] += Σ_{i < 8·passes} x_{t,i} · w[r·STRIDE + i]` for [`PAIR_ROWS`] rows and the
/// two tokens of `xp`: as [`rows_strided`], but each weight word, once unpacked, serves both
/// tokens (per group two `LDRD`, and per row one `LDR`, two `SXTB16`, four `SMLAD`). Its twelve
/// registers are all the asm may use, so the loop's end address waits on the stack.
#[cfg(tmf_arm_dsp)]
#[inline(always)]
pub fn rows_strided_pair<const I: usize, const STRIDE: usize>(xp: &PairedTwo<I>, passes: usize, w: &[i8], acc: &mut [[i32; 2]; PAIR_ROWS]) {
    const { assert!(STRIDE + 4 <= 4095, "row offsets within LDR's 12-bit immediate") };
    if !fits(passes, I, STRIDE, w.len()) {
        return;
    }
    let [[mut a0, mut b0], [mut a1, mut b1]] = *acc;
    let x = xp.0.as_flattened().as_ptr();
    // SAFETY: the loop runs `passes ≥ 1` times and reads, per pass, 32 bytes of `xp` (four
    // LDRD: `16 · passes ≤ 2I` i16 in all, 4-byte aligned by `PairedTwo`) and from each of the
    // two rows the two words at `w + r·STRIDE + 8p` and `+ 4` (inside `w`: `STRIDE + 8·passes
    // ≤ w.len()`, checked above; LDR needs no alignment on the M7). Besides the registers named
    // it writes only one 8-byte stack slot below `sp`, which it releases before it ends
    // (hence no `nostack`), and it leaves when the input pointer reaches `x + 16 · passes`.
    unsafe {
        core::arch::asm!(
            "str {t}, [sp, #-8]!",
            "2:",
            "ldrd {xa02}, {xa13}, [{x}], #16",
            "ldrd {xb02}, {xb13}, [{x}, #-8]",
            "ldr {w}, [{wp}]",
            "sxtb16 {t}, {w}",
            "smlad {a0}, {t}, {xa02}, {a0}",
            "smlad {b0}, {t}, {xb02}, {b0}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {a0}, {w}, {xa13}, {a0}",
            "smlad {b0}, {w}, {xb13}, {b0}",
            "ldr {w}, [{wp}, #{r1}]",
            "sxtb16 {t}, {w}",
            "smlad {a1}, {t}, {xa02}, {a1}",
            "smlad {b1}, {t}, {xb02}, {b1}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {a1}, {w}, {xa13}, {a1}",
            "smlad {b1}, {w}, {xb13}, {b1}",
            "ldrd {xa02}, {xa13}, [{x}], #16",
            "ldrd {xb02}, {xb13}, [{x}, #-8]",
            "ldr {w}, [{wp}, #4]",
            "sxtb16 {t}, {w}",
            "smlad {a0}, {t}, {xa02}, {a0}",
            "smlad {b0}, {t}, {xb02}, {b0}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {a0}, {w}, {xa13}, {a0}",
            "smlad {b0}, {w}, {xb13}, {b0}",
            "ldr {w}, [{wp}, #{r1b}]",
            "sxtb16 {t}, {w}",
            "smlad {a1}, {t}, {xa02}, {a1}",
            "smlad {b1}, {t}, {xb02}, {b1}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {a1}, {w}, {xa13}, {a1}",
            "smlad {b1}, {w}, {xb13}, {b1}",
            "adds {wp}, #8",
            "ldr {t}, [sp]",
            "cmp {x}, {t}",
            "bne 2b",
            "add sp, #8",
            x = inout(reg) x => _,
            t = inout(reg) x.wrapping_add(2 * PASS * passes) => _,
            wp = inout(reg) w.as_ptr() => _,
            a0 = inout(reg) a0,
            b0 = inout(reg) b0,
            a1 = inout(reg) a1,
            b1 = inout(reg) b1,
            xa02 = out(reg) _,
            xa13 = out(reg) _,
            xb02 = out(reg) _,
            xb13 = out(reg) _,
            w = out(reg) _,
            r1 = const STRIDE,
            r1b = const STRIDE + 4,
        );
    }
    *acc = [[a0, b0], [a1, b1]];
}

/// Portable stand-in for [`rows_strided_pair`]'s `asm!` loop (the host tests run the paired
/// forms with it).
#[cfg(not(tmf_arm_dsp))]
#[allow(clippy::indexing_slicing)] // bounded by the same check as the target's loop
pub fn rows_strided_pair<const I: usize, const STRIDE: usize>(xp: &PairedTwo<I>, passes: usize, w: &[i8], acc: &mut [[i32; 2]; PAIR_ROWS]) {
    if !fits(passes, I, STRIDE, w.len()) {
        return;
    }
    let x = xp.0.as_flattened();
    for g in 0..2 * passes {
        for (t, xt) in x[g * PASS..(g + 1) * PASS].chunks_exact(GROUP).enumerate() {
            let (x02, x13) = (word_i16(xt[0], xt[1]), word_i16(xt[2], xt[3]));
            for (r, a) in acc.iter_mut().enumerate() {
                let at = r * STRIDE + g * GROUP;
                let wv = weight_word(w, at);
                a[t] = group(a[t], x02, x13, wv);
            }
        }
    }
}

/// Portable stand-in for [`rows_strided`]'s `asm!` loop (the host tests run the forms above
/// with it): the same contract, the same steps through the stand-in instructions.
#[cfg(not(tmf_arm_dsp))]
#[allow(clippy::indexing_slicing)] // bounded by the same check as the target's loop
pub fn rows_strided<const N: usize, const STRIDE: usize>(xp: &Paired<N>, passes: usize, w: &[i8], acc: &mut [i32; ROWS]) {
    if !fits(passes, N, 3 * STRIDE, w.len()) {
        return;
    }
    for g in 0..2 * passes {
        let x = &xp.0[g * GROUP..(g + 1) * GROUP];
        let (x02, x13) = (word_i16(x[0], x[1]), word_i16(x[2], x[3]));
        for (r, a) in acc.iter_mut().enumerate() {
            let at = r * STRIDE + g * GROUP;
            let wv = weight_word(w, at);
            *a = group(*a, x02, x13, wv);
        }
    }
}

/// Whether a loop of `passes` passes over `inputs` inputs, whose last row starts `last_row`
/// bytes into `w` (of `w_len` bytes), reads only inside both: the one check before every loop.
#[inline(always)]
fn fits(passes: usize, inputs: usize, last_row: usize, w_len: usize) -> bool {
    passes > 0 && passes <= inputs / PASS && last_row + PASS * passes <= w_len
}

/// Four weights at `at` as one little-endian word (the stand-in loops' load).
#[cfg(not(tmf_arm_dsp))]
#[inline(always)]
fn weight_word(w: &[i8], at: usize) -> u32 {
    u32::from_le_bytes(core::array::from_fn(|k| w.get(at + k).copied().unwrap_or(0) as u8))
}

/// One group: `s + w0·x0 + w2·x2 + w1·x1 + w3·x3` with `x02 = (x0, x2)`, `x13 = (x1, x3)` and
/// `w` the four weights as one little-endian word.
#[inline(always)]
fn group(s: i32, x02: u32, x13: u32, w: u32) -> i32 {
    smlad(sxtb16_ror8(w), x13, smlad(sxtb16(w), x02, s))
}

/// Two `i16` as one word, `lo` in bits 0–15.
#[inline(always)]
fn word_i16(lo: i16, hi: i16) -> u32 {
    (lo as u16 as u32) | ((hi as u16 as u32) << 16)
}

/// `SXTB16 w`: bytes 0 and 2 of `w`, sign-extended, as the two `i16` lanes.
#[cfg(tmf_arm_dsp)]
#[inline(always)]
fn sxtb16(w: u32) -> u32 {
    let r: u32;
    // SAFETY: one register-to-register instruction of the DSP extension, which every
    // `thumbv7em` core has (`cfg(tmf_arm_dsp)`); it reads no memory, uses no stack and leaves
    // the flags alone, as the options declare.
    unsafe { core::arch::asm!("sxtb16 {r}, {w}", w = in(reg) w, r = lateout(reg) r, options(pure, nomem, nostack, preserves_flags)) };
    r
}

/// `SXTB16 w, ROR #8`: bytes 1 and 3 of `w`, sign-extended, as the two `i16` lanes.
#[cfg(tmf_arm_dsp)]
#[inline(always)]
fn sxtb16_ror8(w: u32) -> u32 {
    let r: u32;
    // SAFETY: as `sxtb16`: one register-to-register DSP instruction, no memory, stack or flags.
    unsafe { core::arch::asm!("sxtb16 {r}, {w}, ror #8", w = in(reg) w, r = lateout(reg) r, options(pure, nomem, nostack, preserves_flags)) };
    r
}

/// `SMLAD a, b, acc`: `acc + a.lo · b.lo + a.hi · b.hi` (`i16` lanes, `i32` sum).
#[cfg(tmf_arm_dsp)]
#[inline(always)]
fn smlad(a: u32, b: u32, acc: i32) -> i32 {
    let r: i32;
    // SAFETY: one register-to-register DSP instruction, no memory or stack. It may set the
    // sticky Q flag (on an i32 overflow the load-time bounds exclude), so the flags are not
    // declared preserved.
    unsafe { core::arch::asm!("smlad {r}, {a}, {b}, {acc}", a = in(reg) a, b = in(reg) b, acc = in(reg) acc, r = lateout(reg) r, options(pure, nomem, nostack)) };
    r
}

/// Portable stand-in for `SXTB16` (the definition the host tests run the packing with).
#[cfg(not(tmf_arm_dsp))]
#[inline(always)]
fn sxtb16(w: u32) -> u32 {
    word_i16(w as u8 as i8 as i16, (w >> 16) as u8 as i8 as i16)
}

/// Portable stand-in for `SXTB16 w, ROR #8`.
#[cfg(not(tmf_arm_dsp))]
#[inline(always)]
fn sxtb16_ror8(w: u32) -> u32 {
    sxtb16(w.rotate_right(8))
}

/// Portable stand-in for `SMLAD` (wrapping, as the instruction).
#[cfg(not(tmf_arm_dsp))]
#[inline(always)]
fn smlad(a: u32, b: u32, acc: i32) -> i32 {
    let lane = |v: u32, hi: bool| (if hi { v >> 16 } else { v }) as u16 as i16 as i32;
    acc.wrapping_add(lane(a, false).wrapping_mul(lane(b, false))).wrapping_add(lane(a, true).wrapping_mul(lane(b, true)))
}

#[cfg(test)]
#[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
mod tests {
    use super::*;
    use crate::int8::arith::tests::xorshift;

    fn plain<const I: usize>(x: &[i16; I], w: &[i8; I]) -> i32 {
        x.iter().zip(w.iter()).map(|(&a, &b)| a as i32 * b as i32).sum()
    }

    /// The extremes of both operands and random ones; up to 256 inputs even full scale fits
    /// i32 (256 · 2^15 · 2^7 = 2^30).
    fn cases<const I: usize>(next: &mut impl FnMut() -> i8) -> ([[i16; I]; 4], [[i8; I]; 3]) {
        let xs = [[i16::MIN; I], [i16::MAX; I], core::array::from_fn(|i| (next() as i16) << (i % 9)), core::array::from_fn(|_| next() as i16)];
        (xs, [[-128i8; I], [127; I], core::array::from_fn(|_| next())])
    }

    fn check_dot<const I: usize>(next: &mut impl FnMut() -> i8) {
        let (xs, ws) = cases::<I>(next);
        for x in xs {
            for w in ws {
                assert_eq!(dot(&pair_inputs(&x), &w), plain(&x, &w), "I {I}");
            }
        }
    }

    fn check_block<const I: usize>(next: &mut impl FnMut() -> i8) {
        let (xs, ws) = cases::<I>(next);
        for x in xs {
            for w in ws {
                let rows = [w, w.map(|v| v.wrapping_neg()), core::array::from_fn(|_| next()), [-128; I]];
                let bias = [7, -3, 1 << 20, 0];
                let mut acc = [0i32; ROWS];
                block_rows(&pair_inputs(&x), &rows, &mut acc, &bias);
                for j in 0..ROWS {
                    assert_eq!(acc[j], bias[j] + plain(&x, &rows[j]), "I {I} row {j}");
                }
            }
        }
    }

    fn check_pair<const I: usize>(next: &mut impl FnMut() -> i8) {
        let (xs, ws) = cases::<I>(next);
        for (x, y) in xs.iter().zip(xs.iter().rev()) {
            for w in ws {
                let rows = [w, core::array::from_fn(|_| next())];
                let bias = [-11, 1 << 20];
                let mut acc = [[0i32; 2]; PAIR_ROWS];
                block_rows_pair(&pair_two(x, y), &rows, &mut acc, &bias);
                for r in 0..PAIR_ROWS {
                    assert_eq!(acc[r], [bias[r] + plain(x, &rows[r]), bias[r] + plain(y, &rows[r])], "I {I} row {r}");
                }
            }
        }
    }

    #[test]
    fn packed_sums_give_the_plain_sums() {
        let mut rng = xorshift(0x05ee_dd5b);
        let mut next = move || rng() as i8;
        // A tail of each length (dot), whole passes, and the model's widths.
        check_dot::<4>(&mut next);
        check_dot::<5>(&mut next);
        check_dot::<7>(&mut next);
        check_dot::<9>(&mut next);
        check_dot::<64>(&mut next);
        check_block::<8>(&mut next);
        check_block::<16>(&mut next);
        check_block::<64>(&mut next);
        check_block::<144>(&mut next);
        check_block::<256>(&mut next);
        check_pair::<8>(&mut next);
        check_pair::<64>(&mut next);
        check_pair::<144>(&mut next);
        check_pair::<288>(&mut next);
    }

    #[test]
    fn the_dsp_attention_gives_the_plain_sums() {
        crate::int8::kernels::tests::check_attention(store_key, attention_scores, store_value, |p, v, n| attention_context(p, v, &ValueSums::new(v, n), n));
    }

    #[test]
    fn the_stand_ins_are_the_instructions() {
        // SXTB16 on bytes 0x80, 0x7f, 0xff, 0x01 (little-endian word 0x01ff_7f80).
        let w = 0x01ff_7f80u32;
        assert_eq!(sxtb16(w), word_i16(-128, -1));
        assert_eq!(sxtb16_ror8(w), word_i16(127, 1));
        assert_eq!(smlad(word_i16(-2, 3), word_i16(5, -7), 100), 100 - 10 - 21);
        assert_eq!(pair_inputs(&[0i16, 1, 2, 3, 4, 5, 6, 7, 8]).0, [0, 2, 1, 3, 4, 6, 5, 7, 8]);
    }
}
