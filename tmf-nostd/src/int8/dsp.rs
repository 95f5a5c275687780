//! Armv7E-M DSP form of the int8 linear layers' multiply-accumulate (`SXTB16` + `SMLAD`: two
//! `i16 × i16` products per instruction), compiled into the kernels only under
//! `cfg(tmf_arm_dsp)` (`build.rs`: `thumbv7em-*` targets, whose cores all have the DSP
//! extension). The same integers as the portable kernels: every sum is exact in `i32` by the
//! load-time bounds, so the order of the additions does not change the bits (tier 3 on the
//! target, and `packed_dot_gives_the_plain_sum` on every host, which runs the same packing with
//! portable stand-ins for the three instructions).
//!
//! **The packing.** `SXTB16 w` sign-extends bytes 0 and 2 of a word into two `i16` lanes,
//! `SXTB16 w, ROR #8` bytes 1 and 3; `SMLAD a, b, acc` adds `a.lo·b.lo + a.hi·b.hi` to `acc`.
//! Four consecutive weights `w0..w3` of one output row are one word, so their products pair
//! with the inputs `(x0, x2)` and `(x1, x3)`: [`pair_inputs`] reorders the widened inputs that
//! way once per layer call, and each group of four inputs then costs one load, two `SXTB16` and
//! two `SMLAD` per output (CMSIS-NN's `arm_nn_mat_mult_kernel_s8_s16` reads its weights the
//! same way).
//!
//! **Why `unsafe` is allowed here (and only here on this target).** `core::arch::arm`'s DSP
//! intrinsics are unstable and LLVM does not form `SMLAD` from `i8` code (`tmf-fw/README.md`),
//! so each instruction is one stable `asm!` statement on registers only: no memory, no stack,
//! and (`SXTB16`) no flags. `SMLAD` may set the sticky Q flag on an `i32` overflow, which the
//! load-time bounds rule out and nothing in the crate reads; it is declared as touching the
//! flags all the same.

#![cfg_attr(tmf_arm_dsp, allow(unsafe_code))]

/// Inputs per packed group: one word of four `i8` weights.
pub const GROUP: usize = 4;

/// Output rows per [`block`]: four accumulators, the two input pairs, the weight word and its
/// two unpacked halves stay in the M7's registers (eight rows spill accumulators to the stack
/// in every group: measured, more instructions).
pub const ROWS: usize = 4;
const _: () = assert!(super::kernels::CHANNEL_BLOCK.is_multiple_of(ROWS));

/// `x` reordered for [`dot`]: in each group of four, `[x0, x2, x1, x3]`, so that the group's
/// input pairs are the `i16` pairs `(x0, x2)` and `(x1, x3)` (a tail shorter than a group keeps
/// its order and is summed plainly).
#[inline(always)]
pub fn pair_inputs<const I: usize>(x: &[i16; I]) -> [i16; I] {
    let mut p = *x;
    let (groups, _) = p.as_chunks_mut::<GROUP>();
    for g in groups {
        g.swap(1, 2);
    }
    p
}

/// `Σ_i x_i · w_i` with `xp = pair_inputs(x)` (exact in `i32` by the load-time bounds).
#[inline(always)]
pub fn dot<const I: usize>(xp: &[i16; I], w: &[i8; I]) -> i32 {
    let (xg, xt) = xp.as_chunks::<GROUP>();
    let (wg, wt) = w.as_chunks::<GROUP>();
    let mut s = 0i32;
    for (x, w) in xg.iter().zip(wg.iter()) {
        s = group(s, word_i16(x[0], x[1]), word_i16(x[2], x[3]), u32::from_le_bytes(w.map(|b| b as u8)));
    }
    xt.iter().zip(wt.iter()).fold(s, |s, (&a, &b)| s.wrapping_add((a as i32).wrapping_mul(b as i32)))
}

/// `acc_j = bias_j + x · w_j` for a block of output rows with `xp = pair_inputs(x)`: the steps
/// of [`block_rows`]'s loop in Rust, with the stand-ins, so that the host tests check the
/// packing that the target's loop performs.
#[cfg(test)]
pub fn block<const I: usize, const B: usize>(xp: &[i16; I], w: &[[i8; I]], acc: &mut [i32], bias: &[i32]) {
    let mut s = [0i32; B];
    for (s, b) in s.iter_mut().zip(bias.iter()) {
        *s = *b;
    }
    let rows: [&[i8; I]; B] = core::array::from_fn(|j| w.get(j).unwrap_or(&[0; I]));
    let (xg, xt) = xp.as_chunks::<GROUP>();
    for (g, x) in xg.iter().enumerate() {
        let (x02, x13) = (word_i16(x[0], x[1]), word_i16(x[2], x[3]));
        let at = g * GROUP;
        for (s, r) in s.iter_mut().zip(rows.iter()) {
            let Some(Ok(wv)) = r.get(at..at + GROUP).map(<[i8; GROUP]>::try_from) else { continue };
            *s = group(*s, x02, x13, u32::from_le_bytes(wv.map(|b| b as u8)));
        }
    }
    let tail = xg.len() * GROUP;
    for (s, r) in s.iter_mut().zip(rows.iter()) {
        for (&a, &b) in xt.iter().zip(r.get(tail..).unwrap_or(&[])) {
            *s = s.wrapping_add((a as i32).wrapping_mul(b as i32));
        }
    }
    for (a, s) in acc.iter_mut().zip(s.iter()) {
        *a = *s;
    }
}

/// [`block`] for [`ROWS`] rows of a layer whose input count is a whole number of groups, as one
/// `asm!` loop: per group of four inputs one `LDRD` of the input pairs, then per row one `LDR`
/// of its weight word, two `SXTB16` and two `SMLAD`, all in registers, two groups per pass of
/// the loop (its three instructions of overhead halved; written out because
/// LLVM, given the same steps, keeps part of the accumulators on the stack: measured, ~30 %
/// more instructions per group).
#[cfg(tmf_arm_dsp)]
#[inline(always)]
pub fn block_rows<const I: usize>(xp: &Paired<I>, w: &[[i8; I]; ROWS], acc: &mut [i32; ROWS], bias: &[i32; ROWS]) {
    const { assert!(I.is_multiple_of(2 * GROUP) && I > 0 && 3 * I + 4 <= 4095, "whole pairs of groups; row offsets within LDR's 12-bit immediate") };
    let [mut a0, mut a1, mut a2, mut a3] = *bias;
    let x = xp.0.as_ptr();
    // SAFETY: the loop reads `I / 4` groups (two per pass): 8 bytes of `xp` per group from its start (`I`
    // i16 in all, 4-byte aligned by `Paired`, as LDRD needs), and per group one word of each of
    // the four rows `w[j]` at `w + j·I + 4g` (inside `w`: `4g + 4 ≤ I`; LDR needs no alignment
    // on the M7). It writes only the registers named, uses no stack, and leaves when the input
    // pointer reaches its end (`I / 8 ≥ 1` passes).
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
            end = in(reg) x.wrapping_add(I),
            wp = inout(reg) w.as_ptr().cast::<i8>() => _,
            a0 = inout(reg) a0,
            a1 = inout(reg) a1,
            a2 = inout(reg) a2,
            a3 = inout(reg) a3,
            x02 = out(reg) _,
            x13 = out(reg) _,
            w = out(reg) _,
            t = out(reg) _,
            r1 = const I,
            r2 = const 2 * I,
            r3 = const 3 * I,
            r1b = const I + 4,
            r2b = const 2 * I + 4,
            r3b = const 3 * I + 4,
            options(readonly, nostack),
        );
    }
    *acc = [a0, a1, a2, a3];
}

/// Inputs in [`pair_inputs`] order, 4-byte aligned for `LDRD`.
#[cfg(tmf_arm_dsp)]
#[repr(C, align(4))]
pub struct Paired<const I: usize>(pub [i16; I]);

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
mod tests {
    use super::*;
    use crate::int8::arith::tests::xorshift;

    fn plain<const I: usize>(x: &[i16; I], w: &[i8; I]) -> i32 {
        x.iter().zip(w.iter()).map(|(&a, &b)| a as i32 * b as i32).sum()
    }

    #[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
    fn check<const I: usize>(next: &mut impl FnMut() -> i8) {
        // The extremes of both operands and random ones.
        let xs: [[i16; I]; 4] = [[i16::MIN; I], [i16::MAX; I], core::array::from_fn(|i| (next() as i16) << (i % 9)), core::array::from_fn(|_| next() as i16)];
        for x in xs {
            for w in [[-128i8; I], [127; I], core::array::from_fn(|_| next())] {
                // Up to 256 inputs even full scale fits i32 (256 · 2^15 · 2^7 = 2^30).
                let xp = pair_inputs(&x);
                assert_eq!(dot(&xp, &w), plain(&x, &w), "I {I}");
                let rows = [w, w.map(|v| v.wrapping_neg()), core::array::from_fn(|_| next())];
                let bias = [7, -3, 1 << 20];
                let mut acc = [0i32; 3];
                block::<I, 3>(&xp, &rows, &mut acc, &bias);
                for j in 0..3 {
                    assert_eq!(acc[j], bias[j] + plain(&x, &rows[j]), "I {I} row {j}");
                }
            }
        }
    }

    #[test]
    fn packed_dot_gives_the_plain_sum() {
        let mut rng = xorshift(0x5eed_d5b);
        let mut next = move || rng() as i8;
        // Whole groups, a tail of each length, and the model's widths.
        check::<4>(&mut next);
        check::<5>(&mut next);
        check::<7>(&mut next);
        check::<9>(&mut next);
        check::<64>(&mut next);
        check::<144>(&mut next);
        check::<256>(&mut next);
    }

    #[test]
    #[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
    fn the_stand_ins_are_the_instructions() {
        // SXTB16 on bytes 0x80, 0x7f, 0xff, 0x01 (little-endian word 0x01ff_7f80).
        let w = 0x01ff_7f80u32;
        assert_eq!(sxtb16(w), word_i16(-128, -1));
        assert_eq!(sxtb16_ror8(w), word_i16(127, 1));
        assert_eq!(smlad(word_i16(-2, 3), word_i16(5, -7), 100), 100 - 10 - 21);
        assert_eq!(pair_inputs(&[0i16, 1, 2, 3, 4, 5, 6, 7, 8]), [0, 2, 1, 3, 4, 6, 5, 7, 8]);
    }
}
