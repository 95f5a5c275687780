//! Run-time kernel selection for x86_64 hosts (feature `dispatch`, which needs `std`).
//!
//! A default `cargo build --release` targets baseline x86-64 (SSE2): without this module the
//! kernels are compiled for that and nothing else, whatever the CPU. With the feature, on
//! x86_64 builds that do not already enable AVX2 at compile time (`cfg(tmf_dispatch)`,
//! `build.rs`), the hot kernels exist twice, the second time compiled for AVX2 + FMA, and each
//! call picks one by the CPU's features, detected once per process. Builds that enable AVX2
//! or more at compile time (`-C target-cpu=native`) keep their compile-time kernels (wider,
//! e.g. AVX-512) and only report the tier. The flight build (no feature) is untouched: every
//! kernel is chosen at compile time as before.
//!
//! **Same bits in every tier.** Each AVX2 entry point below is the portable kernel body
//! (an `#[inline(always)]` generic function of the kernel module) instantiated inside a
//! `#[target_feature(enable = "avx2,fma")]` function, so LLVM compiles the same operations
//! with wider vectors. Rust never contracts a multiply and an add into a fused multiply-add
//! (it sets no `contract` flag), so enabling `fma` changes no f32 result; integer sums are
//! exact in any order. The golden tiers run in each tier this CPU has (`TMF_KERNELS`,
//! `scripts/test.sh`), and the kernel unit tests compare each AVX2 form with the portable one.
//!
//! **Forcing a tier.** `TMF_KERNELS=baseline` (or `avx2`), read once at the first kernel call,
//! caps the tier (a tier the CPU lacks is never selected); [`kernel_tier`] says which one runs.
//!
//! **Why `unsafe` is allowed here (and only here on this target).** Calling a
//! `#[target_feature]` function from code compiled without the feature is `unsafe`: the CPU
//! must have it. The only way to call one is through an `Avx2` token, which only
//! `Avx2::detected` creates, after the CPU reported AVX2 and FMA; each `unsafe` call rests
//! on that.

#![allow(unsafe_code)]

extern crate std;

use core::sync::atomic::{AtomicU8, Ordering};

#[cfg(tmf_dispatch)]
use crate::config::{DIM, HEADS, HEAD_DIM, MAX_TOKENS};
#[cfg(tmf_dispatch)]
use crate::int8::weights::{QLinear, QNorm, EXP2_TABLE};
#[cfg(tmf_dispatch)]
use crate::weights::{Linear, Norm};

/// A set of kernels the crate can run on this CPU, lowest first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
#[non_exhaustive]
pub enum KernelTier {
    /// Baseline x86-64 (SSE2), what the build targets.
    Baseline,
    /// AVX2 + FMA (Haswell, Zen 1 and later); FMA is enabled but never used for f32 sums.
    Avx2,
}

impl KernelTier {
    /// The tier's name, as `TMF_KERNELS` spells it.
    ///
    /// ```
    /// use tmf_nostd::dispatch::KernelTier;
    /// assert_eq!(KernelTier::from_name(KernelTier::Avx2.name()), Some(KernelTier::Avx2));
    /// ```
    pub const fn name(self) -> &'static str {
        match self {
            KernelTier::Baseline => "baseline",
            KernelTier::Avx2 => "avx2",
        }
    }

    /// The tier called `name` (`"baseline"`, `"avx2"`), if there is one.
    pub fn from_name(name: &str) -> Option<Self> {
        [KernelTier::Baseline, KernelTier::Avx2].into_iter().find(|t| t.name() == name)
    }

    /// The highest tier this CPU supports.
    pub fn detected() -> Self {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            KernelTier::Avx2
        } else {
            KernelTier::Baseline
        }
    }
}

/// The selected tier, `0` before the first call (then `1 + KernelTier as u8`).
static SELECTED: AtomicU8 = AtomicU8::new(0);

/// The tier the kernels run in this process: the CPU's highest ([`KernelTier::detected`]),
/// capped by `TMF_KERNELS` when that names a tier. Decided at the first call and fixed after.
/// In a build that enables AVX2 at compile time, always [`KernelTier::Avx2`]: every kernel is
/// compiled for the build's features (AVX2 or more) and `TMF_KERNELS` changes nothing.
///
/// ```
/// use tmf_nostd::dispatch::{kernel_tier, KernelTier};
/// assert!(kernel_tier() <= KernelTier::detected());
/// ```
pub fn kernel_tier() -> KernelTier {
    if cfg!(target_feature = "avx2") {
        return KernelTier::Avx2;
    }
    match SELECTED.load(Ordering::Relaxed) {
        1 => KernelTier::Baseline,
        2 => KernelTier::Avx2,
        _ => {
            let detected = KernelTier::detected();
            let requested = std::env::var("TMF_KERNELS").ok().and_then(|n| KernelTier::from_name(&n));
            let tier = requested.map_or(detected, |r| r.min(detected));
            // Every caller computes the same value: a race only stores it twice.
            SELECTED.store(1 + tier as u8, Ordering::Relaxed);
            tier
        }
    }
}

/// Proof that the CPU has AVX2 and FMA: the only way to reach the AVX2 kernels.
#[cfg(tmf_dispatch)]
#[derive(Clone, Copy)]
pub(crate) struct Avx2(());

#[cfg(tmf_dispatch)]
impl Avx2 {
    /// The token, when the selected tier ([`kernel_tier`]) is AVX2 or above.
    #[inline]
    pub(crate) fn detected() -> Option<Self> {
        (kernel_tier() >= KernelTier::Avx2).then_some(Avx2(()))
    }

    /// [`crate::kernels::linear_rows`] for AVX2 (tile of 16 outputs: two `ymm` per row).
    #[inline]
    pub(crate) fn linear_rows<const I: usize, const O: usize, const R: usize>(self, l: &Linear<'_, I, O>, x: &[[f32; I]; R], y: &mut [[f32; O]; R]) {
        // SAFETY: `self` exists only when the CPU has AVX2 and FMA (`Avx2::detected`).
        unsafe { linear_rows_avx2(l, x, y) }
    }

    /// [`crate::kernels::attention_scores_rows`] for AVX2.
    #[inline]
    pub(crate) fn attention_scores_rows<const R: usize>(
        self,
        q: &[[f32; HEAD_DIM]; R],
        kt_head: &[[f32; MAX_TOKENS]; HEAD_DIM],
        scale: f32,
        rows: &mut [[f32; MAX_TOKENS]; R],
        n: usize,
    ) {
        // SAFETY: as for `linear_rows`.
        unsafe { attention_scores_rows_avx2(q, kt_head, scale, rows, n) }
    }

    /// [`crate::kernels::attention_context_rows`] for AVX2.
    #[inline]
    pub(crate) fn attention_context_rows<const R: usize>(self, p: &[[f32; MAX_TOKENS]; R], n: usize, v: &[[f32; DIM]], head: usize) -> [[f32; HEAD_DIM]; R] {
        // SAFETY: as for `linear_rows`.
        unsafe { attention_context_rows_avx2(p, n, v, head) }
    }

    /// [`crate::kernels::softmax_rows`] for AVX2 (the vector-friendly truncation in `expf`).
    #[inline]
    pub(crate) fn softmax_rows<const R: usize>(self, rows: &mut [[f32; MAX_TOKENS]; R], n: usize) {
        // SAFETY: as for `linear_rows`.
        unsafe { softmax_rows_avx2(rows, n) }
    }

    /// [`crate::kernels::layer_norm_rows`] for AVX2.
    #[inline]
    pub(crate) fn layer_norm_rows<const R: usize>(self, n: &Norm<'_>, eps: f32, x: &[[f32; DIM]; R], y: &mut [[f32; DIM]; R]) {
        // SAFETY: as for `linear_rows`.
        unsafe { layer_norm_rows_avx2(n, eps, x, y) }
    }

    /// [`crate::kernels::gelu`] for AVX2.
    #[inline]
    pub(crate) fn gelu(self, x: &mut [f32]) {
        // SAFETY: as for `linear_rows`.
        unsafe { gelu_avx2(x) }
    }

    /// An int8 linear layer for AVX2: [`crate::int8::kernels::accumulate`]'s sums (each output
    /// one `vpmaddwd` chain), then `out`, the layer's requantising output step, on them.
    #[inline]
    pub(crate) fn int8_linear<const I: usize, const O: usize, X: Copy + Into<i16>, F: FnOnce(&[i32])>(
        self,
        l: &QLinear<'_, I, O>,
        x: &[X; I],
        acc: &mut [i32],
        out: F,
    ) {
        // SAFETY: as for `linear_rows`.
        unsafe { int8_linear_avx2(l, x, acc, out) }
    }

    /// [`crate::int8::kernels::attention_scores_portable`] for AVX2.
    #[inline]
    pub(crate) fn int8_attention_scores(self, q: &[i8; DIM], kt: &[[i8; MAX_TOKENS]; DIM], n: usize, s: &mut [[i32; MAX_TOKENS]; HEADS]) {
        // SAFETY: as for `linear_rows`.
        unsafe { int8_attention_scores_avx2(q, kt, n, s) }
    }

    /// [`crate::int8::kernels::attention_context_portable`] for AVX2.
    #[inline]
    pub(crate) fn int8_attention_context(self, p: &[[i32; MAX_TOKENS]; HEADS], v: &[[i8; DIM]; MAX_TOKENS], n: usize) -> [i32; DIM] {
        // SAFETY: as for `linear_rows`.
        unsafe { int8_attention_context_avx2(p, v, n) }
    }

    /// [`crate::int8::kernels::softmax_portable`] for AVX2.
    #[inline]
    pub(crate) fn int8_softmax(self, exp2: &[i32; EXP2_TABLE], m: i32, s: i32, scores: &mut [i32]) {
        // SAFETY: as for `linear_rows`.
        unsafe { int8_softmax_avx2(exp2, m, s, scores) }
    }

    /// [`crate::int8::kernels::layer_norm`] for AVX2.
    #[inline]
    pub(crate) fn int8_layer_norm(self, n: &QNorm<'_>, x: &[i16; DIM], y: &mut [i8; DIM]) {
        // SAFETY: as for `linear_rows`.
        unsafe { int8_layer_norm_avx2(n, x, y) }
    }
}

/// f32 output tile of the AVX2 linear and score kernels: two 8-lane registers per row.
#[cfg(tmf_dispatch)]
const TILE_AVX2: usize = 16;

#[cfg(tmf_dispatch)]
#[target_feature(enable = "avx2,fma")]
fn linear_rows_avx2<const I: usize, const O: usize, const R: usize>(l: &Linear<'_, I, O>, x: &[[f32; I]; R], y: &mut [[f32; O]; R]) {
    crate::kernels::linear_tiled::<I, O, R, TILE_AVX2>(l, x, y);
}

#[cfg(tmf_dispatch)]
#[target_feature(enable = "avx2,fma")]
fn attention_scores_rows_avx2<const R: usize>(
    q: &[[f32; HEAD_DIM]; R],
    kt_head: &[[f32; MAX_TOKENS]; HEAD_DIM],
    scale: f32,
    rows: &mut [[f32; MAX_TOKENS]; R],
    n: usize,
) {
    crate::kernels::attention_scores_tiled::<R, TILE_AVX2>(q, kt_head, scale, rows, n);
}

#[cfg(tmf_dispatch)]
#[target_feature(enable = "avx2,fma")]
fn attention_context_rows_avx2<const R: usize>(p: &[[f32; MAX_TOKENS]; R], n: usize, v: &[[f32; DIM]], head: usize) -> [[f32; HEAD_DIM]; R] {
    crate::kernels::attention_context_body(p, n, v, head)
}

#[cfg(tmf_dispatch)]
#[target_feature(enable = "avx2,fma")]
fn softmax_rows_avx2<const R: usize>(rows: &mut [[f32; MAX_TOKENS]; R], n: usize) {
    crate::kernels::softmax_body::<R, true>(rows, n);
}

#[cfg(tmf_dispatch)]
#[target_feature(enable = "avx2,fma")]
fn layer_norm_rows_avx2<const R: usize>(n: &Norm<'_>, eps: f32, x: &[[f32; DIM]; R], y: &mut [[f32; DIM]; R]) {
    crate::kernels::layer_norm_body(n, eps, x, y);
}

#[cfg(tmf_dispatch)]
#[target_feature(enable = "avx2,fma")]
fn gelu_avx2(x: &mut [f32]) {
    crate::kernels::gelu_body(x);
}

#[cfg(tmf_dispatch)]
#[target_feature(enable = "avx2,fma")]
fn int8_linear_avx2<const I: usize, const O: usize, X: Copy + Into<i16>, F: FnOnce(&[i32])>(l: &QLinear<'_, I, O>, x: &[X; I], acc: &mut [i32], out: F) {
    crate::int8::kernels::accumulate_body::<I, O, X, true>(l, x, acc);
    out(acc);
}

#[cfg(tmf_dispatch)]
#[target_feature(enable = "avx2,fma")]
fn int8_attention_scores_avx2(q: &[i8; DIM], kt: &[[i8; MAX_TOKENS]; DIM], n: usize, s: &mut [[i32; MAX_TOKENS]; HEADS]) {
    crate::int8::kernels::attention_scores_portable(q, kt, n, s);
}

#[cfg(tmf_dispatch)]
#[target_feature(enable = "avx2,fma")]
fn int8_attention_context_avx2(p: &[[i32; MAX_TOKENS]; HEADS], v: &[[i8; DIM]; MAX_TOKENS], n: usize) -> [i32; DIM] {
    crate::int8::kernels::attention_context_portable(p, v, n)
}

#[cfg(tmf_dispatch)]
#[target_feature(enable = "avx2,fma")]
fn int8_softmax_avx2(exp2: &[i32; EXP2_TABLE], m: i32, s: i32, scores: &mut [i32]) {
    crate::int8::kernels::softmax_portable(exp2, m, s, scores);
}

#[cfg(tmf_dispatch)]
#[target_feature(enable = "avx2,fma")]
fn int8_layer_norm_avx2(n: &QNorm<'_>, x: &[i16; DIM], y: &mut [i8; DIM]) {
    crate::int8::kernels::layer_norm_body::<true>(n, x, y);
}

#[cfg(all(test, tmf_dispatch))]
#[allow(clippy::indexing_slicing)] // a test may panic: that is how it fails
mod tests {
    use super::*;
    use crate::int8::arith::tests::xorshift;

    /// The AVX2 token exactly when the selected tier is AVX2: on a CPU without it (or under
    /// `TMF_KERNELS=baseline`) no AVX2 kernel can be reached.
    #[test]
    fn the_token_follows_the_selected_tier() {
        assert!(kernel_tier() <= KernelTier::detected());
        assert_eq!(Avx2::detected().is_some(), kernel_tier() == KernelTier::Avx2);
        if let Ok(name) = std::env::var("TMF_KERNELS") {
            assert_eq!(Some(kernel_tier()), KernelTier::from_name(&name), "TMF_KERNELS={name} not honoured on this CPU");
        }
    }

    /// The AVX2 token for a kernel test, or `None` on a CPU (or under `TMF_KERNELS`) without the
    /// tier, where no AVX2 kernel can run and the selected tier must say so.
    fn avx2_for_test() -> Option<Avx2> {
        let token = Avx2::detected();
        assert_eq!(token.is_none(), kernel_tier() < KernelTier::Avx2);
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

    /// Each f32 AVX2 kernel gives the bits of the baseline body, on every token count shape.
    #[test]
    fn the_avx2_f32_kernels_give_the_baseline_bits() {
        let Some(avx2) = avx2_for_test() else { return };
        let mut next = bytes(0x5eed);
        let w: [[f32; DIM]; DIM] = core::array::from_fn(|_| values(&mut next));
        let b: [f32; DIM] = values(&mut next);
        let l = Linear { w: &w, b: &b };
        let x: [[f32; DIM]; 4] = core::array::from_fn(|_| values(&mut next));
        let (mut got, mut want) = ([[0.0f32; DIM]; 4], [[0.0f32; DIM]; 4]);
        avx2.linear_rows(&l, &x, &mut got);
        crate::kernels::linear_tiled::<DIM, DIM, 4, 8>(&l, &x, &mut want);
        assert_eq!(got.map(|r| r.map(f32::to_bits)), want.map(|r| r.map(f32::to_bits)), "linear");

        let g: [f32; DIM] = values(&mut next);
        let norm = Norm { g: &g, b: &b };
        avx2.layer_norm_rows(&norm, 1e-5, &x, &mut got);
        crate::kernels::layer_norm_body(&norm, 1e-5, &x, &mut want);
        assert_eq!(got.map(|r| r.map(f32::to_bits)), want.map(|r| r.map(f32::to_bits)), "layer norm");

        // GELU over values of every size class (libm's intervals), and a remainder chunk.
        let mut big: [f32; 3 * DIM + 5] = core::array::from_fn(|i| (next() as f32) * 0.05 * (1 + i % 7) as f32);
        let mut plain = big;
        avx2.gelu(&mut big);
        crate::kernels::gelu_body(&mut plain);
        assert_eq!(big.map(f32::to_bits), plain.map(f32::to_bits), "gelu");

        let q: [[f32; HEAD_DIM]; 4] = core::array::from_fn(|_| values(&mut next));
        let kt: [[f32; MAX_TOKENS]; HEAD_DIM] = core::array::from_fn(|_| core::array::from_fn(|_| (next() as f32) / 7.0));
        let v: [[f32; DIM]; MAX_TOKENS] = core::array::from_fn(|_| values(&mut next));
        for n in [1, 15, 16, 17, 65, MAX_TOKENS] {
            let (mut s1, mut s2) = ([[f32::NAN; MAX_TOKENS]; 4], [[f32::NAN; MAX_TOKENS]; 4]);
            avx2.attention_scores_rows(&q, &kt, 0.25, &mut s1, n);
            crate::kernels::attention_scores_tiled::<4, 8>(&q, &kt, 0.25, &mut s2, n);
            assert_eq!(s1.map(|r| r.map(f32::to_bits)), s2.map(|r| r.map(f32::to_bits)), "scores, n = {n}");
            avx2.softmax_rows(&mut s1, n);
            crate::kernels::softmax_body::<4, false>(&mut s2, n);
            assert_eq!(s1.map(|r| r.map(f32::to_bits)), s2.map(|r| r.map(f32::to_bits)), "softmax, n = {n}");
            for head in 0..HEADS {
                let c1 = avx2.attention_context_rows(&s1, n, &v, head);
                let c2 = crate::kernels::attention_context_body(&s2, n, &v, head);
                assert_eq!(c1.map(|r| r.map(f32::to_bits)), c2.map(|r| r.map(f32::to_bits)), "context, n = {n}, head {head}");
            }
        }
    }

    /// Each int8 AVX2 kernel gives the integers of the baseline body.
    #[test]
    fn the_avx2_int8_kernels_give_the_baseline_integers() {
        let Some(avx2) = avx2_for_test() else { return };
        let mut next = bytes(0x1e55);
        let w: [[i8; DIM]; DIM + 3] = core::array::from_fn(|_| core::array::from_fn(|_| next()));
        let rq: [[i32; DIM + 3]; 3] = core::array::from_fn(|r| core::array::from_fn(|_| if r == 0 { next() as i32 * 1000 } else { 1 }));
        let l = QLinear { w: &w, rq: &rq };
        // Extreme inputs as well: the i16 range the residual stream uses.
        let x: [i16; DIM] = core::array::from_fn(|i| if i % 5 == 0 { i16::MIN + i as i16 } else { next() as i16 * 200 });
        let (mut got, mut want) = ([0i32; DIM + 3], [0i32; DIM + 3]);
        let mut seen = [0i32; DIM + 3];
        avx2.int8_linear(&l, &x, &mut got, |acc| seen.copy_from_slice(acc));
        crate::int8::kernels::accumulate_body::<DIM, { DIM + 3 }, i16, false>(&l, &x, &mut want);
        assert_eq!(got, want, "accumulate");
        assert_eq!(seen, want, "the output step sees the sums");

        let q: [i8; DIM] = core::array::from_fn(|_| next());
        let kt: [[i8; MAX_TOKENS]; DIM] = core::array::from_fn(|_| core::array::from_fn(|_| next()));
        let v: [[i8; DIM]; MAX_TOKENS] = core::array::from_fn(|_| core::array::from_fn(|_| next()));
        let exp2: [i32; EXP2_TABLE] = core::array::from_fn(|i| (1 << 15) >> (i / 8).min(15));
        for n in [1, 63, 64, 65, MAX_TOKENS] {
            let (mut s1, mut s2) = ([[0i32; MAX_TOKENS]; HEADS], [[0i32; MAX_TOKENS]; HEADS]);
            avx2.int8_attention_scores(&q, &kt, n, &mut s1);
            crate::int8::kernels::attention_scores_portable(&q, &kt, n, &mut s2);
            assert_eq!(s1, s2, "scores, n = {n}");
            for (r1, r2) in s1.iter_mut().zip(s2.iter_mut()) {
                avx2.int8_softmax(&exp2, 1 << 30, 40, &mut r1[..n]);
                crate::int8::kernels::softmax_portable(&exp2, 1 << 30, 40, &mut r2[..n]);
            }
            assert_eq!(s1, s2, "softmax, n = {n}");
            assert_eq!(avx2.int8_attention_context(&s1, &v, n), crate::int8::kernels::attention_context_portable(&s2, &v, n), "context, n = {n}");
        }
    }
}
