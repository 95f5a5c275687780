//! `tmf crop-shards`: training crops for the crop pose networks cut by the flight crate's crop
//! from simulator sensor frames, so that the networks train on the bytes the pipeline feeds them.
//!
//! Each frame `i` of `seed` is rendered as the 512×512 sensor frame (`Simulator::sensor_frame`),
//! its jittered window is the one `tmf-sim`'s `crop_pilot` example renders the same frame in
//! (`Simulator::jittered_window`: true centroid, side `f · extent / |c|`, uniform centre and side
//! jitter), rounded to the crate's integer window (`CropWindow::from_centre`), and both images are
//! cut by `tmf_nostd::crop::crop`. The output has `crop_pilot`'s layout, so `pilot_crops.py` reads
//! either: `shard-KKKKK.safetensors` (the 128×128 crops with the frame's labels) and beside each
//! `crop-KKKKK.safetensors` with `crop` `[N, 3]` f32, the integer window's centre column, centre
//! row and side in sensor pixels (the window the bytes were cut at, not the unrounded one).
//!
//! Rendering a sensor frame costs ~16× a 128×128 window (measured 42 against 688 frames per second
//! on 2 cores), which is the price of the flight crop's bytes.

use anyhow::Context;
use indicatif::ProgressBar;
use rayon::prelude::*;
use safetensors::{tensor::TensorView, Dtype};
use std::path::Path;
use tmf_nostd::crop::{crop, CropWindow};
use tmf_sim::{CropJitter, Simulator};

/// One frame's crop: the simulator frame with its images replaced by the 128×128 crops, and the
/// integer window they were cut at.
pub fn crop_frame(sim: &Simulator, seed: u64, index: u64, jitter: &CropJitter) -> anyhow::Result<(tmf_sim::Frame, CropWindow)> {
    let mut f = sim.sensor_frame(seed, index);
    let w = sim.jittered_window(seed, index, jitter);
    let window = CropWindow::from_centre(w.u as f32, w.v as f32, w.side as f32);
    let mut visible = Box::new([0u8; tmf_nostd::PIXELS]);
    let mut thermal = Box::new([0u16; tmf_nostd::PIXELS]);
    let sv: &[u8; tmf_nostd::crop::SENSOR_PIXELS] = f.visible.as_slice().try_into().context("sensor frame size")?;
    let st: &[u16; tmf_nostd::crop::SENSOR_PIXELS] = f.thermal.as_slice().try_into().context("sensor frame size")?;
    crop(sv, &window, &mut visible);
    crop(st, &window, &mut thermal);
    f.visible = visible.to_vec();
    f.thermal = thermal.to_vec();
    f.mask.clear();
    Ok((f, window))
}

/// The `crop` tensor's row of a window: centre column, centre row, side (sensor pixels).
pub fn window_row(w: &CropWindow) -> [f32; 3] {
    let half = w.side() as f32 / 2.0;
    [w.x0() as f32 + half, w.y0() as f32 + half, w.side() as f32]
}

/// Write `frames` crops of `seed` to `out` in shards of `per_shard`; returns the number written.
pub fn write(sim: &Simulator, seed: u64, frames: u64, per_shard: u64, jitter: &CropJitter, out: &Path, bar: &ProgressBar) -> anyhow::Result<u64> {
    anyhow::ensure!(frames > 0 && per_shard > 0, "--frames and --frames-per-shard must be positive");
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut first = 0;
    while first < frames {
        let last = (first + per_shard).min(frames);
        let done: Vec<(tmf_sim::Frame, CropWindow)> = (first..last)
            .into_par_iter()
            .map(|i| {
                let r = crop_frame(sim, seed, i, jitter);
                bar.inc(1);
                r
            })
            .collect::<anyhow::Result<_>>()?;
        let (shard, windows): (Vec<_>, Vec<_>) = done.into_iter().unzip();
        let k = first / per_shard;
        std::fs::write(out.join(format!("shard-{k:05}.safetensors")), tmf_sim::shard::encode_shard(&shard)?)?;
        let rows: Vec<u8> = windows.iter().flat_map(window_row).flat_map(f32::to_le_bytes).collect();
        let view = TensorView::new(Dtype::F32, vec![windows.len(), 3], &rows)?;
        std::fs::write(out.join(format!("crop-{k:05}.safetensors")), safetensors::serialize([("crop", &view)], None)?)?;
        first = last;
    }
    Ok(frames)
}
