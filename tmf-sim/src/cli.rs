//! The `tmf simulate` front-end: arguments and the driver.

use crate::frame::{CaseSel, Config, Simulator};
use crate::preview::contact_sheet;
use crate::sequence::SequenceConfig;
use crate::shard::{write_job, ImageKind, Plan, Source};
use anyhow::{bail, Context};
use std::path::PathBuf;
use std::time::Instant;

/// A `--shard I/N` job selector.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ShardSpec {
    /// Job index, `0 <= index < count`.
    pub index: u64,
    /// Number of jobs.
    pub count: u64,
}

/// Parse `I/N` with `0 <= I < N`.
pub fn parse_shard(s: &str) -> Result<ShardSpec, String> {
    let (a, b) = s
        .split_once('/')
        .ok_or_else(|| format!("--shard expects I/N (e.g. 0/2), got {s:?}"))?;
    let index: u64 = a
        .trim()
        .parse()
        .map_err(|_| format!("--shard index {a:?} is not a non-negative integer"))?;
    let count: u64 = b
        .trim()
        .parse()
        .map_err(|_| format!("--shard count {b:?} is not a positive integer"))?;
    if count == 0 || index >= count {
        return Err(format!("--shard {s}: need 0 <= I < N"));
    }
    Ok(ShardSpec { index, count })
}

/// The crop windows of training crops: `crop_pilot`'s and `tmf crop-shards`' arguments (the same
/// seed and values give both the same windows).
#[derive(clap::Args, Clone, Debug)]
pub struct CropJitterArgs {
    /// Object-space side of the window (m).
    #[arg(long, default_value_t = 1.8)]
    pub extent_m: f64,
    /// Centre jitter per axis (fraction of the side).
    #[arg(long, default_value_t = 0.10)]
    pub centre_jitter: f64,
    /// Side jitter (fraction).
    #[arg(long, default_value_t = 0.15)]
    pub scale_jitter: f64,
}

impl CropJitterArgs {
    /// As the simulator's jitter.
    pub fn jitter(&self) -> crate::frame::CropJitter {
        crate::frame::CropJitter { extent_m: self.extent_m, centre_frac: self.centre_jitter, scale_frac: self.scale_jitter }
    }
}

/// Arguments of `tmf simulate`.
#[derive(clap::Args, Clone, Debug)]
pub struct SimulateArgs {
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Frames in the whole dataset; with `--sequence`, frames per sequence.
    #[arg(long)]
    pub frames: u64,
    /// Make this many time-ordered sequences of `--frames` frames each (one shard file per
    /// sequence, `--shard` splits by sequence): consistent tumble, lighting and temperatures, a
    /// V-bar hold or approach under Clohessy–Wiltshire drift, eclipse crossings.
    #[arg(long, value_name = "SEQUENCES")]
    pub sequence: Option<u64>,
    /// Frame rate of the sequences (Hz).
    #[arg(long, default_value_t = 1.0, requires = "sequence")]
    pub rate_hz: f64,
    /// Dataset seed.
    #[arg(long)]
    pub seed: u64,
    /// Lighting case(s).
    #[arg(long, value_enum, default_value = "mixed")]
    pub case: CaseSel,
    /// What the images are: 512×512 sensor frames (the pipeline's input), those binned 4×4 by the
    /// flight crate (the pipeline locator's input), or 128×128 renders (the full-frame networks'
    /// training data and the int8 calibration shards).
    #[arg(long, value_enum, default_value = "sensor")]
    pub image: ImageKind,
    /// Generate only job I of N (contiguous runs of shard files).
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<ShardSpec>,
    /// Write contact sheets of the first K frames of this job.
    #[arg(long, default_value_t = 0)]
    pub preview: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Frames per shard file (with `--sequence`, one sequence per file instead).
    #[arg(long, default_value_t = 1000)]
    pub frames_per_shard: u64,
}

/// Rows per contact sheet.
const SHEET_ROWS: usize = 6;

/// Generate the dataset described by `args`, print a progress bar and a summary line.
pub fn run(args: &SimulateArgs) -> anyhow::Result<()> {
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    if args.frames_per_shard == 0 {
        bail!("--frames-per-shard must be at least 1");
    }
    let threads = match args.threads {
        Some(0) => bail!("--threads must be at least 1"),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let spec = args.shard.unwrap_or(ShardSpec { index: 0, count: 1 });
    let seq_config = match args.sequence {
        None => None,
        Some(0) => bail!("--sequence must be at least 1"),
        Some(_) if !(args.rate_hz.is_finite() && args.rate_hz > 0.0) => bail!("--rate-hz must be positive"),
        Some(_) if args.preview > 0 => bail!("--preview draws independent frames; it does not apply to --sequence"),
        Some(_) if args.image == ImageKind::Render => bail!("sequences are rendered at the sensor's resolution: --image sensor or binned"),
        Some(_) => Some(SequenceConfig { frames: args.frames, rate_hz: args.rate_hz, ..SequenceConfig::default() }),
    };
    let plan = match (&seq_config, args.sequence) {
        (Some(sc), Some(n)) => Plan { frames: n * sc.frames, per_file: sc.frames, job: spec.index, jobs: spec.count },
        _ => Plan { frames: args.frames, per_file: args.frames_per_shard, job: spec.index, jobs: spec.count },
    };
    let source = seq_config.as_ref().map_or(Source::Frames, Source::Sequences);
    if plan.job_files().is_empty() {
        bail!(
            "--shard {}/{}: the dataset has only {} shard file(s), so this job would be empty",
            spec.index,
            spec.count,
            plan.n_files()
        );
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("cannot start thread pool")?;
    let t0 = Instant::now();
    let sim = pool.install(|| Simulator::new(Config::new(args.case)));
    let t_pre = t0.elapsed().as_secs_f64();
    let job_frames = plan.job_frames();
    let n = job_frames.end - job_frames.start;
    let pb = indicatif::ProgressBar::new(n);
    pb.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} frames {per_sec} eta {eta}",
        )
        .context("progress template")?,
    );
    let t1 = Instant::now();
    let manifest = pool.install(|| write_job(&sim, args.seed, &plan, args.image, source, &args.out, &|| pb.inc(1)))?;
    pb.finish_and_clear();
    let secs = t1.elapsed().as_secs_f64();
    if args.preview > 0 {
        let k = (args.preview as u64).min(n);
        let idx: Vec<u64> = (job_frames.start..job_frames.start + k).collect();
        for chunk in idx.chunks(SHEET_ROWS) {
            let frames: Vec<_> = pool.install(|| {
                use rayon::prelude::*;
                chunk.par_iter().map(|&i| sim.frame(args.seed, i)).collect()
            });
            let path = args.out.join(format!("preview-{:05}.png", chunk[0]));
            contact_sheet(&sim, &frames, &path)?;
        }
    }
    let side = args.image.side();
    println!(
        "tmf-sim: {} {} frames ({side}×{side}) in {} shard(s) -> {} in {:.2} s ({:.1} frames/s, {} thread(s); precompute {:.2} s)",
        n,
        format!("{:?}", args.image).to_lowercase(),
        manifest.shards.len(),
        args.out.display(),
        secs,
        n as f64 / secs.max(1e-9),
        threads,
        t_pre
    );
    Ok(())
}
