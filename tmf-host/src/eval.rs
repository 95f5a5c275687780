//! `tmf eval`: Table I, the illumination-cycle figure and sensor-lock rates (docs/architecture.md),
//! computed by running the flight crate on a seeded simulator scenario set.
//!
//! The scenario set is generated on the fly by `tmf-sim` from `(seed, frame index)`, so it is
//! identical on every machine: `frames` frames of each case A, B, C, and
//! `cycle_frames` frames at each of [`CYCLE_ANGLES`] illumination-cycle angles. Each scenario is
//! rendered twice: at the full-frame networks' 128×128, and as the 512×512 sensor frame the
//! locate → crop → estimate pipelines read (same pose, lighting and LRF geometry).

use crate::engines::{Engine, PipelineEngine};
use crate::plot;
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{json, Map, Value};
use std::path::Path;
use tmf_nostd::pipeline::{PipelineEstimate, SensorFrame};
use tmf_nostd::pipeline_geometry::{CROP_EXTENT_M, SENSOR_FOCAL_PX};
use tmf_nostd::{Estimate, Frame};
use tmf_sim::{CaseSel, Config, Simulator};

/// Default scenario seed (documented in the README).
pub const DEFAULT_SEED: u64 = 20_261_212;
/// Default frames per case.
pub const DEFAULT_FRAMES: usize = 200;
/// Illumination-cycle angles of Fig. 3 (degrees).
pub const CYCLE_ANGLES: [f64; 10] = [0.0, 20.0, 40.0, 60.0, 80.0, 100.0, 120.0, 140.0, 160.0, 180.0];
/// The two sets of the translation breakdown by rangefinder return: `(lrf_return, name)`.
pub const LRF_RETURNS: [(bool, &str); 2] = [(true, "range"), (false, "null")];
/// Range bins (m) of the per-range breakdown.
pub const RANGE_BINS: [(f32, f32); 3] = [(3.0, 8.0), (8.0, 13.0), (13.0, 20.0 + 1e-3)];
/// The paper's Table I: (case, baseline t, baseline φ, fusion t, fusion φ).
pub const PAPER: [(&str, f64, f64, f64, f64); 3] =
    [("A", 0.14, 1.52, 0.09, 0.88), ("B", 1.21, 12.4, 0.24, 5.35), ("C", 2.85, 4.1, 0.87, 1.72)];

/// Errors of one estimate on one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Record {
    /// `|t̂ − t|`, metres.
    pub t_err_m: f64,
    /// `|(t̂ − t) · u|` with `u` the line of sight to the true centroid: the depth part, metres.
    pub t_err_along_m: f64,
    /// `|(t̂ − t) − ((t̂ − t) · u) u|`: the part across the line of sight, metres.
    pub t_err_across_m: f64,
    /// `2 acos |⟨q̂, q⟩|`, degrees.
    pub rot_err_deg: f64,
    /// The same, against the nearest of the poses the body's near-symmetries make look alike
    /// ([`BODY_Z_SYMMETRY`]), degrees: what the attitude output knows short of the tie-break.
    pub rot_err_sym_deg: f64,
    /// `|t̂ − t| / |t| + φ_err (rad)`.
    pub esa: f64,
    /// The beam corrected by Δq̂ hits the target.
    pub lock: bool,
    /// The uncorrected beam hits the target.
    pub lock_uncorrected: bool,
    /// The estimate was flagged valid.
    pub valid: bool,
    /// True distance to the target centroid, metres (for range bins).
    pub range_m: f32,
    /// The frame's rangefinder returned a range (not a null return); the split of the
    /// translation table, whatever the model does with it.
    pub lrf_return: bool,
    /// Where a pipeline's locator put the crop (`None` for a full-frame network).
    pub placement: Option<Placement>,
}

/// How well a pipeline's locator placed the crop window on one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    /// `|proj(ĉ) − proj(c)| / side`: the window centre's error in crop units (0.1 = a tenth of the side).
    pub centre_err: f64,
    /// `|s / s* − 1|`, with `s*` the side the true centroid distance calls for.
    pub scale_err: f64,
    /// The side was set by the LRF range (admitted by the contention guard), not the locator's depth.
    pub range_sized: bool,
}

/// `t̂ − t` split into its parts along and across the unit line of sight `u`: `[along, across]`
/// (absolute values, metres), with `along² + across² = |t̂ − t|²`.
pub fn split_along_line_of_sight(err: &Vector3<f64>, u: &Vector3<f64>) -> [f64; 2] {
    let along = err.dot(u);
    [along.abs(), (err - along * u).norm()]
}

/// Turns of the body about its z axis (degrees) that leave Tango's box nearly unchanged: the
/// solar-cell top is 0.74 × 0.77 m, and only the antennas and the bottom's narrower y extent
/// (a few pixels at most ranges) tell the four apart. `training/train.py` uses the same set
/// (`BODY_Z_SYMMETRY`); `training/README.md` measures what it does to the training.
pub const BODY_Z_SYMMETRY: [f64; 4] = [0.0, 90.0, 180.0, 270.0];

/// `φ_err` of `q_hat` against the nearest of `q ∘ s` over [`BODY_Z_SYMMETRY`], radians.
pub fn rotation_error_modulo_symmetry(q_hat: &UnitQuaternion<f64>, q: &UnitQuaternion<f64>) -> f64 {
    BODY_Z_SYMMETRY
        .iter()
        .map(|deg| q_hat.angle_to(&(q * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), deg.to_radians()))))
        .fold(f64::INFINITY, f64::min)
}

/// Score one estimate against a simulator frame.
pub fn score(sim: &Simulator, f: &tmf_sim::Frame, e: &Estimate) -> Record {
    score_pose(sim, f, &e.translation_m, &e.rotation, &e.pointing, e.flags.valid())
}

/// [`score`] of a pose given by its parts (translation, rotation, pointing correction, validity).
pub fn score_pose(
    sim: &Simulator,
    f: &tmf_sim::Frame,
    translation_m: &Vector3<f32>,
    rotation: &UnitQuaternion<f32>,
    pointing: &UnitQuaternion<f32>,
    valid: bool,
) -> Record {
    let l = &f.labels;
    let t = Vector3::new(l.t[0] as f64, l.t[1] as f64, l.t[2] as f64);
    let t_hat = translation_m.cast::<f64>();
    let q = nalgebra::Quaternion::new(l.q[0] as f64, l.q[1] as f64, l.q[2] as f64, l.q[3] as f64);
    let q_hat = rotation.cast::<f64>();
    let dot = q_hat.coords.dot(&q.coords).abs().min(1.0);
    let rot = 2.0 * dot.acos();
    let rot_sym = rotation_error_modulo_symmetry(&q_hat, &UnitQuaternion::new_normalize(q));
    let dq_hat: UnitQuaternion<f64> = pointing.cast::<f64>();
    let origin = Vector3::zeros();
    let c = Vector3::new(l.centroid_c[0], l.centroid_c[1], l.centroid_c[2]);
    let [along, across] = split_along_line_of_sight(&(t_hat - t), &c.cast::<f64>().normalize());
    Record {
        t_err_m: (t_hat - t).norm(),
        t_err_along_m: along,
        t_err_across_m: across,
        rot_err_deg: rot.to_degrees(),
        rot_err_sym_deg: rot_sym.to_degrees(),
        esa: (t_hat - t).norm() / t.norm() + rot,
        lock: sim.tango.ray_hit(&origin, &(dq_hat * f.beam_c), &f.pose).is_some(),
        lock_uncorrected: sim.tango.ray_hit(&origin, &f.beam_c, &f.pose).is_some(),
        valid,
        range_m: c.norm(),
        lrf_return: l.range_valid,
        placement: None,
    }
}

/// Score a pipeline's estimate against the sensor frame it ran on, with the crop placement.
pub fn score_pipeline(sim: &Simulator, f: &tmf_sim::Frame, e: &PipelineEstimate) -> Record {
    let p = &e.pose;
    let valid = p.flags.translation_valid && p.flags.rotation_valid && p.flags.pointing_valid;
    let c = Vector3::from(f.labels.centroid_c).cast::<f64>();
    let proj = |v: &Vector3<f64>| nalgebra::Vector2::new(v.x / v.z, v.y / v.z) * f64::from(SENSOR_FOCAL_PX);
    let side = f64::from(e.window.side());
    let true_side = f64::from(SENSOR_FOCAL_PX * CROP_EXTENT_M) / c.norm();
    Record {
        placement: Some(Placement {
            centre_err: (proj(&e.locator.translation_m.cast()) - proj(&c)).norm() / side,
            scale_err: (side / true_side - 1.0).abs(),
            range_sized: e.range_sized,
        }),
        ..score_pose(sim, f, &p.translation_m, &p.rotation, &p.pointing, valid)
    }
}

/// Run an engine on a simulator frame.
pub fn run(engine: &Engine, f: &tmf_sim::Frame) -> anyhow::Result<Estimate> {
    let visible = f.visible.as_slice().try_into().context("simulator visible image size")?;
    let thermal = f.thermal.as_slice().try_into().context("simulator thermal image size")?;
    let range_m = f.labels.range_valid.then_some(f.labels.range_m);
    Ok(engine.estimate(&Frame { visible, thermal, range_m }))
}

/// Run a pipeline on a simulator sensor frame ([`Simulator::sensor_frame`]).
pub fn run_pipeline(engine: &PipelineEngine, f: &tmf_sim::Frame) -> anyhow::Result<PipelineEstimate> {
    let visible = f.visible.as_slice().try_into().context("simulator sensor visible image size")?;
    let thermal = f.thermal.as_slice().try_into().context("simulator sensor thermal image size")?;
    let range_m = f.labels.range_valid.then_some(f.labels.range_m);
    Ok(engine.estimate(&SensorFrame { visible, thermal, range_m }))
}

/// Aggregate of a set of records.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Summary {
    /// Mean translation error (m).
    pub t_err_m: f64,
    /// Mean translation error along the line of sight (m; [`Record::t_err_along_m`]).
    pub t_err_along_m: f64,
    /// Mean translation error across the line of sight (m; [`Record::t_err_across_m`]).
    pub t_err_across_m: f64,
    /// Mean rotation error (deg).
    pub rot_err_deg: f64,
    /// Mean rotation error modulo the body's near-symmetries (deg; [`Record::rot_err_sym_deg`]).
    pub rot_err_sym_deg: f64,
    /// Mean ESA score.
    pub esa_score: f64,
    /// Fraction of frames whose corrected beam hits.
    pub lock_rate: f64,
    /// Fraction of frames whose uncorrected beam hits.
    pub lock_rate_uncorrected: f64,
    /// Frames flagged invalid.
    pub invalid: usize,
    /// Frames.
    pub frames: usize,
    /// Median translation error (m).
    pub t_err_median_m: f64,
    /// Median rotation error (deg).
    pub rot_err_median_deg: f64,
    /// Share of frames with a rotation error under 5°.
    pub rot_lt5: f64,
    /// Share of frames with a rotation error under 10°.
    pub rot_lt10: f64,
    /// Pipelines: median crop-centre error of the locator, in crop units ([`Placement::centre_err`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub locator_center_err: Option<f64>,
    /// Pipelines: median `|s / s* − 1|` of the crop side ([`Placement::scale_err`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub locator_scale_err: Option<f64>,
    /// Pipelines: share of frames whose crop the LRF range sized.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub range_sized: Option<f64>,
}

/// The median of `v` (the upper one of an even count; NaN when empty).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Means, medians and rates of `records`.
pub fn summarise<'a>(records: impl IntoIterator<Item = &'a Record>) -> Summary {
    let records: Vec<&Record> = records.into_iter().collect();
    let mut s = Summary::default();
    for r in &records {
        s.t_err_m += r.t_err_m;
        s.t_err_along_m += r.t_err_along_m;
        s.t_err_across_m += r.t_err_across_m;
        s.rot_err_deg += r.rot_err_deg;
        s.rot_err_sym_deg += r.rot_err_sym_deg;
        s.esa_score += r.esa;
        s.lock_rate += f64::from(u8::from(r.lock));
        s.lock_rate_uncorrected += f64::from(u8::from(r.lock_uncorrected));
        s.invalid += usize::from(!r.valid);
        s.frames += 1;
    }
    let n = s.frames.max(1) as f64;
    s.t_err_m /= n;
    s.t_err_along_m /= n;
    s.t_err_across_m /= n;
    s.rot_err_deg /= n;
    s.rot_err_sym_deg /= n;
    s.esa_score /= n;
    s.lock_rate /= n;
    s.lock_rate_uncorrected /= n;
    let pick = |f: fn(&Record) -> f64| records.iter().map(|r| f(r)).collect::<Vec<_>>();
    s.t_err_median_m = median(pick(|r| r.t_err_m));
    s.rot_err_median_deg = median(pick(|r| r.rot_err_deg));
    s.rot_lt5 = pick(|r| f64::from(u8::from(r.rot_err_deg < 5.0))).iter().sum::<f64>() / n;
    s.rot_lt10 = pick(|r| f64::from(u8::from(r.rot_err_deg < 10.0))).iter().sum::<f64>() / n;
    let placements: Vec<Placement> = records.iter().filter_map(|r| r.placement).collect();
    if !placements.is_empty() {
        s.locator_center_err = Some(median(placements.iter().map(|p| p.centre_err).collect()));
        s.locator_scale_err = Some(median(placements.iter().map(|p| p.scale_err).collect()));
        s.range_sized = Some(placements.iter().filter(|p| p.range_sized).count() as f64 / placements.len() as f64);
    }
    s
}

/// What one column of the results is: a full-frame network or a pipeline, of a model and precision.
#[derive(Clone, Debug, PartialEq)]
pub struct Label {
    /// `fusion` or `baseline`.
    pub model: &'static str,
    /// `f32` or `int8`.
    pub precision: &'static str,
    /// Locate → crop → estimate on sensor frames (else the full-frame network on 128×128 frames).
    pub pipeline: bool,
    /// The blobs and their SHA-256: the network's, or the pipeline's crop pose network's.
    pub weights: (String, String),
    /// Views of each crop the pipeline's pose network ran on (1 for a full-frame network).
    pub views: usize,
}

impl Label {
    /// `fusion f32`, `fusion pipeline f32`: the name of a line in the figures.
    pub fn name(&self) -> String {
        if self.pipeline {
            format!("{} pipeline {}", self.model, self.precision)
        } else {
            format!("{} {}", self.model, self.precision)
        }
    }
}

/// What `tmf eval` computes, per engine (index into [`Results::labels`]).
pub struct Results {
    /// The full-frame networks, then the pipelines.
    pub labels: Vec<Label>,
    /// `[case A, B, C][engine]` records.
    pub cases: Vec<(String, Vec<Vec<Record>>)>,
    /// `[angle][engine]` records of the illumination cycle.
    pub cycle: Vec<(f64, Vec<Vec<Record>>)>,
    /// `|c_B|`: how far the body origin (which `t` locates) is from the geometric centroid, m.
    /// An estimate that knows the centroid exactly and nothing of the attitude (all attitudes
    /// equally likely) can do no better than this on average: the body
    /// origin lies on a sphere of that radius about the centroid, whose best guess is its centre.
    pub centroid_offset_m: f64,
}

impl Results {
    /// Summary of engine `k` over cases A–C pooled, the frames `keep` selects.
    pub fn pooled(&self, k: usize, keep: impl Fn(&Record) -> bool) -> Summary {
        summarise(self.cases.iter().flat_map(|(_, pe)| pe[k].iter()).filter(|x| keep(x)))
    }

    /// Summary of engine `k` over cases A–C pooled, frames with true range in `[lo, hi)`.
    pub fn range_bin(&self, k: usize, lo: f32, hi: f32) -> Summary {
        self.pooled(k, |x| x.range_m >= lo && x.range_m < hi)
    }

    /// Summary of engine `k` over cases A–C pooled, frames whose rangefinder returned a range
    /// (`lrf_return`) or gave a null return (`!lrf_return`).
    pub fn by_lrf_return(&self, k: usize, lrf_return: bool) -> Summary {
        self.pooled(k, |x| x.lrf_return == lrf_return)
    }
}

/// Evaluation options.
#[derive(Clone, Debug)]
pub struct Options {
    /// Scenario seed.
    pub seed: u64,
    /// Frames per case.
    pub frames: usize,
    /// Frames per cycle angle.
    pub cycle_frames: usize,
}

impl Options {
    /// `frames` per case and a fifth of that (at least 8) per cycle angle.
    pub fn new(seed: u64, frames: usize) -> Self {
        Options { seed, frames, cycle_frames: (frames / 5).max(8) }
    }
}

fn run_set(sim: &Simulator, engines: &[Engine], pipelines: &[PipelineEngine], seed: u64, n: usize, bar: &ProgressBar) -> anyhow::Result<Vec<Vec<Record>>> {
    let per_frame: Vec<Vec<Record>> = (0..n as u64)
        .into_par_iter()
        .map(|i| {
            let f = sim.frame(seed, i);
            let mut r = engines.iter().map(|e| Ok(score(sim, &f, &run(e, &f)?))).collect::<anyhow::Result<Vec<_>>>()?;
            if !pipelines.is_empty() {
                let sensor = sim.sensor_frame(seed, i);
                for p in pipelines {
                    r.push(score_pipeline(sim, &sensor, &run_pipeline(p, &sensor)?));
                }
            }
            bar.inc(1);
            Ok(r)
        })
        .collect::<anyhow::Result<_>>()?;
    // Transpose to [engine][frame].
    Ok((0..engines.len() + pipelines.len()).map(|k| per_frame.iter().map(|r| r[k]).collect()).collect())
}

/// Generate the scenario set and run every engine and pipeline on it.
pub fn evaluate(engines: &[Engine], pipelines: &[PipelineEngine], opt: &Options) -> anyhow::Result<Results> {
    let total = 3 * opt.frames + CYCLE_ANGLES.len() * opt.cycle_frames;
    let bar = ProgressBar::new(total as u64);
    bar.set_style(ProgressStyle::with_template("{msg:>8} [{bar:40}] {pos}/{len} frames ({per_sec}, eta {eta})")?.progress_chars("=> "));
    let mut sim = Simulator::new(Config::new(CaseSel::A));
    let mut cases = Vec::new();
    for (name, sel) in [("A", CaseSel::A), ("B", CaseSel::B), ("C", CaseSel::C)] {
        bar.set_message(format!("case {name}"));
        sim.config.case = sel;
        cases.push((name.to_string(), run_set(&sim, engines, pipelines, opt.seed, opt.frames, &bar)?));
    }
    sim.config.case = CaseSel::Cycle;
    let mut cycle = Vec::new();
    for angle in CYCLE_ANGLES {
        bar.set_message(format!("{angle:.0}°"));
        sim.config.cycle_fixed_deg = Some(angle);
        cycle.push((angle, run_set(&sim, engines, pipelines, opt.seed, opt.cycle_frames, &bar)?));
    }
    bar.finish_and_clear();
    let labels = engines
        .iter()
        .map(|e| Label { model: e.model, precision: e.precision, pipeline: false, weights: (e.path.display().to_string(), e.sha256.clone()), views: 1 })
        .chain(pipelines.iter().map(|p| Label {
            model: p.model,
            precision: p.precision,
            pipeline: true,
            weights: (p.pose_path.display().to_string(), p.pose_sha256.clone()),
            views: p.views().count(),
        }))
        .collect();
    Ok(Results { labels, cases, cycle, centroid_offset_m: sim.tango.centroid_body().norm() })
}

fn pct(x: f64) -> String {
    format!("{:.1} %", 100.0 * x)
}

/// The indices of `r.labels` that are pipelines (`pipeline`) or full-frame networks.
fn of_kind(r: &Results, pipeline: bool) -> Vec<usize> {
    (0..r.labels.len()).filter(|&k| r.labels[k].pipeline == pipeline).collect()
}

/// The per-case table, the range bins, the LRF split and the paired differences of the engines `ks`.
fn section(s: &mut String, r: &Results, ks: &[usize], pipeline: bool) {
    let placement_head = if pipeline { " crop centre err | crop scale err | LRF-sized |" } else { "" };
    let placement_rule = if pipeline { "---:|---:|---:|" } else { "" };
    s.push_str(&format!(
        "| case | model | precision | t_err mean (m) | t_err median (m) | φ_err mean (°) | φ_err median (°) | φ_err mod sym (°) | φ < 5° | φ < 10° | ESA score | lock rate | lock rate uncorrected |{placement_head} invalid | frames |\n"
    ));
    s.push_str(&format!("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|{placement_rule}---:|---:|\n"));
    for (case, per_engine) in &r.cases {
        for &k in ks {
            let (e, m) = (&r.labels[k], summarise(&per_engine[k]));
            let placement = match (m.locator_center_err, m.locator_scale_err, m.range_sized) {
                (Some(c), Some(sc), Some(rs)) => format!(" {c:.3} | {sc:.3} | {} |", pct(rs)),
                _ => String::new(),
            };
            s.push_str(&format!(
                "| {case} | {} | {} | {:.3} | {:.3} | {:.2} | {:.2} | {:.2} | {} | {} | {:.3} | {} | {} |{placement} {} | {} |\n",
                e.model,
                e.precision,
                m.t_err_m,
                m.t_err_median_m,
                m.rot_err_deg,
                m.rot_err_median_deg,
                m.rot_err_sym_deg,
                pct(m.rot_lt5),
                pct(m.rot_lt10),
                m.esa_score,
                pct(m.lock_rate),
                pct(m.lock_rate_uncorrected),
                m.invalid,
                m.frames
            ));
        }
    }
    if pipeline {
        s.push_str(
            "\nCrop centre err: the window centre's distance from the true centroid's image, over the side (median); crop scale \
             err: |s / s* − 1| of the side against the one the true distance calls for (median); LRF-sized: the share of crops \
             whose side the rangefinder set.\n",
        );
    }
    s.push_str("\n#### Per range bin (true centroid distance), cases A–C pooled\n\n");
    s.push_str("| range (m) | model | precision | t_err (m) | φ_err (°) | φ_err median (°) | φ_err mod sym (°) | frames |\n|---|---|---|---:|---:|---:|---:|---:|\n");
    for (lo, hi) in RANGE_BINS {
        for &k in ks {
            let (e, m) = (&r.labels[k], r.range_bin(k, lo, hi));
            s.push_str(&format!(
                "| {lo:.0}–{:.0} | {} | {} | {:.3} | {:.2} | {:.2} | {:.2} | {} |\n",
                hi.floor(), e.model, e.precision, m.t_err_m, m.rot_err_deg, m.rot_err_median_deg, m.rot_err_sym_deg, m.frames
            ));
        }
    }
    s.push_str("\n#### Translation error by rangefinder return, cases A–C pooled\n\n");
    s.push_str("| LRF | model | precision | t_err (m) | t_err median (m) | along line of sight (m) | across (m) | frames |\n|---|---|---|---:|---:|---:|---:|---:|\n");
    for (lrf_return, name) in LRF_RETURNS {
        for &k in ks {
            let (e, m) = (&r.labels[k], r.by_lrf_return(k, lrf_return));
            s.push_str(&format!(
                "| {name} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {} |\n",
                e.model, e.precision, m.t_err_m, m.t_err_median_m, m.t_err_along_m, m.t_err_across_m, m.frames
            ));
        }
    }
    let diffs = paired_differences(r, pipeline);
    if !diffs.is_empty() {
        s.push_str("\n#### Fusion − baseline on the same frames (mean, 95 % paired-bootstrap interval)\n\n");
        s.push_str("| case | precision | Δ t_err (m) | Δ φ_err (°) | Δ φ_err mod sym (°) |\n|---|---|---|---|---|\n");
        let interval = |v: [f64; 3], digits: usize| format!("{:+.*} [{:+.*}, {:+.*}]", digits, v[0], digits, v[1], digits, v[2]);
        for d in &diffs {
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} |\n",
                d.case, d.precision, interval(d.t_err_m, 3), interval(d.rot_err_deg, 2), interval(d.rot_err_sym_deg, 2)
            ));
        }
        s.push_str("\nAn interval that contains 0 means the case does not separate the two models.\n");
    }
}

/// Views of each crop the pipelines' pose networks ran on (the first pipeline's; one set for all).
fn pipeline_views(r: &Results) -> usize {
    r.labels.iter().find(|l| l.pipeline).map_or(1, |l| l.views)
}

/// `1 view (the crop itself)`, `4 views (its quarter turns, combined)`.
fn views_phrase(n: usize) -> String {
    match n {
        1 => "1 view (the crop itself)".into(),
        2 => "2 views (the crop and its half turn, combined)".into(),
        n => format!("{n} views (its quarter turns, combined)"),
    }
}

/// Table I (markdown): the pipelines (when shipped), then the full-frame networks alone, then the paper's.
pub fn table1(r: &Results, opt: &Options) -> String {
    let mut s = String::new();
    s.push_str(&format!("## Table I — TMF (flight crate), seed {}, {} frames per case\n\n", opt.seed, opt.frames));
    let pipelines = of_kind(r, true);
    if !pipelines.is_empty() {
        s.push_str(&format!(
            "### Locate → crop → estimate on {SENSOR}×{SENSOR} sensor frames ({CROP}×{CROP} crops sized for {CROP_EXTENT_M} m; the pose network on {VIEWS} of each crop)\n\n",
            SENSOR = tmf_nostd::crop::SENSOR,
            CROP = tmf_nostd::IMAGE,
            VIEWS = views_phrase(pipeline_views(r)),
        ));
        section(&mut s, r, &pipelines, true);
        s.push_str(&format!("\n### The full-frame networks alone ({0}×{0} frames; the pipelines' locators)\n\n", tmf_nostd::IMAGE));
    }
    section(&mut s, r, &of_kind(r, false), false);
    s.push_str(
        "\nφ_err mod sym: against the nearest of the four poses that Tango's near-symmetry about its body z axis \
         makes look alike (`eval::BODY_Z_SYMMETRY`). A uniformly random attitude scores 126.5° plain and 93.7° modulo the symmetry.\n",
    );
    s.push_str(&format!(
        "\nAlong and across: the parts of t̂ − t along and across the line of sight to the true centroid (mean absolute value, \
         mean norm). `t` locates the body origin, {:.3} m from the geometric centroid: an estimate that knows the centroid \
         exactly and nothing of the attitude scores that much.\n",
        r.centroid_offset_m
    ));
    s.push_str("\n## Table I — paper (TMF-Net, Blender/MATLAB data)\n\n");
    s.push_str("| case | baseline t_err (m) | baseline φ_err (°) | fusion t_err (m) | fusion φ_err (°) |\n|---|---:|---:|---:|---:|\n");
    for (case, bt, bp, ft, fp) in PAPER {
        s.push_str(&format!("| {case} | {bt} | {bp} | {ft} | {fp} |\n"));
    }
    s.push_str("\nThe paper reports an 89.3 % sensor-lock success rate (fusion).\n");
    s
}

/// Fusion − baseline per case and precision, frame by frame (both models see the same frames).
#[derive(Clone, Debug, Serialize)]
pub struct PairedDifference {
    /// Lighting case.
    pub case: String,
    /// Precision of both engines.
    pub precision: &'static str,
    /// Mean Δ t_err (m) and its 95 % bootstrap interval `[mean, lo, hi]`.
    pub t_err_m: [f64; 3],
    /// Mean Δ φ_err (deg) and its 95 % bootstrap interval `[mean, lo, hi]`.
    pub rot_err_deg: [f64; 3],
    /// The same for φ_err modulo the body's near-symmetries.
    pub rot_err_sym_deg: [f64; 3],
}

/// Bootstrap resamples of [`paired_differences`] (fixed seed: the table is reproducible).
pub const BOOTSTRAP_RESAMPLES: usize = 2000;

/// `[mean, 2.5 %, 97.5 %]` of the mean of `d` under resampling with replacement.
fn bootstrap_mean(d: &[f64], seed: u64) -> [f64; 3] {
    use rand::{RngExt, SeedableRng};
    let n = d.len();
    if n == 0 {
        return [f64::NAN; 3];
    }
    let mean = d.iter().sum::<f64>() / n as f64;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut means: Vec<f64> = (0..BOOTSTRAP_RESAMPLES).map(|_| (0..n).map(|_| d[rng.random_range(0..n)]).sum::<f64>() / n as f64).collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((BOOTSTRAP_RESAMPLES - 1) as f64 * q).round() as usize];
    [mean, at(0.025), at(0.975)]
}

/// Paired differences of the pipelines (`pipeline`) or the full-frame networks, for every precision
/// that has both a fusion and a baseline engine of that kind.
pub fn paired_differences(r: &Results, pipeline: bool) -> Vec<PairedDifference> {
    let mut out = Vec::new();
    for (case, per_engine) in &r.cases {
        for precision in crate::engines::PRECISIONS {
            let find = |m: &str| r.labels.iter().position(|e| e.model == m && e.precision == precision && e.pipeline == pipeline);
            let (Some(f), Some(b)) = (find("fusion"), find("baseline")) else { continue };
            let paired = |err: fn(&Record) -> f64, seed| {
                let d: Vec<f64> = per_engine[f].iter().zip(&per_engine[b]).map(|(x, y)| err(x) - err(y)).collect();
                bootstrap_mean(&d, seed)
            };
            out.push(PairedDifference {
                case: case.clone(),
                precision,
                t_err_m: paired(|r| r.t_err_m, 1),
                rot_err_deg: paired(|r| r.rot_err_deg, 2),
                rot_err_sym_deg: paired(|r| r.rot_err_sym_deg, 3),
            });
        }
    }
    out
}

/// `cases`, `range_bins`, `lrf_return` and `fusion_minus_baseline` of the engines of one kind.
fn kind_json(r: &Results, pipeline: bool) -> Map<String, Value> {
    let ks = of_kind(r, pipeline);
    // `{model: {precision: summary of engine k}}`, the shape of every per-set entry.
    let by_model = |summary: &dyn Fn(usize) -> Summary| {
        let mut models = Map::new();
        for &k in &ks {
            let e = &r.labels[k];
            let entry = models.entry(e.model).or_insert_with(|| json!({}));
            entry[e.precision] = serde_json::to_value(summary(k)).unwrap_or(Value::Null);
        }
        Value::Object(models)
    };
    let cases: Map<String, Value> =
        r.cases.iter().map(|(case, per_engine)| (case.clone(), by_model(&|k| summarise(&per_engine[k])))).collect();
    let bins: Map<String, Value> = RANGE_BINS
        .iter()
        .map(|&(lo, hi)| (format!("{lo:.0}-{:.0}", hi.floor()), by_model(&|k| r.range_bin(k, lo, hi))))
        .collect();
    let lrf: Map<String, Value> = LRF_RETURNS
        .iter()
        .map(|&(lrf_return, name)| (name.to_string(), by_model(&|k| r.by_lrf_return(k, lrf_return))))
        .collect();
    let mut m = Map::new();
    m.insert("cases".into(), Value::Object(cases));
    m.insert("range_bins".into(), Value::Object(bins));
    m.insert("lrf_return".into(), Value::Object(lrf));
    m.insert("fusion_minus_baseline".into(), serde_json::to_value(paired_differences(r, pipeline)).unwrap_or(Value::Null));
    m
}

/// `eval.json`: the full-frame networks' `cases.<case>.<model>.<precision>.{…}`, `range_bins`,
/// `lrf_return` (`range`/`null`) and `fusion_minus_baseline`; `pipeline` (when pipelines ran): the
/// sensor and crop sizes and the same four keys for the pipelines; `centroid_offset_m`, `cycle`
/// (one entry per angle, keyed by [`Label::name`] with `_` for spaces), seed, frames, blob hashes.
pub fn json(r: &Results, opt: &Options) -> Value {
    let cycle: Vec<Value> = r
        .cycle
        .iter()
        .map(|(angle, per_engine)| {
            let mut v = json!({ "angle_deg": angle });
            for (e, recs) in r.labels.iter().zip(per_engine) {
                let m = summarise(recs);
                v[e.name().replace(' ', "_")] = json!({ "t_err_m": m.t_err_m, "rot_err_deg": m.rot_err_deg, "frames": m.frames });
            }
            v
        })
        .collect();
    let weights: Map<String, Value> = r.labels.iter().map(|e| (e.weights.0.clone(), json!(e.weights.1))).collect();
    let mut j = json!({
        "seed": opt.seed,
        "frames_per_case": opt.frames,
        "cycle_frames_per_angle": opt.cycle_frames,
        "centroid_offset_m": r.centroid_offset_m,
        "cycle": cycle,
        "weights_sha256": weights,
        "generator": tmf_sim::GENERATOR_VERSION,
    });
    for (k, v) in kind_json(r, false) {
        j[k] = v;
    }
    if !of_kind(r, true).is_empty() {
        let mut p = kind_json(r, true);
        p.insert("sensor_px".into(), json!(tmf_nostd::crop::SENSOR));
        p.insert("crop_px".into(), json!(tmf_nostd::IMAGE));
        p.insert("crop_extent_m".into(), json!(CROP_EXTENT_M));
        p.insert("views".into(), json!(pipeline_views(r)));
        j["pipeline"] = Value::Object(p);
    }
    j
}

/// Write `table1.md`, `eval.json` and the Fig. 3 PNGs into `out`.
pub fn write(r: &Results, opt: &Options, out: &Path) -> anyhow::Result<String> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let table = table1(r, opt);
    std::fs::write(out.join("table1.md"), &table)?;
    std::fs::write(out.join("eval.json"), serde_json::to_string_pretty(&json(r, opt))? + "\n")?;
    let series = |pick: fn(&Summary) -> f64| -> Vec<(String, Vec<(f64, f64)>)> {
        r.labels
            .iter()
            .enumerate()
            .map(|(k, e)| (e.name(), r.cycle.iter().map(|(a, pe)| (*a, pick(&summarise(&pe[k])))).collect()))
            .collect()
    };
    plot::lines(&out.join("fig3_translation.png"), "Translation error across the illumination cycle", "illumination-cycle angle (°)", "t_err (m)", &series(|m| m.t_err_m))?;
    plot::lines(&out.join("fig3_rotation.png"), "Rotation error across the illumination cycle", "illumination-cycle angle (°)", "φ_err (°)", &series(|m| m.rot_err_deg))?;
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    #[test]
    fn a_quarter_turn_about_the_body_z_axis_is_no_error_modulo_the_symmetry() {
        let q = UnitQuaternion::from_euler_angles(0.3, -1.1, 2.0);
        for (deg, plain) in [(90.0, 90.0), (180.0, 180.0), (270.0, 90.0), (45.0, 45.0)] {
            let q_hat = q * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), f64::to_radians(deg));
            assert!((q_hat.angle_to(&q).to_degrees() - plain).abs() < 1e-9);
            let sym = rotation_error_modulo_symmetry(&q_hat, &q).to_degrees();
            assert!((sym - if deg == 45.0 { 45.0 } else { 0.0 }).abs() < 1e-6, "{deg}: {sym}");
        }
        // A turn about another axis is not a symmetry.
        let q_hat = q * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), f64::to_radians(90.0));
        assert!((rotation_error_modulo_symmetry(&q_hat, &q).to_degrees() - 90.0).abs() < 1e-6);
    }

    #[test]
    fn the_translation_error_splits_along_and_across_the_line_of_sight() {
        let u = Vector3::new(0.3, -0.4, 1.2).normalize();
        let side = u.cross(&Vector3::x()).normalize();
        let [along, across] = split_along_line_of_sight(&(-0.7 * u), &u);
        assert!((along - 0.7).abs() < 1e-12 && across < 1e-12);
        let [along, across] = split_along_line_of_sight(&(0.25 * side), &u);
        assert!(along < 1e-12 && (across - 0.25).abs() < 1e-12);
        let e = 0.6 * u - 0.8 * side;
        let [along, across] = split_along_line_of_sight(&e, &u);
        assert!((along - 0.6).abs() < 1e-12 && (across - 0.8).abs() < 1e-12);
        assert!((along.hypot(across) - e.norm()).abs() < 1e-12);
    }

    /// The reference figures the Table I note quotes: uniformly random attitudes (a normalised
    /// 4-D Gaussian) score 126.5° plain and 93.7° modulo the symmetry.
    #[test]
    fn random_attitudes_score_the_quoted_references() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut gauss = || {
            // Box–Muller.
            let (u, v): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random_range(0.0..1.0));
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        let n = 200_000;
        let (mut plain, mut sym) = (0.0, 0.0);
        let q = UnitQuaternion::identity();
        for _ in 0..n {
            let q_hat = UnitQuaternion::new_normalize(nalgebra::Quaternion::new(gauss(), gauss(), gauss(), gauss()));
            plain += q_hat.angle_to(&q).to_degrees();
            let s = rotation_error_modulo_symmetry(&q_hat, &q).to_degrees();
            assert!(s <= q_hat.angle_to(&q).to_degrees() + 1e-9);
            sym += s;
        }
        let (plain, sym) = (plain / n as f64, sym / n as f64);
        assert!((plain - 126.5).abs() < 0.3 && (sym - 93.7).abs() < 0.3, "{plain} {sym}");
    }
}
