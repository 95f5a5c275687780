//! Sensor frames to network inputs, integer-only: the 4×4 binning the locator reads and the crop the
//! pose network reads (specified in `docs/crop-spec.md`, re-implemented in numpy by
//! `training/crop_ref.py`).
//!
//! Integer arithmetic makes the f32 and int8 pipelines see the same bytes on every build and target.
//! Every loop is bounded by constants: a crop costs at most `128² · 81` multiply-adds per modality.

use crate::config::{IMAGE, PIXELS};
use crate::error::Error;

/// Sensor frame side (pixels).
pub const SENSOR: usize = crate::config::SENSOR_PX;
/// Pixels in one sensor frame.
pub const SENSOR_PIXELS: usize = SENSOR * SENSOR;
/// Smallest crop side (sensor pixels): beyond 4× upsampling a crop holds no more information.
pub const SIDE_MIN: u32 = 32;
/// Largest crop side (sensor pixels): twice the frame, so a target at 3 m still fits when its distance
/// is under-estimated by 30 %.
pub const SIDE_MAX: u32 = 1024;
/// Value of crop pixels that fall outside the sensor frame (both modalities).
pub const FILL: u32 = 0;

/// Sub-pixel units per sensor pixel in the footprint arithmetic (`docs/crop-spec.md` §3).
const UNIT: i64 = IMAGE as i64;
/// Sensor pixels one output pixel's footprint can touch per axis (`SIDE_MAX / 128 + 1`).
const MAX_TAPS: usize = SIDE_MAX as usize / IMAGE + 1;

/// A pixel type the sensor delivers: `u8` (visible) or `u16` (thermal counts).
pub trait Sample: Copy + Default {
    /// The value as `u32`.
    fn widen(self) -> u32;
    /// Back from `u32`; callers only pass means of `Self` values, which always fit (saturates otherwise).
    fn narrow(v: u32) -> Self;
}

impl Sample for u8 {
    fn widen(self) -> u32 {
        u32::from(self)
    }
    fn narrow(v: u32) -> Self {
        u8::try_from(v).unwrap_or(u8::MAX)
    }
}

impl Sample for u16 {
    fn widen(self) -> u32 {
        u32::from(self)
    }
    fn narrow(v: u32) -> Self {
        u16::try_from(v).unwrap_or(u16::MAX)
    }
}

/// Bin a sensor frame 4×4 by an integer box mean, rounding half up: the locator's 128×128 input.
///
/// ```
/// use tmf_nostd::crop::{bin4, SENSOR_PIXELS};
/// let frame = vec![200u8; SENSOR_PIXELS];
/// let mut out = [0u8; tmf_nostd::PIXELS];
/// bin4(frame.as_slice().try_into()?, &mut out);
/// assert!(out.iter().all(|&p| p == 200));
/// # Ok::<(), core::array::TryFromSliceError>(())
/// ```
pub fn bin4<P: Sample>(src: &[P; SENSOR_PIXELS], dst: &mut [P; PIXELS]) {
    for (r, out_row) in dst.chunks_exact_mut(IMAGE).enumerate() {
        let band = src.chunks_exact(SENSOR).skip(4 * r).take(4);
        let mut sums = [0u32; IMAGE];
        for row in band {
            for (sum, quad) in sums.iter_mut().zip(row.chunks_exact(4)) {
                *sum += quad.iter().map(|p| p.widen()).sum::<u32>();
            }
        }
        for (o, s) in out_row.iter_mut().zip(sums) {
            *o = P::narrow((s + 8) >> 4);
        }
    }
}

/// A square window of the sensor frame: left column, top row and side, in sensor pixels.
///
/// Valid windows have `SIDE_MIN ≤ side ≤ SIDE_MAX` and overlap the frame by at least one pixel; every
/// constructor guarantees it, so [`crop`] cannot fail.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct CropWindow {
    x0: i32,
    y0: i32,
    side: u32,
}

impl CropWindow {
    /// A window from its integer corner and side, or [`Error::BadCropWindow`] when the side is outside
    /// `SIDE_MIN..=SIDE_MAX` or the window does not overlap the frame.
    ///
    /// ```
    /// use tmf_nostd::crop::CropWindow;
    /// assert!(CropWindow::new_checked(-100, 400, 128).is_ok());
    /// assert!(CropWindow::new_checked(512, 0, 128).is_err()); // right of the frame
    /// assert!(CropWindow::new_checked(0, 0, 16).is_err()); // too small
    /// ```
    pub fn new_checked(x0: i32, y0: i32, side: u32) -> Result<Self, Error> {
        let lo = 1 - i64::from(side);
        let hi = SENSOR as i64 - 1;
        let inside = |a: i32| (lo..=hi).contains(&i64::from(a));
        if (SIDE_MIN..=SIDE_MAX).contains(&side) && inside(x0) && inside(y0) {
            Ok(CropWindow { x0, y0, side })
        } else {
            Err(Error::BadCropWindow)
        }
    }

    /// The window for a centre `(u, v)` and side `side` in sensor pixels (continuous coordinates),
    /// rounded and clamped as `docs/crop-spec.md` §2 states: a non-finite side gives `SIDE_MAX`, a
    /// non-finite centre coordinate the frame centre. Total: every input gives a valid window.
    ///
    /// ```
    /// use tmf_nostd::crop::CropWindow;
    /// let w = CropWindow::from_centre(256.0, 100.4, 200.0);
    /// assert_eq!((w.x0(), w.y0(), w.side()), (156, 0, 200));
    /// assert_eq!(CropWindow::from_centre(f32::NAN, 1e9, f32::INFINITY).side(), 1024);
    /// ```
    pub fn from_centre(u: f32, v: f32, side: f32) -> Self {
        let s = if side.is_finite() {
            libm::roundf(side).clamp(SIDE_MIN as f32, SIDE_MAX as f32) as u32
        } else {
            SIDE_MAX
        };
        let half = s as f32 * 0.5;
        let lo = 1 - s as i32;
        let corner = |c: f32| {
            if c.is_finite() {
                // Clamped in f32 first so the cast is exact; the bounds are integers. `max`/`min`,
                // not `clamp`, which has a panic path for bounds the compiler cannot order.
                libm::roundf(c - half).max(lo as f32).min((SENSOR - 1) as f32) as i32
            } else {
                // Inside the bounds for every side up to SIDE_MAX.
                (SENSOR / 2) as i32 - (s / 2) as i32
            }
        };
        CropWindow {
            x0: corner(u),
            y0: corner(v),
            side: s,
        }
    }

    /// Left column of the window's first pixel (may be negative).
    pub fn x0(&self) -> i32 {
        self.x0
    }

    /// Top row of the window's first pixel (may be negative).
    pub fn y0(&self) -> i32 {
        self.y0
    }

    /// Side (sensor pixels).
    pub fn side(&self) -> u32 {
        self.side
    }

    /// Centre column (continuous sensor coordinates).
    pub fn centre_u(&self) -> f32 {
        self.x0 as f32 + self.side as f32 * 0.5
    }

    /// Centre row (continuous sensor coordinates).
    pub fn centre_v(&self) -> f32 {
        self.y0 as f32 + self.side as f32 * 0.5
    }
}

/// The sensor pixels output index `k` (0..128) overlaps along one axis and their overlaps, in `1/128`
/// pixel units: `(first pixel, weights)`. Weights past the footprint are 0.
fn taps(origin: i32, side: u32, k: usize) -> (i64, [u32; MAX_TAPS]) {
    let s = i64::from(side);
    let a = UNIT * i64::from(origin) + k as i64 * s;
    let b = a + s;
    let first = a.div_euclid(UNIT);
    let mut w = [0u32; MAX_TAPS];
    for (n, wn) in w.iter_mut().enumerate() {
        let lo = (first + n as i64) * UNIT;
        let overlap = (lo + UNIT).min(b) - lo.max(a);
        *wn = overlap.clamp(0, UNIT) as u32;
    }
    (first, w)
}

/// Resample `window` of a sensor frame to 128×128 by area-weighted means, integer-only
/// (`docs/crop-spec.md` §3): anti-aliased when the side exceeds 128, [`FILL`] outside the frame.
///
/// ```
/// use tmf_nostd::crop::{crop, CropWindow, SENSOR_PIXELS};
/// let frame = vec![1000u16; SENSOR_PIXELS];
/// let mut out = [0u16; tmf_nostd::PIXELS];
/// // Half of this window lies left of the frame: those pixels are the fill value, 0.
/// let w = CropWindow::new_checked(-256, 0, 512)?;
/// crop(frame.as_slice().try_into()?, &w, &mut out);
/// assert_eq!((out[0], out[127]), (0, 1000));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn crop<P: Sample>(src: &[P; SENSOR_PIXELS], window: &CropWindow, dst: &mut [P; PIXELS]) {
    // side ≥ SIDE_MIN by construction; `max(1)` keeps a division-by-zero panic path out of the
    // flight build all the same (the panic-never link of the firmware pipeline found it).
    let s2 = (u64::from(window.side) * u64::from(window.side)).max(1);
    let mut cols = [(0i64, [0u32; MAX_TAPS]); IMAGE];
    for (j, c) in cols.iter_mut().enumerate() {
        *c = taps(window.x0, window.side, j);
    }
    for (i, out_row) in dst.chunks_exact_mut(IMAGE).enumerate() {
        let (y_first, wy) = taps(window.y0, window.side, i);
        let mut acc = [0u64; IMAGE];
        for (n, &w_y) in wy.iter().enumerate() {
            let y = y_first + n as i64;
            let row = match usize::try_from(y) {
                Ok(y) if w_y > 0 => src.chunks_exact(SENSOR).nth(y),
                _ => None,
            };
            let Some(row) = row else { continue }; // outside the frame: FILL = 0 adds nothing
            for (a, (x_first, wx)) in acc.iter_mut().zip(&cols) {
                let mut line = 0u64;
                for (m, &w_x) in wx.iter().enumerate() {
                    let px = usize::try_from(x_first + m as i64)
                        .ok()
                        .and_then(|x| row.get(x))
                        .map_or(FILL, |p| p.widen());
                    line += u64::from(w_x) * u64::from(px);
                }
                *a += u64::from(w_y) * line;
            }
        }
        for (o, a) in out_row.iter_mut().zip(acc) {
            *o = P::narrow(u32::try_from((a + s2 / 2) / s2).unwrap_or(u32::MAX));
        }
    }
}

#[cfg(test)]
#[allow(clippy::indexing_slicing, clippy::unwrap_used)] // a test may panic: that is how it fails
mod tests {
    use super::*;

    extern crate std;
    use std::vec::Vec;

    fn frame(seed: u32) -> Vec<u16> {
        let mut x = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        (0..SENSOR_PIXELS)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                (x % 16384) as u16
            })
            .collect()
    }

    fn run(src: &[u16], w: &CropWindow) -> [u16; PIXELS] {
        let mut out = [0u16; PIXELS];
        crop(src.try_into().unwrap(), w, &mut out);
        out
    }

    #[test]
    fn side_128_copies_the_window() {
        let src = frame(1);
        let w = CropWindow::new_checked(37, 300, 128).unwrap();
        let out = run(&src, &w);
        for i in 0..IMAGE {
            for j in 0..IMAGE {
                assert_eq!(out[i * IMAGE + j], src[(300 + i) * SENSOR + 37 + j]);
            }
        }
    }

    #[test]
    fn whole_frame_equals_binning() {
        let src = frame(2);
        let mut binned = [0u16; PIXELS];
        bin4(src.as_slice().try_into().unwrap(), &mut binned);
        assert_eq!(
            run(&src, &CropWindow::new_checked(0, 0, 512).unwrap()),
            binned
        );
    }

    #[test]
    fn taps_cover_the_footprint_exactly() {
        for side in [SIDE_MIN, 77, 128, 129, 500, 1023, SIDE_MAX] {
            for origin in [-(side as i32) + 1, -3, 0, 5, 511] {
                for k in [0, 1, 63, 127] {
                    let (_, w) = taps(origin, side, k);
                    assert_eq!(
                        w.iter().sum::<u32>(),
                        side,
                        "side {side} origin {origin} k {k}"
                    );
                }
            }
        }
    }

    #[test]
    fn constant_frame_gives_constant_inside_and_fill_outside() {
        let src = std::vec![9000u16; SENSOR_PIXELS];
        let w = CropWindow::new_checked(400, -50, 256).unwrap();
        let out = run(&src, &w);
        // Output columns wholly inside the frame (x < 512): x0 + (j+1)·2 ≤ 512 → j ≤ 55.
        assert_eq!(out[30 * IMAGE], 9000);
        assert_eq!(out[30 * IMAGE + 55], 9000);
        assert_eq!(out[30 * IMAGE + 56], 0);
        assert_eq!(out[0], 0); // above the frame
    }

    #[test]
    fn from_centre_rounds_and_clamps() {
        let w = CropWindow::from_centre(10.0, 600.0, 10.0);
        assert_eq!((w.x0(), w.y0(), w.side()), (-6, 511, SIDE_MIN));
        let w = CropWindow::from_centre(-1e6, 0.0, 1e6);
        assert_eq!(
            (w.x0(), w.y0(), w.side()),
            (1 - SIDE_MAX as i32, -512, SIDE_MAX)
        );
        // Half away from zero: 100.5 → 101, −0.5 → −1.
        assert_eq!(CropWindow::from_centre(164.5, 63.5, 128.0).x0(), 101);
        assert_eq!(CropWindow::from_centre(164.5, 63.5, 128.0).y0(), -1);
        let w = CropWindow::from_centre(f32::NAN, f32::INFINITY, 300.0);
        assert_eq!((w.x0(), w.y0()), (106, 106));
        assert!(CropWindow::new_checked(w.x0(), w.y0(), w.side()).is_ok());
    }
}
