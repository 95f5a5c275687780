//! The f32 kernels. Each fixes its operation order (DESIGN.md §5, tier 2): sums run in
//! increasing index order, no fused multiply-add, transcendental functions from `libm`.

use crate::config::DIM;
use crate::weights::{Linear, Norm};

/// `y = x W + b`, accumulating input `i = 0, 1, …` into every output, then adding the bias.
#[inline]
pub fn linear<const I: usize, const O: usize>(l: &Linear<'_, I, O>, x: &[f32; I], y: &mut [f32; O]) {
    *y = [0.0; O];
    for (xi, row) in x.iter().zip(l.w.iter()) {
        for (yo, w) in y.iter_mut().zip(row.iter()) {
            *yo += xi * w;
        }
    }
    for (yo, b) in y.iter_mut().zip(l.b.iter()) {
        *yo += b;
    }
}

/// LayerNorm over one token: biased variance, `((x - mean) * rstd) * g + b`.
#[inline]
pub fn layer_norm(n: &Norm<'_>, eps: f32, x: &[f32; DIM], y: &mut [f32; DIM]) {
    let inv = 1.0 / DIM as f32;
    let mean = x.iter().fold(0.0f32, |s, v| s + v) * inv;
    let var = x.iter().fold(0.0f32, |s, v| {
        let d = v - mean;
        s + d * d
    }) * inv;
    let rstd = 1.0 / libm::sqrtf(var + eps);
    for (((yo, xi), g), b) in y.iter_mut().zip(x).zip(n.g.iter()).zip(n.b.iter()) {
        *yo = (xi - mean) * rstd * g + b;
    }
}

/// Exact (erf) GELU in place: `x * 0.5 * (1 + erf(x / √2))`.
#[inline]
pub fn gelu(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = *v * 0.5 * (1.0 + libm::erff(*v * core::f32::consts::FRAC_1_SQRT_2));
    }
}

/// Softmax in place: subtract the maximum, `expf`, divide by the running sum.
#[inline]
pub fn softmax(x: &mut [f32]) {
    let max = x.iter().fold(f32::NEG_INFINITY, |m, &v| if v > m { v } else { m });
    let mut sum = 0.0f32;
    for v in x.iter_mut() {
        *v = libm::expf(*v - max);
        sum += *v;
    }
    for v in x.iter_mut() {
        *v /= sum;
    }
}

/// `Σ a_i b_i` in increasing `i`.
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).fold(0.0f32, |s, (x, y)| s + x * y)
}

/// `x += y` elementwise.
#[inline]
pub fn add_assign(x: &mut [f32], y: &[f32]) {
    for (a, b) in x.iter_mut().zip(y) {
        *a += b;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn softmax_sums_to_one_and_orders() {
        let mut x = [1.0f32, 2.0, 3.0];
        softmax(&mut x);
        assert!((x.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(x[0] < x[1] && x[1] < x[2]);
        // Known value: e^1 / (e^1 + e^2 + e^3) = 0.09003057.
        assert!((x[0] - 0.090_030_57).abs() < 1e-7);
    }

    #[test]
    fn gelu_known_values() {
        let mut x = [0.0f32, 1.0, -1.0, 3.0];
        gelu(&mut x);
        // GELU(1) = 0.8413447, GELU(-1) = -0.1586553, GELU(3) = 2.9959502.
        assert_eq!(x[0], 0.0);
        assert!((x[1] - 0.841_344_7).abs() < 1e-6);
        assert!((x[2] + 0.158_655_3).abs() < 1e-6);
        assert!((x[3] - 2.995_950_2).abs() < 1e-6);
    }

    #[test]
    fn linear_is_x_w_plus_b() {
        let w = [[1.0f32, 2.0], [3.0, 4.0], [5.0, 6.0]];
        let b = [0.5f32, -0.5];
        let l = Linear::<3, 2> { w: &w, b: &b };
        let mut y = [9.0f32; 2];
        linear(&l, &[1.0, 0.0, -1.0], &mut y);
        assert_eq!(y, [1.0 - 5.0 + 0.5, 2.0 - 6.0 - 0.5]);
    }

    #[test]
    fn layer_norm_standardises() {
        let g = [1.0f32; DIM];
        let b = [0.0f32; DIM];
        let n = Norm { g: &g, b: &b };
        let mut x = [0.0f32; DIM];
        for (i, v) in x.iter_mut().enumerate() {
            *v = i as f32;
        }
        let mut y = [0.0f32; DIM];
        layer_norm(&n, 1e-5, &x, &mut y);
        let mean: f32 = y.iter().sum::<f32>() / DIM as f32;
        let var: f32 = y.iter().map(|v| v * v).sum::<f32>() / DIM as f32;
        assert!(mean.abs() < 1e-5);
        assert!((var - 1.0).abs() < 1e-4);
    }
}
