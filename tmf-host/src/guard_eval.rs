//! `tmf guard-eval`: what the modality-contention guard (`tmf_nostd::guard`) buys and costs.
//!
//! Two paired scenario sets from the same seed and frame indices, so the images and poses are
//! identical and only the LRF return differs:
//! - **clean**: no outliers (`outlier_prob = 0`): the guard's false-rejection rate and its
//!   effect on ordinary frames;
//! - **injected**: every return is a short outlier (`outlier_prob = 1`, range × U(0.3, 0.95),
//!   the simulator's multipath/debris model): translation error with and without the guard.
//!
//! Only frames with an LRF return count (a null return gives the guard nothing to decide).

use crate::engines::Engine;
use crate::eval::{run, score};
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;
use tmf_nostd::guard::RangeGuard;
use tmf_nostd::Frame;
use tmf_sim::{CaseSel, Config, Simulator};

/// Outlier-severity bins: measured range as a fraction of the true range.
pub const SEVERITY_BINS: [(f32, f32); 4] = [(0.3, 0.5), (0.5, 0.7), (0.7, 0.85), (0.85, 0.95 + 1e-3)];

/// One frame of one set.
#[derive(Clone, Copy, Debug)]
struct Pair {
    t_plain: f64,
    t_guarded: f64,
    rot_plain: f64,
    rot_guarded: f64,
    contended: bool,
    /// Measured / true range along the beam.
    frac: f32,
    /// (LRF − |t̂_image|) / |t̂_image|: the statistic the guard thresholds (short side).
    rel_residual: f64,
}

/// Means over one set (or one severity bin).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct SetSummary {
    /// Frames with an LRF return.
    pub frames: usize,
    /// Mean translation error without the guard (m).
    pub t_err_plain_m: f64,
    /// Mean translation error with the guard (m).
    pub t_err_guarded_m: f64,
    /// Mean rotation error without / with the guard (deg).
    pub rot_err_plain_deg: f64,
    /// Mean rotation error with the guard (deg).
    pub rot_err_guarded_deg: f64,
    /// Fraction of frames whose range the guard dropped.
    pub contended_rate: f64,
}

fn summarise<'a>(pairs: impl IntoIterator<Item = &'a Pair>) -> SetSummary {
    let mut s = SetSummary::default();
    for p in pairs {
        s.frames += 1;
        s.t_err_plain_m += p.t_plain;
        s.t_err_guarded_m += p.t_guarded;
        s.rot_err_plain_deg += p.rot_plain;
        s.rot_err_guarded_deg += p.rot_guarded;
        s.contended_rate += f64::from(u8::from(p.contended));
    }
    let n = s.frames.max(1) as f64;
    s.t_err_plain_m /= n;
    s.t_err_guarded_m /= n;
    s.rot_err_plain_deg /= n;
    s.rot_err_guarded_deg /= n;
    s.contended_rate /= n;
    s
}

/// `guard.json`.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// Blob evaluated.
    pub weights: String,
    /// Scenario seed and frames drawn per set.
    pub seed: u64,
    /// Frames drawn per set (before keeping those with a return).
    pub frames_drawn: usize,
    /// Guard tolerances.
    pub tolerance_m: f32,
    /// Guard relative tolerance.
    pub tolerance_frac: f32,
    /// Clean set: `contended_rate` is the false-rejection rate.
    pub clean: SetSummary,
    /// Injected set: `contended_rate` is the detection rate.
    pub injected: SetSummary,
    /// Injected set by severity bin `[lo, hi)` of measured / true range.
    pub injected_by_severity: Vec<(f32, f32, SetSummary)>,
    /// Clean set: quantiles (0.5, 1, 2, 5, 50 %) of `(r − |t̂_image|) / |t̂_image|` (negative: the
    /// LRF reads shorter than the images suggest; the guard's tolerance sits below these).
    pub clean_rel_residual_quantiles: [f64; 5],
}

fn evaluate(engine: &Engine, sim: &Simulator, seed: u64, frames: usize, guard: &RangeGuard, bar: &ProgressBar) -> Vec<Pair> {
    (0..frames as u64)
        .into_par_iter()
        .filter_map(|i| {
            let f = sim.frame(seed, i);
            bar.inc(1);
            if !f.labels.range_valid {
                return None;
            }
            let plain = run(engine, &f).ok()?;
            let visible = f.visible.as_slice().try_into().ok()?;
            let thermal = f.thermal.as_slice().try_into().ok()?;
            let guarded = engine.estimate_guarded(&Frame { visible, thermal, range_m: Some(f.labels.range_m) }, guard);
            let image = engine.estimate(&Frame { visible, thermal, range_m: None });
            let rho = f64::from(image.translation_m.norm());
            let (a, b) = (score(sim, &f, &plain), score(sim, &f, &guarded));
            Some(Pair {
                t_plain: a.t_err_m,
                t_guarded: b.t_err_m,
                rot_plain: a.rot_err_deg,
                rot_guarded: b.rot_err_deg,
                contended: guarded.flags.range_contended,
                frac: f.labels.range_m / f.labels.range_true_m,
                rel_residual: (f64::from(f.labels.range_m) - rho) / rho.max(1e-6),
            })
        })
        .collect()
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Run both sets and write `out/guard.json`, `out/guard.md` and `out/guard.png`.
pub fn guard_eval(engine: &Engine, guard: &RangeGuard, seed: u64, frames: usize, out: &Path) -> anyhow::Result<Report> {
    anyhow::ensure!(engine.modalities().fused(), "{}: the guard needs the fusion model", engine.path.display());
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let bar = ProgressBar::new(2 * frames as u64);
    bar.set_style(ProgressStyle::with_template("guard-eval {bar:40} {pos}/{len} frames {elapsed}").unwrap_or_else(|_| ProgressStyle::default_bar()));
    let mut cfg = Config::new(CaseSel::Mixed);
    cfg.outlier_prob = 0.0;
    let mut sim = Simulator::new(cfg);
    let clean = evaluate(engine, &sim, seed, frames, guard, &bar);
    sim.config.outlier_prob = 1.0;
    let injected = evaluate(engine, &sim, seed, frames, guard, &bar);
    bar.finish_and_clear();
    let mut rel: Vec<f64> = clean.iter().map(|p| p.rel_residual).collect();
    rel.sort_by(f64::total_cmp);
    let report = Report {
        weights: engine.path.display().to_string(),
        seed,
        frames_drawn: frames,
        tolerance_m: guard.tolerance_m(),
        tolerance_frac: guard.tolerance_frac(),
        clean: summarise(&clean),
        injected: summarise(&injected),
        injected_by_severity: SEVERITY_BINS.iter().map(|&(lo, hi)| (lo, hi, summarise(injected.iter().filter(|p| p.frac >= lo && p.frac < hi)))).collect(),
        clean_rel_residual_quantiles: [0.005, 0.01, 0.02, 0.05, 0.5].map(|q| quantile(&rel, q)),
    };
    std::fs::write(out.join("guard.json"), serde_json::to_string_pretty(&report)? + "\n")?;
    std::fs::write(out.join("guard.md"), markdown(&report))?;
    let mid = |lo: f32, hi: f32| f64::from(lo + hi) / 2.0;
    let series = vec![
        ("no guard".to_string(), report.injected_by_severity.iter().map(|(lo, hi, s)| (mid(*lo, *hi), s.t_err_plain_m)).collect()),
        ("guard".to_string(), report.injected_by_severity.iter().map(|(lo, hi, s)| (mid(*lo, *hi), s.t_err_guarded_m)).collect()),
        ("clean, no guard".to_string(), vec![(0.4, report.clean.t_err_plain_m), (0.9, report.clean.t_err_plain_m)]),
    ];
    crate::plot::lines(&out.join("guard.png"), "Short LRF outliers: translation error", "measured / true range", "mean t_err (m)", &series)?;
    Ok(report)
}

/// The report as a markdown table.
pub fn markdown(r: &Report) -> String {
    let mut s = format!(
        "Guard: the range is dropped when it is shorter than the image-only range by more than {} m + {:.0} % of it. Seed {}, {} frames drawn per set (frames with an LRF return count).\n\n\
         | set | frames | t_err no guard (m) | t_err guard (m) | φ no guard (°) | φ guard (°) | range dropped |\n|---|---|---|---|---|---|---|\n",
        r.tolerance_m, 100.0 * r.tolerance_frac, r.seed, r.frames_drawn
    );
    let row = |name: &str, x: &SetSummary| {
        format!(
            "| {name} | {} | {:.3} | {:.3} | {:.1} | {:.1} | {:.1} % |\n",
            x.frames, x.t_err_plain_m, x.t_err_guarded_m, x.rot_err_plain_deg, x.rot_err_guarded_deg, 100.0 * x.contended_rate
        )
    };
    s += &row("clean (dropped = false rejection)", &r.clean);
    s += &row("injected short outliers (dropped = detection)", &r.injected);
    for (lo, hi, x) in &r.injected_by_severity {
        s += &row(&format!("injected, r/r_true in [{lo:.2}, {:.2})", hi.min(0.95)), x);
    }
    let q = r.clean_rel_residual_quantiles;
    s += &format!(
        "\nClean frames, (r − |t̂_image|) / |t̂_image| quantiles: 0.5 % {:.3}, 1 % {:.3}, 2 % {:.3}, 5 % {:.3}, median {:.3}.\n",
        q[0], q[1], q[2], q[3], q[4]
    );
    s
}
