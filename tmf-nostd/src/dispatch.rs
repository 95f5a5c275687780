//! Run-time kernel selection for x86_64 hosts (feature `dispatch`, which needs `std`).
//!
//! A default `cargo build --release` targets baseline x86-64 (SSE2): without this module the
//! kernels are compiled for that and nothing else, whatever the CPU. With the feature, on
//! x86_64 builds that do not already enable AVX2 at compile time (`cfg(tmf_dispatch)`,
//! `build.rs`), the hot kernels exist once per [`KernelTier`] and each call picks the copy of
//! the tier selected for the process, detected once from the CPU's features:
//!
//! | tier | CPU features | f32 kernels | int8 kernels |
//! |---|---|---|---|
//! | `baseline` | SSE2 | portable, 4-wide | portable |
//! | `avx2` | AVX2, FMA | portable bodies compiled for AVX2 (8-wide) | portable bodies (`vpmaddwd`) |
//! | `avx512` | + AVX-512 F, BW, VL (Skylake-SP) | portable bodies compiled for AVX-512 (16-wide) | portable bodies (512-bit `vpmaddwd`), `int8::avx512`'s softmax |
//! | `avx512-vnni` | + AVX-512 VNNI (Cascade Lake) | as `avx512` | `int8::avx512` (`vpdpbusd`; its key and value layouts) |
//! | `avx512-vbmi` | + AVX-512 VBMI (Ice Lake, Zen 4) | as `avx512` | as `avx512-vnni`, and the GELU table by `vpermt2b` |
//!
//! Builds that enable AVX2 or more at compile time (`-C target-cpu=native`) keep their
//! compile-time kernels and only report the tier they were built for. The flight build (no
//! feature) is untouched: every kernel is chosen at compile time as before.
//!
//! **Same bits in every tier.** Each tier's entry point below is the portable kernel body
//! (an `#[inline(always)]` generic function of the kernel module) instantiated inside a
//! `#[target_feature]` function, so LLVM compiles the same operations with wider vectors.
//! Rust never contracts a multiply and an add into a fused multiply-add (it sets no
//! `contract` flag), so enabling `fma` changes no f32 result; integer sums are exact in any
//! order. The `int8::avx512` kernels compute the same integers by another route (their own
//! unit tests). The golden tiers run in each tier this CPU has (`TMF_KERNELS`,
//! `scripts/test.sh`), and the kernel unit tests compare each tier's form with the portable one.
//!
//! **One layout per process.** The VNNI tiers store the int8 key and value tables in
//! `int8::avx512`'s groups, the others in the portable layout; writer and reader ask the same
//! fixed tier, so a process never mixes them.
//!
//! **Forcing a tier.** `TMF_KERNELS=<tier name>`, read once at the first kernel call, caps the
//! tier (a tier the CPU lacks is never selected); [`kernel_tier`] says which one runs.
//!
//! **Why `unsafe` is allowed here (and only here on this target, with `int8::avx512`).**
//! Calling a `#[target_feature]` function from code compiled without the feature is `unsafe`:
//! the CPU must have it. The only way to call one is through a `Simd` token, which only
//! `Simd::detected` creates, after the CPU reported the tier's features; each `unsafe` call
//! rests on that.

#![allow(unsafe_code)]

extern crate std;

use core::sync::atomic::{AtomicU8, Ordering};

#[cfg(tmf_dispatch)]
use crate::config::{DIM, HEADS, HEAD_DIM, MAX_TOKENS};
#[cfg(tmf_dispatch)]
use crate::int8::weights::{QLinear, QNorm, EXP2_TABLE};
#[cfg(tmf_dispatch)]
use crate::weights::{Conv3x3, Linear, Norm};

/// A set of kernels the crate can run on this CPU, lowest first (the table in the module's
/// documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
#[non_exhaustive]
pub enum KernelTier {
    /// Baseline x86-64 (SSE2), what the build targets.
    Baseline,
    /// AVX2 + FMA (Haswell, Zen 1 and later); FMA is enabled but never used for f32 sums.
    Avx2,
    /// AVX-512 F, BW and VL without VNNI (Skylake-SP): 512-bit forms of the portable kernels.
    Avx512,
    /// AVX-512 VNNI as well (Cascade Lake): `vpdpbusd` int8 kernels.
    Avx512Vnni,
    /// AVX-512 VBMI as well (Ice Lake, Zen 4): the int8 GELU by `vpermt2b`.
    Avx512Vbmi,
}

impl KernelTier {
    /// Every tier, lowest first.
    pub const ALL: [KernelTier; 5] = [KernelTier::Baseline, KernelTier::Avx2, KernelTier::Avx512, KernelTier::Avx512Vnni, KernelTier::Avx512Vbmi];

    /// The tier's name, as `TMF_KERNELS` spells it.
    ///
    /// ```
    /// use tmf_nostd::dispatch::KernelTier;
    /// for tier in KernelTier::ALL {
    ///     assert_eq!(KernelTier::from_name(tier.name()), Some(tier));
    /// }
    /// ```
    pub const fn name(self) -> &'static str {
        match self {
            KernelTier::Baseline => "baseline",
            KernelTier::Avx2 => "avx2",
            KernelTier::Avx512 => "avx512",
            KernelTier::Avx512Vnni => "avx512-vnni",
            KernelTier::Avx512Vbmi => "avx512-vbmi",
        }
    }

    /// The tier called `name` (`"baseline"`, `"avx2"`, `"avx512"`, `"avx512-vnni"`,
    /// `"avx512-vbmi"`), if there is one.
    pub fn from_name(name: &str) -> Option<Self> {
        KernelTier::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The highest tier this CPU supports.
    pub fn detected() -> Self {
        use std::is_x86_feature_detected as has;
        if !(has!("avx2") && has!("fma")) {
            KernelTier::Baseline
        } else if !(has!("avx512f") && has!("avx512bw") && has!("avx512vl")) {
            KernelTier::Avx2
        } else if !has!("avx512vnni") {
            KernelTier::Avx512
        } else if !has!("avx512vbmi") {
            KernelTier::Avx512Vnni
        } else {
            KernelTier::Avx512Vbmi
        }
    }

    /// The tier a build that enables AVX2 or more at compile time runs: what its compile-time
    /// kernels use.
    const COMPILED: KernelTier = if cfg!(tmf_avx512_vbmi) {
        KernelTier::Avx512Vbmi
    } else if cfg!(tmf_avx512) {
        KernelTier::Avx512Vnni
    } else if cfg!(all(target_feature = "avx512f", target_feature = "avx512bw", target_feature = "avx512vl")) {
        KernelTier::Avx512
    } else {
        KernelTier::Avx2
    };
}

/// The selected tier, `0` before the first call (then `1 +` its index in [`KernelTier::ALL`]).
static SELECTED: AtomicU8 = AtomicU8::new(0);

/// The tier the kernels run in this process: the CPU's highest ([`KernelTier::detected`]),
/// capped by `TMF_KERNELS` when that names a tier. Decided at the first call and fixed after.
/// In a build that enables AVX2 at compile time, the tier its compile-time kernels were built
/// for (`-C target-cpu=native` on an AVX-512 VNNI CPU: [`KernelTier::Avx512Vnni`] or
/// [`KernelTier::Avx512Vbmi`]); there `TMF_KERNELS` changes nothing.
///
/// ```
/// use tmf_nostd::dispatch::{kernel_tier, KernelTier};
/// assert!(kernel_tier() <= KernelTier::detected());
/// ```
#[inline]
pub fn kernel_tier() -> KernelTier {
    if cfg!(target_feature = "avx2") {
        return KernelTier::COMPILED;
    }
    // Every kernel call asks: the load inline, the first call's selection out of line.
    match KernelTier::ALL.get((SELECTED.load(Ordering::Relaxed) as usize).wrapping_sub(1)) {
        Some(&tier) => tier,
        None => select_tier(),
    }
}

/// The first call's selection for [`kernel_tier`], stored for the calls after it.
#[cold]
#[inline(never)]
fn select_tier() -> KernelTier {
    let detected = KernelTier::detected();
    let requested = std::env::var("TMF_KERNELS").ok().and_then(|n| KernelTier::from_name(&n));
    let tier = requested.map_or(detected, |r| r.min(detected));
    // Every caller computes the same value: a race only stores it twice.
    SELECTED.store(1 + tier as u8, Ordering::Relaxed);
    tier
}

/// Proof that the CPU runs one of the wide tiers: the only way to reach the tier copies of the
/// portable kernels below.
#[cfg(tmf_dispatch)]
#[derive(Clone, Copy)]
pub(crate) struct Simd(Width);

/// The vector width of a [`Simd`] tier.
#[cfg(tmf_dispatch)]
#[derive(Clone, Copy)]
enum Width {
    /// [`KernelTier::Avx2`].
    Avx2,
    /// [`KernelTier::Avx512`] and above.
    Avx512,
}

/// `$f(args)` of the token's tier module.
#[cfg(tmf_dispatch)]
macro_rules! in_tier {
    ($token:expr, $f:ident($($arg:expr),*)) => {
        match $token.0 {
            // SAFETY: a `Simd` token exists only when the CPU has its tier's features
            // (`Simd::detected`), which are the features the tier's functions enable.
            Width::Avx2 => unsafe { avx2_tier::$f($($arg),*) },
            // SAFETY: as above.
            Width::Avx512 => unsafe { avx512_tier::$f($($arg),*) },
        }
    };
}

#[cfg(tmf_dispatch)]
impl Simd {
    /// The token, when the selected tier ([`kernel_tier`]) is above the baseline.
    #[inline]
    pub(crate) fn detected() -> Option<Self> {
        match kernel_tier() {
            KernelTier::Baseline => None,
            KernelTier::Avx2 => Some(Simd(Width::Avx2)),
            _ => Some(Simd(Width::Avx512)),
        }
    }

    /// [`crate::kernels::linear_rows`] in the tier (tiles of 16 or 64 outputs).
    #[inline]
    pub(crate) fn linear_rows<const I: usize, const O: usize, const R: usize>(self, l: &Linear<'_, I, O>, x: &[[f32; I]; R], y: &mut [[f32; O]; R]) {
        in_tier!(self, linear_rows(l, x, y))
    }

    /// [`crate::kernels::attention_scores_rows`] in the tier.
    #[inline]
    pub(crate) fn attention_scores_rows<const R: usize>(
        self,
        q: &[[f32; HEAD_DIM]; R],
        kt_head: &[[f32; MAX_TOKENS]; HEAD_DIM],
        scale: f32,
        rows: &mut [[f32; MAX_TOKENS]; R],
        n: usize,
    ) {
        in_tier!(self, attention_scores_rows(q, kt_head, scale, rows, n))
    }

    /// [`crate::kernels::attention_context_rows`] in the tier.
    #[inline]
    pub(crate) fn attention_context_rows<const R: usize>(self, p: &[[f32; MAX_TOKENS]; R], n: usize, v: &[[f32; DIM]], head: usize) -> [[f32; HEAD_DIM]; R] {
        in_tier!(self, attention_context_rows(p, n, v, head))
    }

    /// [`crate::kernels::softmax_rows`] in the tier (the vector-friendly truncation in `expf`).
    #[inline]
    pub(crate) fn softmax_rows<const R: usize>(self, rows: &mut [[f32; MAX_TOKENS]; R], n: usize) {
        in_tier!(self, softmax_rows(rows, n))
    }

    /// [`crate::kernels::layer_norm_rows`] in the tier.
    #[inline]
    pub(crate) fn layer_norm_rows<const R: usize>(self, n: &Norm<'_>, eps: f32, x: &[[f32; DIM]; R], y: &mut [[f32; DIM]; R]) {
        in_tier!(self, layer_norm_rows(n, eps, x, y))
    }

    /// [`crate::kernels::gelu`] in the tier.
    #[inline]
    pub(crate) fn gelu(self, x: &mut [f32]) {
        in_tier!(self, gelu(x))
    }

    /// [`crate::kernels::conv3x3_s2_row`] in the tier.
    #[inline]
    pub(crate) fn conv3x3_s2_row<const I: usize, const O: usize, const WI: usize, const WO: usize>(
        self,
        c: &Conv3x3<'_, I, O>,
        rows: [Option<&[[f32; I]; WI]>; 3],
        out: &mut [[f32; O]; WO],
    ) {
        in_tier!(self, conv3x3_s2_row(c, rows, out))
    }

    /// An int8 linear layer in the tier: [`crate::int8::kernels::accumulate`]'s sums (each
    /// output one `vpmaddwd` chain), then `out`, the layer's requantising output step, on them.
    #[inline]
    pub(crate) fn int8_linear<const I: usize, const O: usize, X: Copy + Into<i16>, F: FnOnce(&[i32])>(
        self,
        l: &QLinear<'_, I, O>,
        x: &[X; I],
        acc: &mut [i32],
        out: F,
    ) {
        in_tier!(self, int8_linear(l, x, acc, out))
    }

    /// [`crate::int8::kernels::attention_scores_portable`] in the tier.
    #[inline]
    pub(crate) fn int8_attention_scores(self, q: &[i8; DIM], kt: &[[i8; MAX_TOKENS]; DIM], n: usize, s: &mut [[i32; MAX_TOKENS]; HEADS]) {
        in_tier!(self, int8_attention_scores(q, kt, n, s))
    }

    /// [`crate::int8::kernels::attention_context_portable`] in the tier.
    #[inline]
    pub(crate) fn int8_attention_context(self, p: &[[i32; MAX_TOKENS]; HEADS], v: &[[i8; DIM]; MAX_TOKENS], n: usize) -> [i32; DIM] {
        in_tier!(self, int8_attention_context(p, v, n))
    }

    /// [`crate::int8::kernels::softmax_portable`] in the tier.
    #[inline]
    pub(crate) fn int8_softmax(self, exp2: &[i32; EXP2_TABLE], m: i32, s: i32, scores: &mut [i32]) {
        in_tier!(self, int8_softmax(exp2, m, s, scores))
    }

    /// [`crate::int8::kernels::layer_norm`] in the tier.
    #[inline]
    pub(crate) fn int8_layer_norm(self, n: &QNorm<'_>, x: &[i16; DIM], y: &mut [i8; DIM]) {
        in_tier!(self, int8_layer_norm(n, x, y))
    }
}

/// One tier's copies of the portable kernel bodies: each a `#[target_feature]` function
/// around the body, with the tier's f32 output tile (`tile`: the `TOKEN_BLOCK × tile`
/// accumulators fill half the tier's vector registers, as [`crate::kernels::TILE`] does for
/// compile-time builds).
#[cfg(tmf_dispatch)]
macro_rules! tier_kernels {
    ($(#[$doc:meta])* $tier:ident, $features:literal, tile = $tile:literal) => {
        $(#[$doc])*
        mod $tier {
            use super::*;

            #[target_feature(enable = $features)]
            pub(super) fn linear_rows<const I: usize, const O: usize, const R: usize>(l: &Linear<'_, I, O>, x: &[[f32; I]; R], y: &mut [[f32; O]; R]) {
                crate::kernels::linear_tiled::<I, O, R, $tile>(l, x, y);
            }

            #[target_feature(enable = $features)]
            pub(super) fn attention_scores_rows<const R: usize>(
                q: &[[f32; HEAD_DIM]; R],
                kt_head: &[[f32; MAX_TOKENS]; HEAD_DIM],
                scale: f32,
                rows: &mut [[f32; MAX_TOKENS]; R],
                n: usize,
            ) {
                crate::kernels::attention_scores_tiled::<R, $tile>(q, kt_head, scale, rows, n);
            }

            #[target_feature(enable = $features)]
            pub(super) fn attention_context_rows<const R: usize>(p: &[[f32; MAX_TOKENS]; R], n: usize, v: &[[f32; DIM]], head: usize) -> [[f32; HEAD_DIM]; R] {
                crate::kernels::attention_context_body(p, n, v, head)
            }

            #[target_feature(enable = $features)]
            pub(super) fn softmax_rows<const R: usize>(rows: &mut [[f32; MAX_TOKENS]; R], n: usize) {
                crate::kernels::softmax_body::<R, true>(rows, n);
            }

            #[target_feature(enable = $features)]
            pub(super) fn layer_norm_rows<const R: usize>(n: &Norm<'_>, eps: f32, x: &[[f32; DIM]; R], y: &mut [[f32; DIM]; R]) {
                crate::kernels::layer_norm_body(n, eps, x, y);
            }

            #[target_feature(enable = $features)]
            pub(super) fn gelu(x: &mut [f32]) {
                crate::kernels::gelu_body(x);
            }

            #[target_feature(enable = $features)]
            pub(super) fn conv3x3_s2_row<const I: usize, const O: usize, const WI: usize, const WO: usize>(
                c: &Conv3x3<'_, I, O>,
                rows: [Option<&[[f32; I]; WI]>; 3],
                out: &mut [[f32; O]; WO],
            ) {
                crate::kernels::conv3x3_s2_body(c, rows, out);
            }

            #[target_feature(enable = $features)]
            pub(super) fn int8_linear<const I: usize, const O: usize, X: Copy + Into<i16>, F: FnOnce(&[i32])>(l: &QLinear<'_, I, O>, x: &[X; I], acc: &mut [i32], out: F) {
                crate::int8::kernels::accumulate_body::<I, O, X, true>(l, x, acc);
                out(acc);
            }

            #[target_feature(enable = $features)]
            pub(super) fn int8_attention_scores(q: &[i8; DIM], kt: &[[i8; MAX_TOKENS]; DIM], n: usize, s: &mut [[i32; MAX_TOKENS]; HEADS]) {
                crate::int8::kernels::attention_scores_portable(q, kt, n, s);
            }

            #[target_feature(enable = $features)]
            pub(super) fn int8_attention_context(p: &[[i32; MAX_TOKENS]; HEADS], v: &[[i8; DIM]; MAX_TOKENS], n: usize) -> [i32; DIM] {
                crate::int8::kernels::attention_context_portable(p, v, n)
            }

            #[target_feature(enable = $features)]
            pub(super) fn int8_softmax(exp2: &[i32; EXP2_TABLE], m: i32, s: i32, scores: &mut [i32]) {
                crate::int8::kernels::softmax_portable(exp2, m, s, scores);
            }

            #[target_feature(enable = $features)]
            pub(super) fn int8_layer_norm(n: &QNorm<'_>, x: &[i16; DIM], y: &mut [i8; DIM]) {
                crate::int8::kernels::layer_norm_body::<true>(n, x, y);
            }
        }
    };
}

#[cfg(tmf_dispatch)]
tier_kernels!(
    /// [`KernelTier::Avx2`]: 8-lane `ymm` registers.
    avx2_tier, "avx2,fma", tile = 16
);

#[cfg(tmf_dispatch)]
tier_kernels!(
    /// [`KernelTier::Avx512`] and above: 16-lane `zmm` registers.
    avx512_tier, "avx512f,avx512bw,avx512vl,avx2,fma", tile = 64
);

#[cfg(all(test, tmf_dispatch))]
#[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
mod tests {
    use super::*;
    use crate::int8::arith::tests::xorshift;

    /// A wide-tier token exactly when the selected tier is above the baseline, and the
    /// `int8::avx512` tokens exactly in their tiers: no kernel of a tier the process did not
    /// select can be reached. `TMF_KERNELS` must be honoured (`scripts/test.sh` runs each tier).
    #[test]
    fn the_tokens_follow_the_selected_tier() {
        let tier = kernel_tier();
        assert!(tier <= KernelTier::detected());
        assert_eq!(Simd::detected().is_some(), tier > KernelTier::Baseline);
        assert_eq!(crate::int8::avx512::Avx512::get().is_some(), tier >= KernelTier::Avx512);
        assert_eq!(crate::int8::avx512::Vnni::get().is_some(), tier >= KernelTier::Avx512Vnni);
        assert_eq!(crate::int8::avx512::Vbmi::get().is_some(), tier >= KernelTier::Avx512Vbmi);
        if let Ok(name) = std::env::var("TMF_KERNELS") {
            assert_eq!(Some(tier), KernelTier::from_name(&name), "TMF_KERNELS={name} not honoured on this CPU");
        }
        std::eprintln!("kernel tier: {} (this CPU's highest: {})", tier.name(), KernelTier::detected().name());
    }

    /// The token of the selected wide tier for a kernel test, or `None` in the baseline tier
    /// (a CPU without AVX2, or `TMF_KERNELS=baseline`), where no tier copy can run.
    fn simd_for_test() -> Option<Simd> {
        let token = Simd::detected();
        assert_eq!(token.is_none(), kernel_tier() == KernelTier::Baseline);
        token
    }

    /// Test inputs: the xorshift stream `seed` as `i8`.
    fn bytes(seed: u64) -> impl FnMut() -> i8 {
        let mut stream = xorshift(seed);
        move || stream() as i8
    }

    /// Long-mantissa values in `[-1, 1)` from the xorshift stream.
    fn values<const N: usize>(next: &mut impl FnMut() -> i8) -> [f32; N] {
        core::array::from_fn(|_| (next() as f32 + (next() as f32) / 131.0) / 128.0)
    }

    /// Each f32 kernel of the selected tier gives the bits of the baseline body, on every
    /// token count shape.
    #[test]
    fn the_tier_f32_kernels_give_the_baseline_bits() {
        let Some(simd) = simd_for_test() else { return };
        let mut next = bytes(0x5eed);
        let w: [[f32; DIM]; DIM] = core::array::from_fn(|_| values(&mut next));
        let b: [f32; DIM] = values(&mut next);
        let l = Linear { w: &w, b: &b };
        let x: [[f32; DIM]; 4] = core::array::from_fn(|_| values(&mut next));
        let (mut got, mut want) = ([[0.0f32; DIM]; 4], [[0.0f32; DIM]; 4]);
        simd.linear_rows(&l, &x, &mut got);
        crate::kernels::linear_tiled::<DIM, DIM, 4, 8>(&l, &x, &mut want);
        assert_eq!(got.map(|r| r.map(f32::to_bits)), want.map(|r| r.map(f32::to_bits)), "linear");

        let g: [f32; DIM] = values(&mut next);
        let norm = Norm { g: &g, b: &b };
        simd.layer_norm_rows(&norm, 1e-5, &x, &mut got);
        crate::kernels::layer_norm_body(&norm, 1e-5, &x, &mut want);
        assert_eq!(got.map(|r| r.map(f32::to_bits)), want.map(|r| r.map(f32::to_bits)), "layer norm");

        // GELU over values of every size class (libm's intervals), and a remainder chunk.
        let mut big: [f32; 3 * DIM + 5] = core::array::from_fn(|i| (next() as f32) * 0.05 * (1 + i % 7) as f32);
        let mut plain = big;
        simd.gelu(&mut big);
        crate::kernels::gelu_body(&mut plain);
        assert_eq!(big.map(f32::to_bits), plain.map(f32::to_bits), "gelu");

        // A stem convolution row (16 → 32 channels, 8 columns → 4) under a padding row.
        let cw: [[[f32; 32]; 16]; 9] = core::array::from_fn(|_| core::array::from_fn(|_| values(&mut next)));
        let cb: [f32; 32] = values(&mut next);
        let conv = Conv3x3 { w: &cw, b: &cb };
        let input: [[[f32; 16]; 8]; 2] = core::array::from_fn(|_| core::array::from_fn(|_| values(&mut next)));
        let rows = [None, Some(&input[0]), Some(&input[1])];
        let (mut got, mut want) = ([[0.0f32; 32]; 4], [[0.0f32; 32]; 4]);
        simd.conv3x3_s2_row(&conv, rows, &mut got);
        crate::kernels::conv3x3_s2_body(&conv, rows, &mut want);
        assert_eq!(got.map(|r| r.map(f32::to_bits)), want.map(|r| r.map(f32::to_bits)), "conv3x3");

        let q: [[f32; HEAD_DIM]; 4] = core::array::from_fn(|_| values(&mut next));
        let kt: [[f32; MAX_TOKENS]; HEAD_DIM] = core::array::from_fn(|_| core::array::from_fn(|_| (next() as f32) / 7.0));
        let v: [[f32; DIM]; MAX_TOKENS] = core::array::from_fn(|_| values(&mut next));
        for n in [1, 15, 16, 17, 63, 64, 65, MAX_TOKENS] {
            let (mut s1, mut s2) = ([[f32::NAN; MAX_TOKENS]; 4], [[f32::NAN; MAX_TOKENS]; 4]);
            simd.attention_scores_rows(&q, &kt, 0.25, &mut s1, n);
            crate::kernels::attention_scores_tiled::<4, 8>(&q, &kt, 0.25, &mut s2, n);
            assert_eq!(s1.map(|r| r.map(f32::to_bits)), s2.map(|r| r.map(f32::to_bits)), "scores, n = {n}");
            simd.softmax_rows(&mut s1, n);
            crate::kernels::softmax_body::<4, false>(&mut s2, n);
            assert_eq!(s1.map(|r| r.map(f32::to_bits)), s2.map(|r| r.map(f32::to_bits)), "softmax, n = {n}");
            for head in 0..HEADS {
                let c1 = simd.attention_context_rows(&s1, n, &v, head);
                let c2 = crate::kernels::attention_context_body(&s2, n, &v, head);
                assert_eq!(c1.map(|r| r.map(f32::to_bits)), c2.map(|r| r.map(f32::to_bits)), "context, n = {n}, head {head}");
            }
        }
    }

    /// Each int8 copy of the selected tier gives the integers of the baseline body (the
    /// `int8::avx512` kernels are checked against the definitions in `int8::kernels`).
    #[test]
    fn the_tier_int8_kernels_give_the_baseline_integers() {
        let Some(simd) = simd_for_test() else { return };
        let mut next = bytes(0x1e55);
        let w: [[i8; DIM]; DIM + 3] = core::array::from_fn(|_| core::array::from_fn(|_| next()));
        let rq: [[i32; DIM + 3]; 3] = core::array::from_fn(|r| core::array::from_fn(|_| if r == 0 { next() as i32 * 1000 } else { 1 }));
        let l = QLinear { w: &w, rq: &rq };
        // Extreme inputs as well: the i16 range the residual stream uses.
        let x: [i16; DIM] = core::array::from_fn(|i| if i % 5 == 0 { i16::MIN + i as i16 } else { next() as i16 * 200 });
        let (mut got, mut want) = ([0i32; DIM + 3], [0i32; DIM + 3]);
        let mut seen = [0i32; DIM + 3];
        simd.int8_linear(&l, &x, &mut got, |acc| seen.copy_from_slice(acc));
        crate::int8::kernels::accumulate_body::<DIM, { DIM + 3 }, i16, false>(&l, &x, &mut want);
        assert_eq!(got, want, "accumulate");
        assert_eq!(seen, want, "the output step sees the sums");

        let q: [i8; DIM] = core::array::from_fn(|_| next());
        let kt: [[i8; MAX_TOKENS]; DIM] = core::array::from_fn(|_| core::array::from_fn(|_| next()));
        let v: [[i8; DIM]; MAX_TOKENS] = core::array::from_fn(|_| core::array::from_fn(|_| next()));
        let exp2: [i32; EXP2_TABLE] = core::array::from_fn(|i| (1 << 15) >> (i / 8).min(15));
        for n in [1, 63, 64, 65, MAX_TOKENS] {
            let (mut s1, mut s2) = ([[0i32; MAX_TOKENS]; HEADS], [[0i32; MAX_TOKENS]; HEADS]);
            simd.int8_attention_scores(&q, &kt, n, &mut s1);
            crate::int8::kernels::attention_scores_portable(&q, &kt, n, &mut s2);
            assert_eq!(s1, s2, "scores, n = {n}");
            for (r1, r2) in s1.iter_mut().zip(s2.iter_mut()) {
                simd.int8_softmax(&exp2, 1 << 30, 40, &mut r1[..n]);
                crate::int8::kernels::softmax_portable(&exp2, 1 << 30, 40, &mut r2[..n]);
            }
            assert_eq!(s1, s2, "softmax, n = {n}");
            assert_eq!(simd.int8_attention_context(&s1, &v, n), crate::int8::kernels::attention_context_portable(&s2, &v, n), "context, n = {n}");
        }
    }
}
