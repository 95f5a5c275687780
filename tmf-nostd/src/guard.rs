//! Modality-contention guard (paper §V, Limitations): keep a measured LRF range out of the
//! fusion when it contradicts the images.
//!
//! A multipath return from an antenna or a piece of debris gives a range that is finite,
//! positive and wrong (typically short). The transformer cannot tell, and averages it with
//! the silhouette into a pose that is neither. The guard runs the model first with the
//! null-range token, which gives an image-only range `ρ = |t̂|`; it admits the LRF range `r`
//! unless `r < ρ − (tolerance_m + tolerance_frac · ρ)`, and then runs the model again with it.
//! The test is one-sided: the failure it guards against (multipath off a nearer part of the
//! target, debris in the beam) returns short; a return longer than the images suggest is let
//! through, so the image-only range's long-side errors cost no false rejections. A contended range is dropped: the image-only estimate is returned, flagged
//! [`Flags::range_contended`](crate::Flags::range_contended).
//!
//! Cost: two forward passes when a usable range is present (one otherwise). The work is
//! still bounded and input-independent in kind; a caller that cannot afford two passes
//! calls `infer` and accepts the contention risk.
//!
//! ```
//! use tmf_nostd::guard::RangeGuard;
//! let g = RangeGuard::new_checked(1.0, 0.1)?;
//! assert!(g.admits(10.0, 9.0));  // 1 m short of 10 m: within 1 m + 10 %
//! assert!(!g.admits(10.0, 6.0)); // 4 m short: contended
//! assert!(g.admits(10.0, 16.0)); // long returns are not contended
//! assert!(RangeGuard::new_checked(f32::NAN, 0.1).is_err());
//! # Ok::<(), tmf_nostd::Error>(())
//! ```

use crate::output::Estimate;
use crate::walk::{forward, Frame, Walk};
use crate::Error;

/// Consistency test between the LRF range and the image-only range estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct RangeGuard {
    tolerance_m: f32,
    tolerance_frac: f32,
}

impl RangeGuard {
    /// The shipped tolerances: about 1 % false rejections on clean simulator frames of a
    /// calibration seed with the shipped fusion weights (`tmf guard-eval`, see
    /// `docs/reliability/README.md`). Recalibrate with new weights.
    pub const DEFAULT: RangeGuard = RangeGuard { tolerance_m: 0.0, tolerance_frac: 0.6 };

    /// A guard admitting `r ≥ ρ − (tolerance_m + tolerance_frac · ρ)`. Both tolerances must be
    /// finite and non-negative ([`Error::GuardToleranceOutOfRange`] otherwise).
    pub fn new_checked(tolerance_m: f32, tolerance_frac: f32) -> Result<Self, Error> {
        let ok = |v: f32| v.is_finite() && v >= 0.0;
        if ok(tolerance_m) && ok(tolerance_frac) {
            Ok(RangeGuard { tolerance_m, tolerance_frac })
        } else {
            Err(Error::GuardToleranceOutOfRange)
        }
    }

    /// Absolute tolerance, metres.
    pub fn tolerance_m(&self) -> f32 {
        self.tolerance_m
    }

    /// Tolerance as a fraction of the image-only range.
    pub fn tolerance_frac(&self) -> f32 {
        self.tolerance_frac
    }

    /// Whether the LRF range `lrf_m` is consistent with the image-only range `image_m`: not
    /// shorter than it by more than the tolerance.
    pub fn admits(&self, image_m: f32, lrf_m: f32) -> bool {
        let tol = self.tolerance_m + self.tolerance_frac * image_m;
        // Written so that a NaN anywhere admits nothing.
        image_m - lrf_m <= tol
    }
}

impl Default for RangeGuard {
    fn default() -> Self {
        RangeGuard::DEFAULT
    }
}

/// [`forward`] behind the guard. Without a usable range (or for the visual baseline) this is
/// exactly one ordinary pass; with one, an image-only pass decides whether to make the second.
pub(crate) fn forward_guarded<W: Walk<Heads = crate::output::HeadOutputs>>(w: &W, state: &mut W::State, frame: &Frame<'_>, guard: &RangeGuard) -> Estimate {
    let usable = frame.range_m.filter(|r| r.is_finite() && *r > 0.0);
    let (Some(r), true) = (usable, w.modalities().fused()) else {
        return forward(w, state, frame, &mut ());
    };
    let image_only = forward(w, state, &Frame { range_m: None, ..*frame }, &mut ());
    // Without a valid image translation there is nothing to contradict the LRF: trust it.
    if !image_only.flags.translation_valid || guard.admits(image_only.translation_m.norm(), r) {
        return forward(w, state, frame, &mut ());
    }
    let mut e = image_only;
    e.flags.range_contended = true;
    e
}
