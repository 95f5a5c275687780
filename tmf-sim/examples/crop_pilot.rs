//! Crop-window data for the training pilot (`training/pilot_crops.py`): each frame's scene rendered in a
//! jittered crop window around the true centroid instead of the full frame (see [`tmf_sim::CropJitter`]:
//! not the flight crop's bytes; the pilot compares formulations, not the crop arithmetic).
//!
//! `cargo run -p tmf-sim --release --example crop_pilot -- --out DIR --frames N --seed S [--case a]`
//!
//! Writes the usual shards (`shard-KKKKK.safetensors`, 128×128 crops in place of frames) and beside each a
//! `crop-KKKKK.safetensors` with `crop` `[N, 3]` f32: window centre column, centre row and side in pixels
//! of the 512×512 sensor frame.

use anyhow::Context;
use clap::Parser;
use rayon::prelude::*;
use safetensors::{tensor::TensorView, Dtype};
use tmf_sim::shard::encode_shard;
use tmf_sim::{CaseSel, Config, Simulator};

#[derive(Parser)]
#[command(
    name = "crop_pilot",
    about = "Render jittered crop windows (training pilot data)"
)]
struct Cli {
    /// Output directory (created if missing).
    #[arg(long)]
    out: std::path::PathBuf,
    /// Frames.
    #[arg(long)]
    frames: u64,
    /// Dataset seed.
    #[arg(long)]
    seed: u64,
    /// Lighting case(s).
    #[arg(long, value_enum, default_value = "mixed")]
    case: CaseSel,
    #[command(flatten)]
    jitter: tmf_sim::cli::CropJitterArgs,
    /// Frames per shard file.
    #[arg(long, default_value_t = 2000)]
    frames_per_shard: u64,
    /// Write full 128×128 frames instead (the pilot's full-frame control), with the window
    /// `(256, 256, 512)`: the whole sensor frame.
    #[arg(long)]
    full_frame: bool,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    anyhow::ensure!(
        cli.frames > 0 && cli.frames_per_shard > 0,
        "--frames and --frames-per-shard must be positive"
    );
    std::fs::create_dir_all(&cli.out)
        .with_context(|| format!("cannot create {}", cli.out.display()))?;
    let sim = Simulator::new(Config::new(cli.case));
    let jitter = cli.jitter.jitter();
    let pb = indicatif::ProgressBar::new(cli.frames);
    let mut first = 0;
    while first < cli.frames {
        let last = (first + cli.frames_per_shard).min(cli.frames);
        let (frames, windows): (Vec<_>, Vec<_>) = (first..last)
            .into_par_iter()
            .map(|i| {
                let (f, w) = sim.frame_in(cli.seed, i, (!cli.full_frame).then_some(&jitter));
                let full = tmf_sim::CropWindow {
                    u: 256.0,
                    v: 256.0,
                    side: 512.0,
                };
                pb.inc(1);
                (f, w.unwrap_or(full))
            })
            .unzip();
        let k = first / cli.frames_per_shard;
        std::fs::write(
            cli.out.join(format!("shard-{k:05}.safetensors")),
            encode_shard(&frames)?,
        )?;
        let crop: Vec<u8> = windows
            .iter()
            .flat_map(|w| [w.u as f32, w.v as f32, w.side as f32])
            .flat_map(f32::to_le_bytes)
            .collect();
        let view = TensorView::new(Dtype::F32, vec![windows.len(), 3], &crop)?;
        std::fs::write(
            cli.out.join(format!("crop-{k:05}.safetensors")),
            safetensors::serialize([("crop", &view)], None)?,
        )?;
        first = last;
    }
    pb.finish();
    println!("crop_pilot: {} crops -> {}", cli.frames, cli.out.display());
    Ok(())
}
