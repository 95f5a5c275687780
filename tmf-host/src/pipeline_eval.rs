//! `tmf pipeline-eval`: one locator + crop pose network pair of any blobs, run by the flight crate
//! on 512×512 simulator sensor frames of each lighting case (the scenarios of `tmf eval`'s set:
//! same seed, same frame indices) and scored as `tmf eval` scores its pipelines, with the locator's
//! own estimate on the same frames beside it. For comparing candidate networks before they ship.

use crate::aligned::AlignedBytes;
use crate::eval::{median, score, score_pipeline, summarise, Record, Summary};
use anyhow::anyhow;
use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::Serialize;
use tmf_nostd::views::Views;
use tmf_nostd::pipeline::{Pipeline, PipelineState, SensorFrame};
use tmf_sim::{CaseSel, Config, Simulator};

/// The scores of one case.
#[derive(Clone, Debug, Serialize)]
pub struct CaseReport {
    /// Lighting case.
    pub case: String,
    /// The pipeline's pose, with the crop placement (as `tmf eval`'s pipeline entries).
    pub pipeline: Summary,
    /// Median rotation error of the pipeline modulo the body's z-symmetries (deg).
    pub rot_err_sym_median_deg: f64,
    /// Share of frames whose crop centre is within a tenth of the side of the true centroid's image.
    pub locator_centre_within_0_10: f64,
    /// The locator's own estimate on the binned frames.
    pub locator: Summary,
}

fn frame_records(sim: &Simulator, pipeline: &Pipeline<'_>, state: &mut PipelineState, seed: u64, i: u64) -> anyhow::Result<[Record; 2]> {
    let f = sim.sensor_frame(seed, i);
    let frame = SensorFrame {
        visible: f.visible.as_slice().try_into().map_err(|_| anyhow!("sensor visible size"))?,
        thermal: f.thermal.as_slice().try_into().map_err(|_| anyhow!("sensor thermal size"))?,
        range_m: f.labels.range_valid.then_some(f.labels.range_m),
    };
    let e = pipeline.infer(state, &frame);
    Ok([score_pipeline(sim, &f, &e), score(sim, &f, &e.locator)])
}

/// Run the pipeline of `locator` and `pose`, its pose network on `views` of each crop, on `frames`
/// sensor frames of each case.
pub fn pipeline_eval(locator: &AlignedBytes, pose: &AlignedBytes, seed: u64, frames: usize, views: Views) -> anyhow::Result<Vec<CaseReport>> {
    let pipeline = Pipeline::new_checked(locator.as_bytes(), pose.as_bytes()).map_err(|e| anyhow!("{e}"))?.with_views(views);
    let bar = ProgressBar::new(3 * frames as u64);
    let mut out = Vec::new();
    for (name, sel) in [("A", CaseSel::A), ("B", CaseSel::B), ("C", CaseSel::C)] {
        let sim = Simulator::new(Config::new(sel));
        let recs: Vec<[Record; 2]> = (0..frames as u64)
            .into_par_iter()
            .map_init(
                || Box::new(PipelineState::new()),
                |state, i| {
                    let r = frame_records(&sim, &pipeline, state, seed, i);
                    bar.inc(1);
                    r
                },
            )
            .collect::<anyhow::Result<_>>()?;
        let placements = recs.iter().filter_map(|[p, _]| p.placement);
        out.push(CaseReport {
            case: name.into(),
            pipeline: summarise(recs.iter().map(|[p, _]| p)),
            rot_err_sym_median_deg: median(recs.iter().map(|[p, _]| p.rot_err_sym_deg).collect()),
            locator_centre_within_0_10: placements.filter(|p| p.centre_err <= 0.10).count() as f64 / recs.len().max(1) as f64,
            locator: summarise(recs.iter().map(|[_, l]| l)),
        });
    }
    bar.finish_and_clear();
    Ok(out)
}
