//! `tmf track-eval`: the pipelines frame by frame and through the tracking filter
//! (`tmf_nostd::track`) on simulated sequences, with the rangefinder pointed in closed loop.
//!
//! Each sequence (`tmf_sim::sequence`) is rendered once; every pipeline then flies it twice:
//!
//! - **frame by frame**: the beam of frame `k+1` is steered onto the centroid the pipeline estimated
//!   at frame `k` (one frame of actuator lag, the actuator's jitter on top), and the frame's
//!   estimate is the output;
//! - **tracked**: the beam of frame `k+1` is steered onto the centroid the filter predicts for
//!   frame `k+1`; the pipeline's estimate and the range go into the filter, whose estimate is the
//!   output (the frame's own estimate while the filter has no state).
//!
//! The rangefinder returns differ between the two runs (the beams differ), so the fusion pipeline
//! runs twice per frame; the visual baseline ignores the range and runs once. The open-loop lock
//! rate is the fixed boresight beam's (with its jitter): what the sensor sees unsteered.

use crate::engines::PipelineEngine;
use crate::eval::{median, rotation_error_modulo_symmetry};
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;
use tmf_nostd::pipeline::{PipelineEstimate, SensorFrame};
use tmf_nostd::pipeline_geometry::CENTROID_BODY_M;
use tmf_nostd::pnp::BODY_Z_SYMMETRY;
use tmf_nostd::track::{log_map, Health, PoseMeasurement, TrackConfig, TrackEstimate, TrackInput, Tracker, Verdict};
use tmf_sim::{Case, CaseSel, Config, Lrf, SequenceConfig, Simulator};

/// What `tmf track-eval` runs.
#[derive(Clone, Debug)]
pub struct TrackOptions {
    /// Sequence seed.
    pub seed: u64,
    /// Number of sequences.
    pub sequences: u64,
    /// The sequences' parameters (frames, rate, trajectories).
    pub sequence: SequenceConfig,
    /// The filter's constants.
    pub config: TrackConfig,
}

/// One frame's score of one method.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct FrameScore {
    t_err: f64,
    rot: f64,
    rot_sym: f64,
    /// The beam of this frame hit the target.
    lock: bool,
    /// The rangefinder returned a range this frame.
    range: bool,
    /// Frame by frame: the translation error along and across the line of sight (m), the true
    /// distance (m), and whether the crop was sized by the range (the filter's noise model).
    along: f64,
    across: f64,
    distance: f64,
    range_sized: bool,
    /// Tracked runs: the filter had a state (Tracking or Coasting).
    healthy: bool,
    /// Tracked runs, healthy frames: the full-state NEES (against the truth's symmetric variant
    /// nearest the filter's attitude) and its position block's.
    nees: Option<(f64, f64)>,
    /// Tracked runs: what the filter did.
    lost: bool,
    switched: bool,
    pose_gated: bool,
    range_gated: bool,
}

/// One sequence flown by one pipeline.
#[derive(Clone, Debug, Default)]
struct Flight {
    frame_by_frame: Vec<FrameScore>,
    tracked: Vec<FrameScore>,
}

/// One sequence: what it was, and every pipeline's flights.
#[derive(Clone, Debug)]
struct SequenceRun {
    approach: bool,
    eclipse: Vec<bool>,
    open_lock: Vec<bool>,
    flights: Vec<Flight>,
}

/// Errors of one method over a set of frames.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct MethodSummary {
    /// Frames scored.
    pub frames: usize,
    /// Mean translation error (m).
    pub t_err_m: f64,
    /// Median translation error (m).
    pub t_err_median_m: f64,
    /// Mean rotation error (deg).
    pub rot_err_deg: f64,
    /// Median rotation error (deg).
    pub rot_err_median_deg: f64,
    /// Mean rotation error modulo the body's near-symmetries (deg).
    pub rot_err_sym_deg: f64,
    /// Median of the same (deg).
    pub rot_err_sym_median_deg: f64,
    /// Mean translation error on the frames without a range (m).
    pub t_err_null_m: f64,
    /// Median of the same (m).
    pub t_err_null_median_m: f64,
    /// Frames without a range.
    pub null_frames: usize,
    /// Share of frames whose (steered) beam hit the target.
    pub lock_rate: f64,
    /// Tracked: share of frames with a filter state.
    pub healthy_rate: Option<f64>,
    /// Tracked: stretches of ≥ 10 healthy frames whose position NEES exceeds the chi-square(3)
    /// 99.99 % point (21.1): the filter confident and wrong.
    pub divergences: Option<usize>,
    /// Tracked: times the filter discarded its state (its health flag).
    pub losses: Option<usize>,
    /// Tracked: mean full-state NEES over healthy frames (12 if consistent).
    pub nees_mean: Option<f64>,
    /// Tracked: median of the same (11.3 for chi-square(12)).
    pub nees_median: Option<f64>,
    /// Tracked: mean position-block NEES (3 if consistent).
    pub nees_position_mean: Option<f64>,
    /// Tracked: turns to another symmetry hypothesis.
    pub symmetry_switches: Option<usize>,
    /// Tracked: share of pose measurements the gate rejected.
    pub pose_gated_rate: Option<f64>,
    /// Tracked: share of ranges the gate rejected.
    pub range_gated_rate: Option<f64>,
}

fn summarise(scores: &[FrameScore], tracked: bool) -> MethodSummary {
    let n = scores.len();
    let mean = |v: &[f64]| if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
    let col = |f: &dyn Fn(&FrameScore) -> f64| scores.iter().map(f).collect::<Vec<_>>();
    let (t, rot, sym) = (col(&|s| s.t_err), col(&|s| s.rot), col(&|s| s.rot_sym));
    let null: Vec<f64> = scores.iter().filter(|s| !s.range).map(|s| s.t_err).collect();
    let share = |f: &dyn Fn(&FrameScore) -> bool| scores.iter().filter(|s| f(s)).count() as f64 / n.max(1) as f64;
    let mut m = MethodSummary {
        frames: n,
        t_err_m: mean(&t),
        t_err_median_m: median(t.clone()),
        rot_err_deg: mean(&rot),
        rot_err_median_deg: median(rot.clone()),
        rot_err_sym_deg: mean(&sym),
        rot_err_sym_median_deg: median(sym.clone()),
        t_err_null_m: mean(&null),
        t_err_null_median_m: if null.is_empty() { f64::NAN } else { median(null.clone()) },
        null_frames: null.len(),
        lock_rate: share(&|s| s.lock),
        ..MethodSummary::default()
    };
    if tracked {
        let nees: Vec<(f64, f64)> = scores.iter().filter_map(|s| s.nees).collect();
        m.healthy_rate = Some(share(&|s| s.healthy));
        m.losses = Some(scores.iter().filter(|s| s.lost).count());
        m.symmetry_switches = Some(scores.iter().filter(|s| s.switched).count());
        m.nees_mean = Some(mean(&nees.iter().map(|x| x.0).collect::<Vec<_>>()));
        m.nees_median = Some(if nees.is_empty() { f64::NAN } else { median(nees.iter().map(|x| x.0).collect()) });
        m.nees_position_mean = Some(mean(&nees.iter().map(|x| x.1).collect::<Vec<_>>()));
        m.pose_gated_rate = Some(share(&|s| s.pose_gated));
        m.range_gated_rate = Some(share(&|s| s.range_gated));
    }
    m
}

/// Divergence stretches in one tracked flight (see [`MethodSummary::divergences`]).
fn divergences(scores: &[FrameScore]) -> usize {
    let (mut count, mut run) = (0, 0);
    for s in scores {
        let bad = s.nees.is_some_and(|(_, p)| p > 21.1);
        run = if bad { run + 1 } else { 0 };
        count += usize::from(run == 10);
    }
    count
}

/// The frame-by-frame errors as the filter's noise model reads them (robust: medians over the
/// frames, scaled to Gaussian σ), what `TrackConfig::DEFAULT` is set from.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct NoiseCalibration {
    /// Per-axis attitude σ (rad) from the median rotation error modulo the symmetry (the median of
    /// a 3-D isotropic Gaussian's norm is 1.5382 σ).
    pub attitude_sigma_rad: f64,
    /// Lateral σ per metre of distance, from the median error across the line of sight (1.1774 σ).
    pub lateral_sigma_per_m: f64,
    /// Depth σ (m) of range-sized crops, from the median |error along the line of sight| (0.6745 σ).
    pub depth_sigma_ranged_m: f64,
    /// Depth σ per metre of distance without a range.
    pub depth_sigma_null_per_m: f64,
    /// Frames of each kind (range-sized, not).
    pub frames_ranged: usize,
    /// Frames without a range-sized crop.
    pub frames_null: usize,
}

fn calibrate(scores: &[FrameScore]) -> NoiseCalibration {
    let med = |v: Vec<f64>| if v.is_empty() { f64::NAN } else { median(v) };
    let (ranged, null): (Vec<&FrameScore>, Vec<&FrameScore>) = scores.iter().partition(|s| s.range_sized);
    NoiseCalibration {
        attitude_sigma_rad: med(scores.iter().map(|s| s.rot_sym.to_radians()).collect()) / 1.5382,
        lateral_sigma_per_m: med(scores.iter().map(|s| s.across / s.distance).collect()) / 1.1774,
        depth_sigma_ranged_m: med(ranged.iter().map(|s| s.along).collect()) / 0.6745,
        depth_sigma_null_per_m: med(null.iter().map(|s| s.along / s.distance).collect()) / 0.6745,
        frames_ranged: ranged.len(),
        frames_null: null.len(),
    }
}

/// Frame-by-frame and tracked summaries of one pipeline.
#[derive(Clone, Debug, Serialize)]
pub struct PipelineSummary {
    /// The pipeline's pose network blob.
    pub weights: String,
    /// Frame by frame, the beam steered by the previous frame's estimate.
    pub frame_by_frame: MethodSummary,
    /// Through the filter, the beam steered by its prediction.
    pub tracked: MethodSummary,
    /// Tracked over frame-by-frame mean translation error on the frames without a range.
    pub tracked_over_frame_by_frame_t_err_null: f64,
    /// The frame-by-frame errors as noise constants of the filter.
    pub noise: NoiseCalibration,
}

/// Everything `track.json` holds.
#[derive(Clone, Debug, Serialize)]
pub struct TrackResults {
    /// Sequence seed.
    pub seed: u64,
    /// Sequences flown.
    pub sequences: u64,
    /// Their parameters.
    pub sequence: SequenceConfig,
    /// The filter's constants.
    pub filter: TrackConfig,
    /// Sequences that approach (the others hold).
    pub approaches: usize,
    /// Frames in eclipse (case B lighting).
    pub eclipse_frames: usize,
    /// Share of frames whose fixed boresight beam hit the target (no steering).
    pub lock_rate_open_loop: f64,
    /// Per pipeline (`fusion_pipeline_f32`, `baseline_pipeline_f32`); the int8 pipeline is not
    /// built yet.
    pub pipelines: std::collections::BTreeMap<String, PipelineSummary>,
    /// Per pipeline, per sequence: frame-by-frame and tracked summaries.
    pub per_sequence: std::collections::BTreeMap<String, Vec<[MethodSummary; 2]>>,
}

/// Set filter constants from `name=value` pairs (the [`TrackConfig`] field names); the result is
/// checked.
pub fn override_config(config: &mut TrackConfig, sets: &[String]) -> anyhow::Result<()> {
    for kv in sets {
        let (k, v) = kv.split_once('=').with_context(|| format!("--set {kv}: expected NAME=VALUE"))?;
        let x: f32 = v.trim().parse().with_context(|| format!("--set {kv}: {v:?} is not a number"))?;
        let slot = match k.trim() {
            "angular_accel_psd" => &mut config.angular_accel_psd,
            "accel_psd" => &mut config.accel_psd,
            "attitude_sigma_rad" => &mut config.attitude_sigma_rad,
            "lateral_sigma_per_m" => &mut config.lateral_sigma_per_m,
            "lateral_sigma_floor_m" => &mut config.lateral_sigma_floor_m,
            "depth_sigma_ranged_m" => &mut config.depth_sigma_ranged_m,
            "depth_sigma_null_per_m" => &mut config.depth_sigma_null_per_m,
            "range_sigma_m" => &mut config.range_sigma_m,
            "correlation_frames" => &mut config.correlation_frames,
            "rms_reference_px" => &mut config.rms_reference_px,
            "pose_gate" => &mut config.pose_gate,
            "range_gate" => &mut config.range_gate,
            "tie_break_weight" => &mut config.tie_break_weight,
            "symmetry_switch_nats" => &mut config.symmetry_switch_nats,
            "symmetry_forget" => &mut config.symmetry_forget,
            "init_rate_sigma_rad_s" => &mut config.init_rate_sigma_rad_s,
            "init_velocity_sigma_m_s" => &mut config.init_velocity_sigma_m_s,
            "max_gap_s" => &mut config.max_gap_s,
            "max_position_sigma_m" => &mut config.max_position_sigma_m,
            "max_rejections" => {
                config.max_rejections = v.trim().parse().with_context(|| format!("--set {kv}: not a count"))?;
                continue;
            }
            other => anyhow::bail!("--set {kv}: no filter constant {other:?}"),
        };
        *slot = x;
    }
    config.check().map_err(|e| anyhow::anyhow!("filter constants: {e}"))
}

/// Truth of one frame, as the filter's state: attitude, rate, body origin, its velocity.
struct Truth {
    q: UnitQuaternion<f64>,
    omega: Vector3<f64>,
    t: Vector3<f64>,
    v: Vector3<f64>,
}

fn score_pose(truth: &Truth, t: &Vector3<f32>, q: &UnitQuaternion<f32>) -> (f64, f64, f64) {
    let q = q.cast::<f64>();
    ((t.cast::<f64>() - truth.t).norm(), truth.q.angle_to(&q).to_degrees(), rotation_error_modulo_symmetry(&q, &truth.q).to_degrees())
}

/// Full-state and position NEES of a healthy filter against the truth's symmetric variant nearest
/// its attitude (the body origin and the rate do not depend on the variant).
fn nees(tr: &Tracker, e: &TrackEstimate, truth: &Truth) -> Option<(f64, f64)> {
    let q_hat = e.rotation.cast::<f64>();
    let variant = BODY_Z_SYMMETRY
        .iter()
        .map(|s| truth.q * UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(s[0], s[1], s[2], s[3])).cast::<f64>())
        .min_by(|a, b| a.angle_to(&q_hat).total_cmp(&b.angle_to(&q_hat)))?;
    let dth = log_map(&(variant * q_hat.inverse()).cast::<f32>()).cast::<f64>();
    let x = nalgebra::SVector::<f64, 12>::from_iterator(
        dth.iter().copied().chain((truth.omega - e.angular_rate_rad_s.cast::<f64>()).iter().copied()).chain((truth.t - e.translation_m.cast::<f64>()).iter().copied()).chain((truth.v - e.velocity_m_s.cast::<f64>()).iter().copied()),
    );
    let p = tr.covariance().cast::<f64>();
    let full = x.dot(&(p.try_inverse()? * x));
    let pp = p.fixed_view::<3, 3>(6, 6).into_owned();
    let xp = x.fixed_rows::<3>(6).into_owned();
    Some((full, xp.dot(&(pp.try_inverse()? * xp))))
}

fn range_of(l: &Lrf) -> Option<f32> {
    l.r_true.and(Some(l.range_m)).filter(|r| r.is_finite())
}

/// Fly one sequence with every pipeline.
fn fly(sim: &Simulator, opt: &TrackOptions, pipelines: &[PipelineEngine], index: u64, bar: &ProgressBar) -> anyhow::Result<SequenceRun> {
    let sc = &opt.sequence;
    let seq = sim.sequence(sc, opt.seed, index);
    let c_b = Vector3::from(CENTROID_BODY_M).cast::<f64>();
    struct Pilot {
        ff_command: Vector3<f64>,
        tr_fallback: Vector3<f64>,
        tracker: Tracker,
    }
    let mut pilots = pipelines
        .iter()
        .map(|_| Ok(Pilot { ff_command: Vector3::z(), tr_fallback: Vector3::z(), tracker: Tracker::new(opt.config)? }))
        .collect::<Result<Vec<_>, tmf_nostd::Error>>()
        .map_err(|e| anyhow::anyhow!("filter: {e}"))?;
    let mut run = SequenceRun { approach: seq.range_m.0 != seq.range_m.1, eclipse: Vec::new(), open_lock: Vec::new(), flights: vec![Flight::default(); pipelines.len()] };
    for k in 0..sc.frames {
        let sf = sim.sequence_frame(sc, opt.seed, &seq, k);
        let f = &sf.frame;
        let truth = Truth { q: f.pose.0, omega: sf.time.omega_c, t: f.pose.1, v: sf.time.velocity_c - sf.time.omega_c.cross(&(f.pose.0 * c_b)) };
        run.eclipse.push(f.labels.case == Case::B);
        run.open_lock.push(f.labels.range_valid);
        let visible = f.visible.as_slice().try_into().context("sequence visible frame size")?;
        let thermal = f.thermal.as_slice().try_into().context("sequence thermal frame size")?;
        let timestamp_us = (sf.time.time_s * 1e6).round() as u64;
        for ((p, pilot), flight) in pipelines.iter().zip(pilots.iter_mut()).zip(run.flights.iter_mut()) {
            let infer = |range_m: Option<f32>| -> PipelineEstimate { p.estimate(&SensorFrame { visible, thermal, range_m }) };
            // Frame by frame.
            let lrf_ff = sim.sequence_lrf(sc, opt.seed, &seq, k, &pilot.ff_command);
            let est_ff = infer(range_of(&lrf_ff));
            let (t, rot, rot_sym) = score_pose(&truth, &est_ff.pose.translation_m, &est_ff.pose.rotation);
            let [along, across] = crate::eval::split_along_line_of_sight(&(est_ff.pose.translation_m.cast::<f64>() - truth.t), &truth.t.normalize());
            flight.frame_by_frame.push(FrameScore {
                t_err: t,
                rot,
                rot_sym,
                lock: lrf_ff.r_true.is_some(),
                range: range_of(&lrf_ff).is_some(),
                along,
                across,
                distance: truth.t.norm(),
                range_sized: est_ff.range_sized,
                ..FrameScore::default()
            });
            if est_ff.pose.flags.valid() {
                pilot.ff_command = est_ff.pose.centroid_m.cast();
            }
            // Tracked.
            let command = pilot.tracker.predicted_centroid(timestamp_us).map_or(pilot.tr_fallback, |c| c.cast());
            let lrf_tr = sim.sequence_lrf(sc, opt.seed, &seq, k, &command);
            let range_tr = range_of(&lrf_tr);
            let est_tr = if p.modalities().fused() && range_tr.map(f32::to_bits) != range_of(&lrf_ff).map(f32::to_bits) { infer(range_tr) } else { est_ff };
            let e = pilot.tracker.step(&TrackInput { timestamp_us, pose: PoseMeasurement::from_pipeline(&est_tr), range_m: range_tr }).map_err(|e| anyhow::anyhow!("filter step: {e}"))?;
            let healthy = matches!(e.health, Health::Tracking | Health::Coasting);
            let (t, rot, rot_sym) = if healthy { score_pose(&truth, &e.translation_m, &e.rotation) } else { score_pose(&truth, &est_tr.pose.translation_m, &est_tr.pose.rotation) };
            flight.tracked.push(FrameScore {
                t_err: t,
                rot,
                rot_sym,
                lock: lrf_tr.r_true.is_some(),
                range: range_tr.is_some(),
                healthy,
                nees: if healthy { nees(&pilot.tracker, &e, &truth) } else { None },
                lost: e.health == Health::Lost,
                switched: e.symmetry_switched,
                pose_gated: matches!(e.pose, Verdict::Gated(_)),
                range_gated: matches!(e.range, Verdict::Gated(_)),
                ..FrameScore::default()
            });
            if est_tr.pose.flags.valid() {
                pilot.tr_fallback = est_tr.pose.centroid_m.cast();
            }
        }
        bar.inc(1);
    }
    Ok(run)
}

/// Fly every sequence (in parallel) with every pipeline and summarise.
pub fn evaluate(pipelines: &[PipelineEngine], opt: &TrackOptions) -> anyhow::Result<(TrackResults, Vec<SequenceRunView>)> {
    if pipelines.is_empty() {
        anyhow::bail!("no pipelines: the weights directory holds no crop pose networks");
    }
    let sim = Simulator::new(Config::new(CaseSel::A));
    let bar = ProgressBar::new(opt.sequences * opt.sequence.frames);
    bar.set_style(ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} frames ({per_sec}, eta {eta})")?.progress_chars("=> "));
    bar.set_message("track-eval");
    let runs: Vec<SequenceRun> = (0..opt.sequences).into_par_iter().map(|i| fly(&sim, opt, pipelines, i, &bar)).collect::<anyhow::Result<_>>()?;
    bar.finish_and_clear();
    let mut summaries = std::collections::BTreeMap::new();
    let mut per_sequence = std::collections::BTreeMap::new();
    for (j, p) in pipelines.iter().enumerate() {
        let name = format!("{}_pipeline_{}", p.model, p.precision);
        let all = |tracked: bool| -> Vec<FrameScore> { runs.iter().flat_map(|r| if tracked { r.flights[j].tracked.clone() } else { r.flights[j].frame_by_frame.clone() }).collect() };
        let (ff, mut tr) = (summarise(&all(false), false), summarise(&all(true), true));
        tr.divergences = Some(runs.iter().map(|r| divergences(&r.flights[j].tracked)).sum());
        summaries.insert(
            name.clone(),
            PipelineSummary {
                weights: p.pose_path.display().to_string(),
                frame_by_frame: ff,
                tracked: tr,
                tracked_over_frame_by_frame_t_err_null: tr.t_err_null_m / ff.t_err_null_m,
                noise: calibrate(&all(false)),
            },
        );
        per_sequence.insert(
            name,
            runs.iter()
                .map(|r| {
                    let mut t = summarise(&r.flights[j].tracked, true);
                    t.divergences = Some(divergences(&r.flights[j].tracked));
                    [summarise(&r.flights[j].frame_by_frame, false), t]
                })
                .collect(),
        );
    }
    let frames = (opt.sequences * opt.sequence.frames) as f64;
    let results = TrackResults {
        seed: opt.seed,
        sequences: opt.sequences,
        sequence: opt.sequence.clone(),
        filter: opt.config,
        approaches: runs.iter().filter(|r| r.approach).count(),
        eclipse_frames: runs.iter().map(|r| r.eclipse.iter().filter(|&&e| e).count()).sum(),
        lock_rate_open_loop: runs.iter().map(|r| r.open_lock.iter().filter(|&&l| l).count()).sum::<usize>() as f64 / frames,
        pipelines: summaries,
        per_sequence,
    };
    let views = runs
        .into_iter()
        .map(|r| SequenceRunView {
            eclipse: r.eclipse,
            series: r
                .flights
                .iter()
                .zip(pipelines)
                .map(|(f, p)| {
                    let trace = |v: &[FrameScore]| v.iter().map(|s| TracePoint { t_err: s.t_err, rot_sym: s.rot_sym, range: s.range }).collect();
                    PipelineTrace { model: p.model.to_string(), frame_by_frame: trace(&f.frame_by_frame), tracked: trace(&f.tracked) }
                })
                .collect(),
        })
        .collect();
    Ok((results, views))
}

/// What the timeline plot needs of one sequence: eclipse frames, and per pipeline its traces.
#[derive(Clone, Debug)]
pub struct SequenceRunView {
    /// Frames in eclipse.
    pub eclipse: Vec<bool>,
    /// One per pipeline.
    pub series: Vec<PipelineTrace>,
}

/// One pipeline's errors per frame in one sequence.
#[derive(Clone, Debug)]
pub struct PipelineTrace {
    /// `fusion` or `baseline`.
    pub model: String,
    /// Frame by frame.
    pub frame_by_frame: Vec<TracePoint>,
    /// Tracked.
    pub tracked: Vec<TracePoint>,
}

/// One frame's errors.
#[derive(Clone, Copy, Debug)]
pub struct TracePoint {
    /// Translation error (m).
    pub t_err: f64,
    /// Rotation error modulo the symmetry (deg).
    pub rot_sym: f64,
    /// The rangefinder returned a range.
    pub range: bool,
}

/// Write `track.json` and `track.png` (errors against time of the first sequence that crosses
/// the terminator, else the first) into `out`.
pub fn write(results: &TrackResults, views: &[SequenceRunView], rate_hz: f64, out: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    std::fs::write(out.join("track.json"), serde_json::to_string_pretty(results)? + "\n").context("cannot write track.json")?;
    let pick = views.iter().position(|v| v.eclipse.iter().any(|&e| e) && v.eclipse.iter().any(|&e| !e)).unwrap_or(0);
    if let Some(v) = views.get(pick) {
        let fusion = v.series.iter().find(|s| s.model == "fusion").or(v.series.first());
        if let Some(PipelineTrace { model, frame_by_frame: ff, tracked: tr }) = fusion {
            let t = |s: &[TracePoint], i: usize| s.iter().enumerate().map(|(k, x)| (k as f64 / rate_hz, if i == 0 { x.t_err } else { x.rot_sym })).collect::<Vec<_>>();
            let dropouts: Vec<bool> = ff.iter().map(|x| !x.range).collect();
            crate::plot::timeline(
                &out.join("track.png"),
                &format!("Sequence {pick}: {model} pipeline, frame by frame and tracked (grey: eclipse, red: no LRF return frame by frame)"),
                &[("translation error (m)", vec![("frame by frame".to_string(), t(ff, 0)), ("tracked".to_string(), t(tr, 0))]), ("rotation error mod symmetry (°)", vec![("frame by frame".to_string(), t(ff, 1)), ("tracked".to_string(), t(tr, 1))])],
                &[(v.eclipse.clone(), plotters::style::RGBColor(200, 200, 200)), (dropouts, plotters::style::RGBColor(255, 190, 190))],
                rate_hz,
            )?;
        }
    }
    Ok(())
}

/// The Markdown table of `results`.
pub fn table(results: &TrackResults) -> String {
    let mut s = String::from("| pipeline | method | t_err mean / median (m) | t_err null mean / median (m) | null frames | φ mean / median (°) | φ mod sym mean / median (°) | lock rate | NEES mean | divergences | losses |\n|---|---|---|---|---:|---|---|---:|---:|---:|---:|\n");
    for (name, p) in &results.pipelines {
        for (method, m) in [("frame by frame", &p.frame_by_frame), ("tracked", &p.tracked)] {
            let opt = |v: Option<f64>| v.map_or("—".into(), |x| format!("{x:.1}"));
            let cnt = |v: Option<usize>| v.map_or("—".into(), |x| x.to_string());
            s.push_str(&format!(
                "| {name} | {method} | {:.3} / {:.3} | {:.3} / {:.3} | {} | {:.1} / {:.1} | {:.1} / {:.1} | {:.1} % | {} | {} | {} |\n",
                m.t_err_m,
                m.t_err_median_m,
                m.t_err_null_m,
                m.t_err_null_median_m,
                m.null_frames,
                m.rot_err_deg,
                m.rot_err_median_deg,
                m.rot_err_sym_deg,
                m.rot_err_sym_median_deg,
                100.0 * m.lock_rate,
                opt(m.nees_mean),
                cnt(m.divergences),
                cnt(m.losses)
            ));
        }
    }
    s.push_str(&format!("\nOpen-loop lock rate (the boresight beam, unsteered): {:.1} %. {} sequences × {} frames at {} Hz ({} approaches, {} eclipse frames), seed {}.\n", 100.0 * results.lock_rate_open_loop, results.sequences, results.sequence.frames, results.sequence.rate_hz, results.approaches, results.eclipse_frames, results.seed));
    s
}
