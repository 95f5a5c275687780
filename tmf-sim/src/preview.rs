//! PNG contact sheets: one row per frame with visible | TIR | label overlay (keypoints, centroid, the
//! pipeline's crop window for the true centroid, LRF).

use crate::camera::IMG;
use crate::frame::{Frame, Simulator};
use image::{Rgb, RgbImage};
use nalgebra::Vector3;
use std::path::Path;

/// Object-space side of the pipeline's crop window (m), drawn in the overlay.
const CROP_EXTENT_M: f64 = 1.8;

/// Display scale of each panel.
const SCALE: u32 = 2;
const PANEL: u32 = IMG as u32 * SCALE;
const GAP: u32 = 4;

/// Body edges (corner pairs) for the wireframe.
const EDGES: [(usize, usize); 12] = [
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 0),
    (4, 5),
    (5, 6),
    (6, 7),
    (7, 4),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
];

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>, x0: u32) {
    if (0..PANEL as i64).contains(&x) && y >= 0 && y < img.height() as i64 {
        img.put_pixel(x0 + x as u32, y as u32, c);
    }
}

fn line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), c: Rgb<u8>, x0: u32, y0: u32) {
    let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()) * SCALE as f64)
        .ceil()
        .max(1.0) as usize;
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let x = (a.0 + (b.0 - a.0) * t) * SCALE as f64;
        let y = (a.1 + (b.1 - a.1) * t) * SCALE as f64;
        put(img, x.floor() as i64, y0 as i64 + y.floor() as i64, c, x0);
    }
}

fn dot(img: &mut RgbImage, p: (f64, f64), r: i64, c: Rgb<u8>, x0: u32, y0: u32) {
    let (cx, cy) = ((p.0 * SCALE as f64) as i64, (p.1 * SCALE as f64) as i64);
    for dy in -r..=r {
        for dx in -r..=r {
            put(img, cx + dx, y0 as i64 + cy + dy, c, x0);
        }
    }
}

fn ring(img: &mut RgbImage, p: (f64, f64), r: f64, c: Rgb<u8>, x0: u32, y0: u32) {
    for k in 0..64 {
        let a = std::f64::consts::TAU * k as f64 / 64.0;
        let x = (p.0 * SCALE as f64 + r * a.cos()) as i64;
        let y = (p.1 * SCALE as f64 + r * a.sin()) as i64;
        put(img, x, y0 as i64 + y, c, x0);
    }
}

/// False-colour ("iron") map of t ∈ [0,1].
fn iron(t: f64) -> Rgb<u8> {
    let stops = [
        (0.0, [0, 0, 0]),
        (0.3, [80, 0, 140]),
        (0.55, [200, 30, 60]),
        (0.8, [250, 160, 0]),
        (1.0, [255, 255, 220]),
    ];
    let t = t.clamp(0.0, 1.0);
    for w in stops.windows(2) {
        let ((a, ca), (b, cb)) = (w[0], w[1]);
        if t <= b {
            let f = (t - a) / (b - a);
            let m = |i: usize| (ca[i] as f64 + (cb[i] as f64 - ca[i] as f64) * f) as u8;
            return Rgb([m(0), m(1), m(2)]);
        }
    }
    Rgb([255, 255, 220])
}

/// Render a contact sheet of `frames` (one row each) to `path`.
pub fn contact_sheet(sim: &Simulator, frames: &[Frame], path: &Path) -> anyhow::Result<()> {
    let w = 3 * PANEL + 2 * GAP;
    let h = frames.len() as u32 * (PANEL + GAP);
    let mut img = RgbImage::from_pixel(w, h.max(1), Rgb([40, 40, 40]));
    for (r, f) in frames.iter().enumerate() {
        let y0 = r as u32 * (PANEL + GAP);
        // TIR stretch: 0.5 % and 99.5 % quantiles of the frame.
        let mut s: Vec<u16> = f.thermal.clone();
        s.sort_unstable();
        let lo = s[s.len() / 200] as f64;
        let hi = (s[s.len() - 1 - s.len() / 200] as f64).max(lo + 1.0);
        for y in 0..PANEL {
            for x in 0..PANEL {
                let i = (y / SCALE) as usize * IMG + (x / SCALE) as usize;
                let v = f.visible[i];
                img.put_pixel(x, y0 + y, Rgb([v, v, v]));
                img.put_pixel(
                    PANEL + GAP + x,
                    y0 + y,
                    iron((f.thermal[i] as f64 - lo) / (hi - lo)),
                );
                let o = (v as f64 * 0.6) as u8;
                img.put_pixel(2 * (PANEL + GAP) + x, y0 + y, Rgb([o, o, o]));
            }
        }
        let x0 = 2 * (PANEL + GAP);
        let (q, t) = f.pose;
        let kp: Vec<Option<(f64, f64)>> = sim
            .tango
            .keypoints_body()
            .iter()
            .map(|p| sim.camera.project(&(q * p + t)).map(|v| (v.x, v.y)))
            .collect();
        for (a, b) in EDGES {
            if let (Some(pa), Some(pb)) = (kp[a], kp[b]) {
                line(&mut img, pa, pb, Rgb([230, 200, 40]), x0, y0);
            }
        }
        for ap in sim.tango.appendages() {
            if let (Some(pa), Some(pb)) = (
                sim.camera.project(&(q * ap.a + t)),
                sim.camera.project(&(q * ap.b + t)),
            ) {
                line(
                    &mut img,
                    (pa.x, pa.y),
                    (pb.x, pb.y),
                    Rgb([255, 130, 30]),
                    x0,
                    y0,
                );
            }
        }
        for p in kp.iter().flatten() {
            dot(&mut img, *p, 2, Rgb([255, 40, 40]), x0, y0);
        }
        let c: Vector3<f64> = q * sim.tango.centroid_body() + t;
        if let Some(p) = sim.camera.project(&c) {
            let p = (p.x, p.y);
            // The pipeline's crop window for the true centroid and distance (`CROP_EXTENT_M` of
            // object space across), in this panel's 128×128 pixels.
            let h = 0.5 * sim.camera.f * CROP_EXTENT_M / c.norm();
            let corners = [(p.0 - h, p.1 - h), (p.0 + h, p.1 - h), (p.0 + h, p.1 + h), (p.0 - h, p.1 + h)];
            for k in 0..4 {
                line(&mut img, corners[k], corners[(k + 1) % 4], Rgb([235, 235, 235]), x0, y0);
            }
            line(
                &mut img,
                (p.0 - 4.0, p.1),
                (p.0 + 4.0, p.1),
                Rgb([40, 255, 40]),
                x0,
                y0,
            );
            line(
                &mut img,
                (p.0, p.1 - 4.0),
                (p.0, p.1 + 4.0),
                Rgb([40, 255, 40]),
                x0,
                y0,
            );
        }
        if let Some(b) = sim.camera.project(&f.beam_c) {
            let b = (b.x, b.y);
            if f.labels.range_valid {
                let col = if f.labels.outlier {
                    Rgb([255, 0, 255])
                } else {
                    Rgb([0, 230, 255])
                };
                ring(&mut img, b, 6.0, col, x0, y0);
                dot(&mut img, b, 1, col, x0, y0);
            } else {
                line(
                    &mut img,
                    (b.0 - 4.0, b.1 - 4.0),
                    (b.0 + 4.0, b.1 + 4.0),
                    Rgb([255, 0, 0]),
                    x0,
                    y0,
                );
                line(
                    &mut img,
                    (b.0 - 4.0, b.1 + 4.0),
                    (b.0 + 4.0, b.1 - 4.0),
                    Rgb([255, 0, 0]),
                    x0,
                    y0,
                );
            }
        }
    }
    img.save(path)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))
}
