//! `tmf pipeline-eval`: locate → crop → estimate (`tmf_nostd::pipeline`), run by the flight crate on
//! 512×512 simulator sensor frames of each lighting case (the scenarios of `tmf eval`'s set: same
//! seed, same frame indices), scored as `tmf eval` scores: translation, rotation (plain and modulo
//! the body's z-symmetries), sensor lock; with the locator's own estimate on the same frames beside
//! it, and how well the locator placed the crop. A development measurement until the pipeline's
//! networks are trained and it replaces the full-frame networks in `tmf eval`.

use crate::aligned::AlignedBytes;
use crate::eval::{score, score_pose, summarise, Record, Summary};
use anyhow::anyhow;
use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::Serialize;
use tmf_nostd::pipeline::{Pipeline, PipelineState, SensorFrame};
use tmf_nostd::pipeline_geometry::SENSOR_FOCAL_PX;
use tmf_sim::{CaseSel, Config, Simulator};

/// One frame's records.
struct FrameRecord {
    pipeline: Record,
    locator: Record,
    /// `|proj(ĉ) − proj(c)|` over the window side.
    centre_err_side: f64,
    /// `side_true / side − 1` with `side_true` the side the true centroid distance calls for.
    scale_err: f64,
    range_sized: bool,
}

/// The scores of one case.
#[derive(Clone, Debug, Serialize)]
pub struct CaseReport {
    /// Lighting case.
    pub case: String,
    /// The pipeline's pose (means, rates; as `tmf eval`).
    pub pipeline: Summary,
    /// Median rotation error of the pipeline (deg).
    pub rot_err_median_deg: f64,
    /// Median rotation error modulo the symmetries (deg).
    pub rot_err_sym_median_deg: f64,
    /// Share of frames with rotation error < 5° and < 10°.
    pub rot_lt5: f64,
    /// See `rot_lt5`.
    pub rot_lt10: f64,
    /// Median translation error (m).
    pub t_err_median_m: f64,
    /// The locator's own estimate on the binned frames.
    pub locator: Summary,
    /// Crop centre error over the side: median and share within 0.10.
    pub locator_centre_err_median: f64,
    /// See `locator_centre_err_median`.
    pub locator_centre_within_0_10: f64,
    /// Median `|side error|` of the crop.
    pub locator_scale_err_median: f64,
    /// Share of crops sized by the LRF range.
    pub range_sized: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn frame_record(sim: &Simulator, pipeline: &Pipeline<'_>, state: &mut PipelineState, seed: u64, i: u64) -> anyhow::Result<FrameRecord> {
    let f = sim.sensor_frame(seed, i);
    let frame = SensorFrame {
        visible: f.visible.as_slice().try_into().map_err(|_| anyhow!("sensor visible size"))?,
        thermal: f.thermal.as_slice().try_into().map_err(|_| anyhow!("sensor thermal size"))?,
        range_m: f.labels.range_valid.then_some(f.labels.range_m),
    };
    let e = pipeline.infer(state, &frame);
    let p = &e.pose;
    let valid = p.flags.translation_valid && p.flags.rotation_valid && p.flags.pointing_valid;
    let c = nalgebra::Vector3::from(f.labels.centroid_c).cast::<f64>();
    let proj = |v: &nalgebra::Vector3<f64>| nalgebra::Vector2::new(v.x / v.z, v.y / v.z) * f64::from(SENSOR_FOCAL_PX);
    let side = f64::from(e.window.side());
    let true_side = f64::from(SENSOR_FOCAL_PX * tmf_nostd::pipeline_geometry::CROP_EXTENT_M) / c.norm();
    Ok(FrameRecord {
        pipeline: score_pose(sim, &f, &p.translation_m, &p.rotation, &p.pointing, valid),
        locator: score(sim, &f, &e.locator),
        centre_err_side: (proj(&e.locator.translation_m.cast()) - proj(&c)).norm() / side,
        scale_err: (true_side / side - 1.0).abs(),
        range_sized: e.range_sized,
    })
}

/// Run the pipeline of `locator` and `pose` on `frames` sensor frames of each case.
pub fn pipeline_eval(locator: &AlignedBytes, pose: &AlignedBytes, seed: u64, frames: usize) -> anyhow::Result<Vec<CaseReport>> {
    let pipeline = Pipeline::new_checked(locator.as_bytes(), pose.as_bytes()).map_err(|e| anyhow!("{e}"))?;
    let bar = ProgressBar::new(3 * frames as u64);
    let mut out = Vec::new();
    for (name, sel) in [("A", CaseSel::A), ("B", CaseSel::B), ("C", CaseSel::C)] {
        let sim = Simulator::new(Config::new(sel));
        let recs: Vec<FrameRecord> = (0..frames as u64)
            .into_par_iter()
            .map_init(
                || Box::new(PipelineState::new()),
                |state, i| {
                    let r = frame_record(&sim, &pipeline, state, seed, i);
                    bar.inc(1);
                    r
                },
            )
            .collect::<anyhow::Result<_>>()?;
        let n = recs.len().max(1) as f64;
        let share = |f: &dyn Fn(&FrameRecord) -> bool| recs.iter().filter(|r| f(r)).count() as f64 / n;
        out.push(CaseReport {
            case: name.into(),
            pipeline: summarise(recs.iter().map(|r| &r.pipeline)),
            rot_err_median_deg: median(recs.iter().map(|r| r.pipeline.rot_err_deg).collect()),
            rot_err_sym_median_deg: median(recs.iter().map(|r| r.pipeline.rot_err_sym_deg).collect()),
            rot_lt5: share(&|r| r.pipeline.rot_err_deg < 5.0),
            rot_lt10: share(&|r| r.pipeline.rot_err_deg < 10.0),
            t_err_median_m: median(recs.iter().map(|r| r.pipeline.t_err_m).collect()),
            locator: summarise(recs.iter().map(|r| &r.locator)),
            locator_centre_err_median: median(recs.iter().map(|r| r.centre_err_side).collect()),
            locator_centre_within_0_10: share(&|r| r.centre_err_side <= 0.10),
            locator_scale_err_median: median(recs.iter().map(|r| r.scale_err).collect()),
            range_sized: share(&|r| r.range_sized),
        });
    }
    bar.finish_and_clear();
    Ok(out)
}
