//! Attention rollout (Abnar & Zuidema 2020) through the flight crate's probe (its attention rows),
//! and the Fig. 2 panels: grey | TIR | saliency.
//!
//! Rollout: per layer, average the heads, add the identity and renormalise the rows
//! (`Â = norm(0.5·A + 0.5·I)`), multiply through the layers, and read the CLS row:
//! `r = Â_L[0,:] · Â_{L-1} ⋯ Â_1`. The crate computes only the CLS query in the last layer,
//! which is exactly the row needed.

use anyhow::Context;
use image::{ImageBuffer, Rgb, RgbImage};
use std::path::Path;
use tmf_nostd::config::{GRID, IMAGE, LAYERS, PATCHES};

/// Collects the head-averaged attention of every layer.
pub struct Rollout {
    tokens: usize,
    heads: usize,
    /// `[layer][query][key]`, head-averaged (the last layer holds only query 0).
    attn: Vec<Vec<Vec<f64>>>,
}

impl Rollout {
    /// An empty collector for a sequence of `tokens`.
    pub fn new(tokens: usize) -> Self {
        Rollout { tokens, heads: tmf_nostd::config::HEADS, attn: vec![vec![vec![0.0; tokens]; tokens]; LAYERS] }
    }

    /// The rolled-out CLS relevance over all tokens (sums to 1).
    pub fn cls_row(&self) -> Vec<f64> {
        let n = self.tokens;
        let lift = |a: &[f64], i: usize| -> Vec<f64> {
            let mut row: Vec<f64> = a.iter().enumerate().map(|(j, &v)| 0.5 * v + if i == j { 0.5 } else { 0.0 }).collect();
            let s: f64 = row.iter().sum();
            row.iter_mut().for_each(|v| *v /= s);
            row
        };
        let mut r = lift(&self.attn[LAYERS - 1][0], 0);
        for l in (0..LAYERS - 1).rev() {
            let mut next = vec![0.0; n];
            for (i, &ri) in r.iter().enumerate() {
                for (nj, aj) in next.iter_mut().zip(lift(&self.attn[l][i], i)) {
                    *nj += ri * aj;
                }
            }
            r = next;
        }
        r
    }
}

impl tmf_nostd::probe::Probe for Rollout {
    fn attention(&mut self, layer: usize, _head: usize, query: usize, weights: &[f32]) {
        let inv = 1.0 / self.heads as f64;
        if let Some(row) = self.attn.get_mut(layer).and_then(|l| l.get_mut(query)) {
            for (a, &w) in row.iter_mut().zip(weights) {
                *a += w as f64 * inv;
            }
        }
    }
}

/// Shares of the CLS relevance on each modality: (CLS, visible, thermal, range).
pub fn shares(r: &[f64]) -> [f64; 4] {
    let sum = |a: usize, b: usize| r.get(a..b.min(r.len())).map_or(0.0, |s| s.iter().sum());
    [sum(0, 1), sum(1, 1 + PATCHES), sum(1 + PATCHES, 1 + 2 * PATCHES), sum(1 + 2 * PATCHES, 2 + 2 * PATCHES)]
}

fn inferno(t: f64) -> Rgb<u8> {
    // A short piecewise-linear approximation of a perceptual dark→bright colour map.
    const STOPS: [(f64, [f64; 3]); 5] =
        [(0.0, [0.0, 0.0, 4.0]), (0.25, [87.0, 16.0, 110.0]), (0.5, [188.0, 55.0, 84.0]), (0.75, [249.0, 142.0, 9.0]), (1.0, [252.0, 255.0, 164.0])];
    let t = t.clamp(0.0, 1.0);
    let k = STOPS.iter().position(|s| s.0 >= t).unwrap_or(4).max(1);
    let (t0, c0) = STOPS[k - 1];
    let (t1, c1) = STOPS[k];
    let u = (t - t0) / (t1 - t0);
    Rgb([0, 1, 2].map(|i| (c0[i] + u * (c1[i] - c0[i])) as u8))
}

/// Write `grey | TIR | saliency` at 3× scale. The saliency panel overlays the per-patch
/// relevance of the visible and thermal tokens (summed, since the sensors are co-boresighted)
/// on the grey image.
pub fn panels(path: &Path, visible: &[u8], thermal: &[u16], rollout: &[f64]) -> anyhow::Result<()> {
    const S: u32 = 3;
    let side = IMAGE as u32 * S;
    let mut img: RgbImage = ImageBuffer::new(3 * side + 2 * 4, side);
    let (tmin, tmax) = thermal.iter().fold((u16::MAX, 0u16), |(a, b), &v| (a.min(v), b.max(v)));
    let span = f64::from(tmax.saturating_sub(tmin).max(1));
    let patch: Vec<f64> = (0..PATCHES).map(|p| rollout.get(1 + p).unwrap_or(&0.0) + rollout.get(1 + PATCHES + p).unwrap_or(&0.0)).collect();
    // Min-max normalised for display: the map shows where attention concentrates.
    let (pmin, pmax) = patch.iter().fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    let prange = (pmax - pmin).max(1e-12);
    for y in 0..side {
        for x in 0..side {
            let (px, py) = ((x / S) as usize, (y / S) as usize);
            let i = py * IMAGE + px;
            let g = visible[i];
            img.put_pixel(x, y, Rgb([g, g, g]));
            img.put_pixel(side + 4 + x, y, inferno(f64::from(thermal[i] - tmin) / span));
            let s = (patch[(py / (IMAGE / GRID)) * GRID + px / (IMAGE / GRID)] - pmin) / prange;
            let h = inferno(s);
            let mix = |a: u8, b: u8| (0.45 * f64::from(a) + 0.55 * f64::from(b)) as u8;
            img.put_pixel(2 * (side + 4) + x, y, Rgb([mix(g, h[0]), mix(g, h[1]), mix(g, h[2])]));
        }
    }
    img.save(path).with_context(|| format!("cannot write {}", path.display()))
}
