//! `tmf`: the TMF command line.

use anyhow::{anyhow, bail, Context};
use clap::{Args, Parser, Subcommand};
use std::path::{Path, PathBuf};
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::{self, Provenance, Tier1, Tier2};
use tmf_host::report::{modality_name, EstimateJson};
use tmf_nostd::views::Views;
use tmf_nostd::{Frame, Int8Model, Int8RunState, Model, RunState};


/// `println!` that hands a failed write back as an error instead of panicking, so that a closed
/// stdout (`tmf info … | head -1`) ends the command quietly (see `main`).
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($arg)*).map_err(anyhow::Error::from)?
    }};
}

#[derive(Parser)]
#[command(name = "tmf", version, about = "TMF-Net: multi-modal spacecraft pose estimation")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Convert trained safetensors weights into a flight blob.
    Convert(ConvertArgs),
    /// Estimate the pose from one visible PNG, one thermal PNG and an LRF range.
    Infer(InferArgs),
    /// Describe a blob: modalities, parameters, MACs, run-state bytes; with `--pose`, a pipeline.
    Info {
        /// The blob (with `--pose`: the pipeline's locator).
        #[arg(long)]
        weights: PathBuf,
        /// A crop pose network blob: describe the pipeline of the two (both stages and the totals).
        #[arg(long)]
        pose: Option<PathBuf>,
    },
    /// Check the crate against tier-1 (PyTorch) and tier-2 (frozen bits) golden vectors.
    Golden(GoldenArgs),
    /// Measure an int8 blob against the f32 blob of the same weights on frames.
    Int8Eval(Int8EvalArgs),
    /// The main job: Table I, Fig. 3 and sensor-lock rates of the shipped weights on the
    /// seeded simulator scenario set, computed by the flight crate.
    Eval(EvalArgs),
    /// Fig. 2: grey | TIR | attention-rollout saliency, one PNG per case.
    Saliency(SaliencyArgs),
    /// SEU campaign: flip single bits in a RAM copy of a blob and count what the scrubber detects.
    Faults(FaultsArgs),
    /// Modality-contention guard: translation error on injected short LRF outliers with and
    /// without the guard, and its false-rejection rate on clean frames.
    GuardEval(GuardEvalArgs),
    /// Generate a simulated multi-modal Tango dataset (safetensors shards + manifest).
    Simulate(tmf_sim::cli::SimulateArgs),
    /// Score a crop pose network blob on crop windows with known poses (the crop pilot's data).
    CropEval(CropEvalArgs),
    /// Run locate → crop → estimate on 512×512 simulator sensor frames of each case and score it.
    PipelineEval(PipelineEvalArgs),
    /// Training crops for the crop pose networks cut by the flight crate's crop from simulator
    /// sensor frames (`crop_pilot`'s layout and windows, the pipeline's bytes).
    CropShards(CropShardsArgs),
    /// Fly simulated sequences with the pipelines, frame by frame and through the tracking
    /// filter, the rangefinder pointed in closed loop; write track.json and track.png.
    TrackEval(TrackEvalArgs),
}

#[derive(Args)]
struct TrackEvalArgs {
    /// Sequences.
    #[arg(long, default_value_t = 10)]
    sequences: u64,
    /// Frames per sequence.
    #[arg(long, default_value_t = 600)]
    frames: u64,
    /// Frame rate (Hz).
    #[arg(long, default_value_t = 1.0)]
    rate_hz: f64,
    /// Sequence seed.
    #[arg(long, default_value_t = 20261218)]
    seed: u64,
    /// Output directory.
    #[arg(long, default_value = "out/track")]
    out: PathBuf,
    /// Directory of the shipped blobs.
    #[arg(long, default_value = "weights")]
    weights_dir: PathBuf,
    /// Override a filter constant, `NAME=VALUE` (a `TrackConfig` field; repeatable).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    set: Vec<String>,
    /// Views of each crop the pose network runs on, combined: 1 (the crop), 2 (and its half turn)
    /// or 4 (its quarter turns; one network pass each).
    #[arg(long, default_value_t = DEFAULT_VIEWS)]
    views: usize,
}

#[derive(Args)]
struct PipelineEvalArgs {
    /// The locator: a full-frame network blob (f32).
    #[arg(long, default_value = "weights/tmf-net-s.f32.postcard")]
    locator: PathBuf,
    /// The crop pose network blob (f32), of the locator's modality set.
    #[arg(long)]
    pose: PathBuf,
    /// Frames per case.
    #[arg(long, default_value_t = 100)]
    frames: usize,
    /// Scenario seed (default: `tmf eval`'s).
    #[arg(long, default_value_t = tmf_host::eval::DEFAULT_SEED)]
    seed: u64,
    /// Views of each crop the pose network runs on, combined: 1 (the crop), 2 (and its half turn)
    /// or 4 (its quarter turns; one network pass each).
    #[arg(long, default_value_t = DEFAULT_VIEWS)]
    views: usize,
    /// Write the scores as JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct CropShardsArgs {
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Crops.
    #[arg(long)]
    frames: u64,
    /// Dataset seed (the same seed and jitter give `crop_pilot`'s windows).
    #[arg(long)]
    seed: u64,
    /// Lighting case(s).
    #[arg(long, value_enum, default_value = "mixed")]
    case: tmf_sim::CaseSel,
    #[command(flatten)]
    jitter: tmf_sim::cli::CropJitterArgs,
    /// Crops per shard file.
    #[arg(long, default_value_t = 2000)]
    frames_per_shard: u64,
}

#[derive(Args)]
struct CropEvalArgs {
    /// The crop pose network blob (f32).
    #[arg(long)]
    weights: PathBuf,
    /// A directory of `shard-K.safetensors` with their windows in `crop-K.safetensors`
    /// (`tmf-sim`'s `crop_pilot` example).
    #[arg(long)]
    crops: PathBuf,
    /// Score at most this many frames (0: all).
    #[arg(long, default_value_t = 0)]
    frames: usize,
    /// Views of each crop the pose network runs on, combined: 1 (the crop), 2 (and its half turn)
    /// or 4 (its quarter turns; one network pass each).
    #[arg(long, default_value_t = DEFAULT_VIEWS)]
    views: usize,
    /// Write the scores as JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct Int8EvalArgs {
    /// The f32 blob.
    #[arg(long = "f32")]
    f32_weights: PathBuf,
    /// The int8 blob.
    #[arg(long)]
    int8: PathBuf,
    /// Frames: a safetensors file or a directory of them (simulator shards, tier-1 fixtures).
    #[arg(long)]
    frames: PathBuf,
}

#[derive(Args)]
struct EvalArgs {
    /// Frames per case (A, B, C); the illumination cycle gets a fifth of this per angle.
    #[arg(long, default_value_t = tmf_host::eval::DEFAULT_FRAMES)]
    frames: usize,
    /// Scenario seed.
    #[arg(long, default_value_t = tmf_host::eval::DEFAULT_SEED)]
    seed: u64,
    /// Output directory.
    #[arg(long, default_value = "out/eval")]
    out: PathBuf,
    /// Directory of the shipped blobs.
    #[arg(long, default_value = "weights")]
    weights_dir: PathBuf,
    /// Views of each crop the pose network runs on, combined: 1 (the crop), 2 (and its half turn)
    /// or 4 (its quarter turns; one network pass each).
    #[arg(long, default_value_t = DEFAULT_VIEWS)]
    views: usize,
}

#[derive(Args)]
struct FaultsArgs {
    /// Number of single-bit flips (one trial each).
    #[arg(long, default_value_t = 10_000)]
    flips: usize,
    /// Output directory (`faults.json`).
    #[arg(long, default_value = "out/faults")]
    out: PathBuf,
    /// The blob (the int8 one carries scales and tables as well as weights).
    #[arg(long, default_value = "weights/tmf-net-s.int8.postcard")]
    weights: PathBuf,
    /// Seed of the bit positions.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// With scrubbing disabled: flips per tensor class for the pose-error impact
    /// (`impact.json`, `impact.png`); 0 skips it.
    #[arg(long, default_value_t = 0)]
    impact_flips: usize,
    /// Simulator frames each corrupted model runs on (impact only).
    #[arg(long, default_value_t = 8)]
    impact_frames: usize,
}

#[derive(Args)]
struct GuardEvalArgs {
    /// The fusion blob (f32 or int8).
    #[arg(long, default_value = "weights/tmf-net-s.f32.postcard")]
    weights: PathBuf,
    /// Frames drawn per set (clean, injected).
    #[arg(long, default_value_t = 1000)]
    frames: usize,
    /// Scenario seed (a seed of its own: not the training, validation or Table I set).
    #[arg(long, default_value_t = 31_337)]
    seed: u64,
    /// Absolute tolerance (m); default: the crate's `RangeGuard::DEFAULT`.
    #[arg(long)]
    tolerance_m: Option<f32>,
    /// Relative tolerance (fraction of the image-only range); default: `RangeGuard::DEFAULT`.
    #[arg(long)]
    tolerance_frac: Option<f32>,
    /// Output directory (`guard.json`, `guard.md`, `guard.png`).
    #[arg(long, default_value = "out/guard")]
    out: PathBuf,
}

#[derive(Args)]
struct SaliencyArgs {
    /// Output directory.
    #[arg(long, default_value = "out/saliency")]
    out: PathBuf,
    /// Directory of the shipped blobs (the fusion f32 model is used).
    #[arg(long, default_value = "weights")]
    weights_dir: PathBuf,
    /// Scenario seed.
    #[arg(long, default_value_t = tmf_host::eval::DEFAULT_SEED)]
    seed: u64,
}

#[derive(Args)]
struct ConvertArgs {
    /// Input safetensors file (from training/tmf_net.py).
    #[arg(long)]
    safetensors: PathBuf,
    /// Output blob.
    #[arg(long)]
    out: PathBuf,
    /// Quantise to an int8 blob (post-training calibration; needs --calib).
    #[arg(long, requires = "calib")]
    int8: bool,
    /// Calibration frames: a directory of simulator shards (or one safetensors file).
    #[arg(long, requires = "int8")]
    calib: Option<PathBuf>,
    /// Write the calibration report (JSON) here.
    #[arg(long, requires = "int8")]
    report: Option<PathBuf>,
}

#[derive(Args)]
struct InferArgs {
    /// The blob: a full-frame network (f32 or int8), or with `--pose` the pipeline's locator (f32).
    #[arg(long)]
    weights: PathBuf,
    /// The crop pose network blob (f32): run locate → crop → estimate on 512×512 sensor frames.
    #[arg(long)]
    pose: Option<PathBuf>,
    /// Visible image: 8-bit greyscale PNG, 128×128 (512×512 with `--pose`).
    #[arg(long)]
    visible: PathBuf,
    /// Thermal image: 16-bit greyscale PNG of counts, 128×128 (512×512 with `--pose`).
    #[arg(long)]
    thermal: PathBuf,
    /// LRF range in metres.
    #[arg(long, allow_negative_numbers = true, conflicts_with = "no_range", required_unless_present = "no_range")]
    range: Option<f32>,
    /// The LRF returned nothing.
    #[arg(long)]
    no_range: bool,
    /// Views of each crop the pose network runs on (with `--pose`), combined: 1 (the crop), 2 (and its half turn)
    /// or 4 (its quarter turns; one network pass each).
    #[arg(long, default_value_t = DEFAULT_VIEWS)]
    views: usize,
}

#[derive(Args)]
struct GoldenArgs {
    /// The blob the fixtures were made for.
    #[arg(long)]
    weights: PathBuf,
    /// Tier-1 fixture (inputs and PyTorch outputs).
    #[arg(long)]
    tier1: PathBuf,
    /// Tier-2 file to check against.
    #[arg(long, conflicts_with = "freeze")]
    tier2: Option<PathBuf>,
    /// Write a new tier-2 file here instead of checking one.
    #[arg(long, requires = "reason")]
    freeze: Option<PathBuf>,
    /// Why the bits are being frozen (recorded in the provenance).
    #[arg(long)]
    reason: Option<String>,
}

fn load(path: &Path) -> anyhow::Result<AlignedBytes> {
    let blob = AlignedBytes::read(path)?;
    Model::new_checked(blob.as_bytes()).map_err(|e| anyhow!("weights {}: {e}", path.display()))?;
    Ok(blob)
}

fn model(blob: &AlignedBytes) -> anyhow::Result<Model<'_>> {
    Model::new_checked(blob.as_bytes()).map_err(|e| anyhow!("{e}"))
}

fn convert(a: &ConvertArgs) -> anyhow::Result<()> {
    let st = std::fs::read(&a.safetensors).with_context(|| format!("cannot read {}", a.safetensors.display()))?;
    let blob = match &a.calib {
        Some(dir) if a.int8 => {
            let frames = tmf_host::quantise::read_frames(dir)?;
            let (blob, report) = tmf_host::quantise::safetensors_to_int8(&st, &frames)
                .with_context(|| format!("quantising {}", a.safetensors.display()))?;
            let text = serde_json::to_string_pretty(&report)?;
            if let Some(path) = &a.report {
                std::fs::write(path, text.clone() + "\n").with_context(|| format!("cannot write {}", path.display()))?;
            }
            let summary: Vec<String> = report
                .methods
                .iter()
                .map(|m| format!("{:?}: raw {:.5}, t {:.4} m, q {:.3} deg", m.method, m.held_out.raw_mean_max_abs, m.held_out.translation_mean_m, m.held_out.rotation_mean_deg))
                .collect();
            outln!("calibration on {} frames, {} held out; {}; kept {:?}", report.calibration_frames, report.held_out_frames, summary.join("; "), report.chosen);
            blob
        }
        _ => tmf_host::convert::safetensors_to_blob(&st).with_context(|| format!("converting {}", a.safetensors.display()))?,
    };
    std::fs::write(&a.out, &blob).with_context(|| format!("cannot write {}", a.out.display()))?;
    outln!("wrote {} ({} bytes, sha256 {})", a.out.display(), blob.len(), fixtures::sha256_hex(&blob));
    Ok(())
}

fn infer(a: &InferArgs) -> anyhow::Result<()> {
    if let Some(pose) = &a.pose {
        return infer_pipeline(a, pose);
    }
    let visible = tmf_host::images::read_visible(&a.visible)?;
    let thermal = tmf_host::images::read_thermal(&a.thermal)?;
    let range_m = if a.no_range { None } else { a.range };
    let raw = AlignedBytes::read(&a.weights)?;
    if let Ok(m8) = Int8Model::new_checked(raw.as_bytes()) {
        let mut state = Box::new(Int8RunState::new());
        let est = m8.infer(&mut state, &Frame { visible: &visible, thermal: &thermal, range_m });
        outln!("{}", serde_json::to_string_pretty(&EstimateJson::new(&est, m8.modalities()))?);
        return Ok(());
    }
    let blob = load(&a.weights)?;
    let model = model(&blob)?;
    let mut state = Box::new(RunState::new());
    let est = model.infer(&mut state, &Frame { visible: &visible, thermal: &thermal, range_m });
    outln!("{}", serde_json::to_string_pretty(&EstimateJson::new(&est, model.modalities()))?);
    Ok(())
}

fn infer_pipeline(a: &InferArgs, pose: &Path) -> anyhow::Result<()> {
    let visible = tmf_host::images::read_sensor_visible(&a.visible)?;
    let thermal = tmf_host::images::read_sensor_thermal(&a.thermal)?;
    let range_m = if a.no_range { None } else { a.range };
    // The locator's precision picks the pipeline; a pose network of the other precision is refused.
    let pipeline = tmf_host::engines::PipelineEngine::open(&a.weights, pose)?.with_views(views(a.views)?);
    let e = pipeline.estimate(&tmf_nostd::pipeline::SensorFrame { visible: &visible, thermal: &thermal, range_m });
    let json = tmf_host::report::PipelineJson::new(&e, pipeline.modalities());
    outln!("{}", serde_json::to_string_pretty(&json)?);
    Ok(())
}

fn crop_shards(a: &CropShardsArgs) -> anyhow::Result<()> {
    let sim = tmf_sim::Simulator::new(tmf_sim::Config::new(a.case));
    let jitter = a.jitter.jitter();
    let bar = indicatif::ProgressBar::new(a.frames);
    let n = tmf_host::crop_shards::write(&sim, a.seed, a.frames, a.frames_per_shard, &jitter, &a.out, &bar)?;
    bar.finish_and_clear();
    outln!("tmf crop-shards: {n} crops cut by the flight crate's crop -> {}", a.out.display());
    Ok(())
}

fn int8_eval(a: &Int8EvalArgs) -> anyhow::Result<()> {
    let f = load(&a.f32_weights)?;
    let f32m = model(&f)?;
    let q = AlignedBytes::read(&a.int8)?;
    let i8m = Int8Model::new_checked(q.as_bytes()).map_err(|e| anyhow!("weights {}: {e}", a.int8.display()))?;
    let frames = tmf_host::quantise::read_frames(&a.frames)?;
    let d = tmf_host::quantise::deltas(&f32m, &i8m, &frames);
    let names = tmf_host::quantise::case_names(&a.frames).unwrap_or_default();
    let mut v = serde_json::to_value(&d)?;
    if names.len() == frames.len() {
        if let Some(rows) = v.get_mut("per_frame").and_then(|r| r.as_array_mut()) {
            for (row, name) in rows.iter_mut().zip(&names) {
                row["case"] = serde_json::Value::String(name.clone());
            }
        }
    }
    outln!("{}", serde_json::to_string_pretty(&v)?);
    Ok(())
}

fn info(weights: &Path, pose: Option<&Path>) -> anyhow::Result<()> {
    let locator = describe(weights)?;
    let Some(pose) = pose else {
        outln!("{}", serde_json::to_string_pretty(&locator)?);
        return Ok(());
    };
    let crop = describe(pose)?;
    let (lb, pb) = (AlignedBytes::read(weights)?, AlignedBytes::read(pose)?);
    // The locator's precision says which pipeline binds the pair (a pose network of the other is
    // `WrongPrecision`).
    use tmf_nostd::pipeline::{Int8Pipeline, Int8PipelineState, Pipeline, PipelineState};
    let run_state_bytes = if locator["precision"] == "int8" {
        Int8Pipeline::new_checked(lb.as_bytes(), pb.as_bytes()).map(|_| Int8PipelineState::BYTES)
    } else {
        Pipeline::new_checked(lb.as_bytes(), pb.as_bytes()).map(|_| PipelineState::BYTES)
    }
    .map_err(|e| anyhow!("locator {}, pose network {}: {e}", weights.display(), pose.display()))?;
    let n = |v: &serde_json::Value, k: &str| v[k].as_u64().unwrap_or(0);
    // With an admitted range the guarded locator runs twice (image only, then with the range).
    let fused = locator["modalities"] == "fusion";
    let out = serde_json::json!({
        "locator": locator,
        "pose": crop,
        "pipeline": {
            "run_state_bytes": run_state_bytes,
            "blob_bytes": n(&locator, "blob_bytes") + n(&crop, "blob_bytes"),
            "macs_per_frame": n(&locator, "macs") * if fused { 2 } else { 1 } + n(&crop, "macs"),
            "macs_per_frame_without_range": n(&locator, "macs") + n(&crop, "macs"),
        },
    });
    outln!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

/// `tmf info`'s description of one blob.
fn describe(weights: &Path) -> anyhow::Result<serde_json::Value> {
    use tmf_nostd::blob::{Blob, Precision};
    use tmf_nostd::config::Stage;
    let raw = AlignedBytes::read(weights)?;
    let bad = |e: tmf_nostd::Error| anyhow!("weights {}: {e}", weights.display());
    // One parse; the header says which model type binds it.
    let blob = Blob::parse(raw.as_bytes()).map_err(bad)?;
    let (precision, stage) = (blob.precision(), blob.info().stage);
    let (m, params, macs, state, norm) = match (precision, stage) {
        (Precision::Int8, Stage::Crop) => {
            let model = tmf_nostd::int8::crop::Int8CropModel::from_blob(&blob).map_err(bad)?;
            let (params, macs) = model.cost();
            (model.modalities(), params, macs, tmf_nostd::int8::crop::Int8CropRunState::BYTES, None)
        }
        (Precision::Int8, _) => {
            let m = Int8Model::from_blob(&blob).map_err(bad)?.modalities();
            (m, m.parameters(), m.macs(), Int8RunState::BYTES, None)
        }
        (_, Stage::Crop) => {
            let model = tmf_nostd::CropModel::from_blob(&blob).map_err(bad)?;
            let (params, macs) = model.cost();
            (model.modalities(), params, macs, tmf_nostd::CropRunState::BYTES, None)
        }
        _ => {
            let model = Model::from_blob(&blob).map_err(bad)?;
            let m = model.modalities();
            (m, m.parameters(), m.macs(), RunState::BYTES, Some(format!("{:?}", model.normalisation())))
        }
    };
    let mut out = serde_json::json!({
        "precision": if precision == Precision::Int8 { "int8" } else { "f32" },
        "stage": if stage == Stage::Crop { "crop" } else { "full-frame" },
        "geometry": {
            "sensor_px": blob.info().geometry.sensor_px,
            "focal_px": blob.info().geometry.focal_px,
            "crop_extent_m": blob.info().geometry.crop_extent_m,
        },
        "modalities": modality_name(m),
        "tokens": m.tokens(),
        "parameters": params,
        "macs": macs,
        "run_state_bytes": state,
        "blob_bytes": raw.as_bytes().len(),
        "blob_sha256": fixtures::sha256_hex(raw.as_bytes()),
    });
    if let Some(n) = norm {
        out["normalisation"] = n.into();
    }
    Ok(out)
}

fn golden(a: &GoldenArgs) -> anyhow::Result<()> {
    if fixtures::CropTier1::is_crop(&a.tier1) {
        return golden_crop(a);
    }
    let blob = load(&a.weights)?;
    let model = model(&blob)?;
    let tier1 = Tier1::read(&a.tier1)?;
    let errors = fixtures::tier1_errors(&model, &tier1)?;
    outln!("tier 1: {} cases, max |crate - PyTorch(f64)|: {}", tier1.cases.len(), serde_json::to_string(&errors)?);
    if errors.max() > fixtures::TIER1_TOLERANCE {
        bail!("tier 1 fails: {} > {}", errors.max(), fixtures::TIER1_TOLERANCE);
    }
    tier2(a, &blob, |p| fixtures::freeze(&model, &tier1, p), |f| fixtures::tier2_mismatches(&model, &tier1, f))
}

/// `tmf golden` for the crop pose network (its tier-1 file says `stage: crop`).
fn golden_crop(a: &GoldenArgs) -> anyhow::Result<()> {
    let blob = AlignedBytes::read(&a.weights)?;
    let model = tmf_nostd::CropModel::new_checked(blob.as_bytes()).map_err(|e| anyhow!("weights {}: {e}", a.weights.display()))?;
    let tier1 = fixtures::CropTier1::read(&a.tier1)?;
    let error = fixtures::crop_tier1_error(&model, &tier1)?;
    outln!("tier 1 (crop pose network): {} cases, max |crate - PyTorch(f64)| (keypoints; tie-break probabilities; depth): {error:.3e}", tier1.cases.len());
    if let Some((case, e, bounds)) = fixtures::crop_tier1_failures(&model, &tier1)?.first() {
        bail!("tier 1 fails: case {case}: errors (keypoints, tie-break, depth) {e:?}, bounds {bounds:?}");
    }
    tier2(a, &blob, |p| fixtures::crop_freeze(&model, &tier1, p), |f| fixtures::crop_tier2_mismatches(&model, &tier1, f))
}

/// Freeze (`--freeze`) or check (`--tier2`) the bits.
fn tier2(
    a: &GoldenArgs,
    blob: &AlignedBytes,
    freeze: impl Fn(Provenance) -> Tier2,
    mismatches: impl Fn(&Tier2) -> anyhow::Result<Vec<String>>,
) -> anyhow::Result<()> {
    if let Some(out) = &a.freeze {
        let provenance = Provenance {
            reason: a.reason.clone().unwrap_or_default(),
            rustc: rustc_version(),
            target: std::env::consts::ARCH.to_string() + "-" + std::env::consts::OS,
            profile: if cfg!(debug_assertions) { "debug" } else { "release" }.into(),
            blob_sha256: fixtures::sha256_hex(blob.as_bytes()),
            inputs: a.tier1.display().to_string(),
        };
        let frozen = freeze(provenance);
        std::fs::write(out, serde_json::to_string_pretty(&frozen)? + "\n").with_context(|| format!("cannot write {}", out.display()))?;
        outln!("tier 2: froze {} cases into {}", frozen.cases.len(), out.display());
    }
    if let Some(path) = &a.tier2 {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let frozen: Tier2 = serde_json::from_str(&text).with_context(|| format!("{} is not a tier-2 file", path.display()))?;
        let bad = mismatches(&frozen)?;
        if !bad.is_empty() {
            bail!("tier 2 fails on {} cases: {}", bad.len(), bad.join(", "));
        }
        outln!("tier 2: {} cases bit-exact", frozen.cases.len());
    }
    Ok(())
}

fn eval(a: &EvalArgs) -> anyhow::Result<()> {
    use tmf_host::eval;
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let engines = tmf_host::engines::discover(&a.weights_dir)?;
    let pipelines = with_views(tmf_host::engines::discover_pipelines(&a.weights_dir)?, views(a.views)?);
    let opt = eval::Options::new(a.seed, a.frames);
    let t0 = std::time::Instant::now();
    let results = eval::evaluate(&engines, &pipelines, &opt)?;
    let table = eval::write(&results, &opt, &a.out)?;
    outln!("{table}");
    outln!(
        "wrote {0}/table1.md, {0}/eval.json, {0}/fig3_translation.png, {0}/fig3_rotation.png in {1:.1} s",
        a.out.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn track_eval(a: &TrackEvalArgs) -> anyhow::Result<()> {
    use tmf_host::track_eval;
    if a.sequences == 0 || a.frames == 0 {
        bail!("--sequences and --frames must be at least 1");
    }
    if !(a.rate_hz.is_finite() && a.rate_hz > 0.0) {
        bail!("--rate-hz must be positive");
    }
    let pipelines = with_views(tmf_host::engines::discover_pipelines(&a.weights_dir)?, views(a.views)?);
    let mut config = tmf_nostd::track::TrackConfig::DEFAULT;
    track_eval::override_config(&mut config, &a.set)?;
    let opt = track_eval::TrackOptions {
        seed: a.seed,
        sequences: a.sequences,
        sequence: tmf_sim::SequenceConfig { frames: a.frames, rate_hz: a.rate_hz, ..tmf_sim::SequenceConfig::default() },
        config,
    };
    let t0 = std::time::Instant::now();
    let (results, views) = track_eval::evaluate(&pipelines, &opt)?;
    track_eval::write(&results, &views, a.rate_hz, &a.out)?;
    let table = track_eval::table(&results);
    std::fs::write(a.out.join("track.md"), &table).context("cannot write track.md")?;
    outln!("{table}");
    outln!("wrote {0}/track.json, {0}/track.md, {0}/track.png in {1:.1} s", a.out.display(), t0.elapsed().as_secs_f64());
    Ok(())
}

fn faults(a: &FaultsArgs) -> anyhow::Result<()> {
    let blob = std::fs::read(&a.weights).with_context(|| format!("cannot read {}", a.weights.display()))?;
    let c = tmf_host::faults::campaign(&blob, a.flips, a.seed).with_context(|| format!("weights {}", a.weights.display()))?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let path = a.out.join("faults.json");
    std::fs::write(&path, serde_json::to_string_pretty(&c)? + "\n")?;
    outln!("{} flips, {} detected ({:.4} %) by verdict {:?} -> {}", c.flips, c.detected, 100.0 * c.detection_rate, c.by_verdict, path.display());
    if a.impact_flips > 0 {
        if a.impact_frames == 0 {
            bail!("--impact-frames must be at least 1");
        }
        let imp = tmf_host::faults::impact(&blob, a.impact_flips, a.impact_frames, a.seed).with_context(|| format!("weights {}", a.weights.display()))?;
        std::fs::write(a.out.join("impact.json"), serde_json::to_string_pretty(&imp)? + "\n")?;
        let name = a.weights.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        tmf_host::faults::plot_impact(&imp, &a.out.join("impact.png"), &format!("Undetected single-bit flips (scrubbing off): {name}"))?;
        outln!("| class | bytes | flips | median |Δt̂| m | p90 |Δt̂| m | max m | t moved > 0.1 m | q turned > 1° | invalid | rejected by loader |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
        for c in &imp.classes {
            outln!(
                "| {} | {} | {} | {:.1e} | {:.1e} | {:.1e} | {} | {} | {} | {} |",
                c.class, c.bytes, c.flips, c.median_dt_m, c.p90_dt_m, c.max_dt_m, c.harmful, c.harmful_rot, c.invalid, c.rejected_by_loader
            );
        }
        outln!("wrote {0}/impact.json, {0}/impact.png", a.out.display());
    }
    Ok(())
}

/// The host tools' views of each crop: the four quarter turns, the best estimate (the flight
/// crate's pipelines run one view unless told otherwise; the choice is the integrator's budget).
const DEFAULT_VIEWS: usize = 4;

/// The pipelines with their pose networks on `views` of each crop.
fn with_views(pipelines: Vec<tmf_host::engines::PipelineEngine>, views: Views) -> Vec<tmf_host::engines::PipelineEngine> {
    pipelines.into_iter().map(|p| p.with_views(views)).collect()
}

/// `--views`: 1, 2 or 4.
fn views(n: usize) -> anyhow::Result<Views> {
    Views::from_count(n).ok_or_else(|| anyhow!("--views {n}: the views are 1, 2 or 4"))
}

fn crop_eval(a: &CropEvalArgs) -> anyhow::Result<()> {
    let blob = AlignedBytes::read(&a.weights)?;
    let r = tmf_host::crop_eval::crop_eval(&blob, &a.crops, a.frames, views(a.views)?).with_context(|| format!("weights {}", a.weights.display()))?;
    report_json(&serde_json::to_value(&r)?, a.out.as_deref())
}

/// Print a measurement as pretty JSON, and write it to `out` too when given.
fn report_json(value: &serde_json::Value, out: Option<&Path>) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    if let Some(out) = out {
        std::fs::write(out, text.clone() + "\n").with_context(|| format!("cannot write {}", out.display()))?;
    }
    outln!("{text}");
    Ok(())
}

fn pipeline_eval(a: &PipelineEvalArgs) -> anyhow::Result<()> {
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let (locator, pose) = (AlignedBytes::read(&a.locator)?, AlignedBytes::read(&a.pose)?);
    let r = tmf_host::pipeline_eval::pipeline_eval(&locator, &pose, a.seed, a.frames, views(a.views)?)
        .with_context(|| format!("locator {}, pose {}", a.locator.display(), a.pose.display()))?;
    let j = serde_json::json!({ "locator": a.locator, "pose": a.pose, "seed": a.seed, "frames_per_case": a.frames, "views": a.views, "cases": r });
    report_json(&j, a.out.as_deref())
}

fn guard_eval(a: &GuardEvalArgs) -> anyhow::Result<()> {
    use tmf_nostd::guard::RangeGuard;
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let d = RangeGuard::DEFAULT;
    let guard = RangeGuard::new_checked(a.tolerance_m.unwrap_or(d.tolerance_m()), a.tolerance_frac.unwrap_or(d.tolerance_frac()))
        .map_err(|e| anyhow::anyhow!("--tolerance-m / --tolerance-frac: {e}"))?;
    use tmf_host::engines::Engine;
    // Either precision: an f32 blob fails the int8 loader and vice versa.
    let engine = Engine::load("fusion", "f32", &a.weights)
        .or_else(|f32_err| Engine::load("fusion", "int8", &a.weights).map_err(|i8_err| anyhow::anyhow!("{f32_err} (as int8: {i8_err})")))?;
    let r = tmf_host::guard_eval::guard_eval(&engine, &guard, a.seed, a.frames, &a.out)?;
    print!("{}", tmf_host::guard_eval::markdown(&r));
    outln!("wrote {0}/guard.json, {0}/guard.md, {0}/guard.png", a.out.display());
    Ok(())
}

fn saliency(a: &SaliencyArgs) -> anyhow::Result<()> {
    use tmf_host::saliency::{panels, shares, Rollout};
    use tmf_sim::{CaseSel, Config, Simulator};
    let path = a.weights_dir.join("tmf-net-s.f32.postcard");
    let engine = tmf_host::engines::Engine::load("fusion", "f32", &path)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut sim = Simulator::new(Config::new(CaseSel::A));
    let mut report = serde_json::Map::new();
    for (name, sel) in [("A", CaseSel::A), ("B", CaseSel::B), ("C", CaseSel::C)] {
        sim.config.case = sel;
        // The first frame of the scenario set with the target within 9 m, so it fills the view.
        let (index, f) = (0..1000u64)
            .map(|i| (i, sim.frame(a.seed, i)))
            .find(|(_, f)| f.labels.centroid_c.iter().map(|c| c * c).sum::<f32>().sqrt() < 9.0)
            .ok_or_else(|| anyhow!("no close frame in case {name}"))?;
        let visible = f.visible.as_slice().try_into()?;
        let thermal = f.thermal.as_slice().try_into()?;
        let mut rollout = Rollout::new(engine.tokens());
        engine.estimate_probed(&Frame { visible, thermal, range_m: f.labels.range_valid.then_some(f.labels.range_m) }, &mut rollout);
        let r = rollout.cls_row();
        let png = a.out.join(format!("fig2_case_{name}.png"));
        panels(&png, &f.visible, &f.thermal, &r)?;
        let [cls, vis, tir, rng] = shares(&r);
        outln!("case {name}: frame {index}, rollout share visible {vis:.3} thermal {tir:.3} range {rng:.3} cls {cls:.3} -> {}", png.display());
        report.insert(name.into(), serde_json::json!({"frame": index, "share_cls": cls, "share_visible": vis, "share_thermal": tir, "share_range": rng}));
    }
    std::fs::write(a.out.join("saliency.json"), serde_json::to_string_pretty(&report)? + "\n")?;
    Ok(())
}

fn rustc_version() -> String {
    std::process::Command::new("rustc")
        .arg("--version")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

fn main() {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Convert(a) => convert(a),
        Command::Infer(a) => infer(a),
        Command::Info { weights, pose } => info(weights, pose.as_deref()),
        Command::Golden(a) => golden(a),
        Command::Int8Eval(a) => int8_eval(a),
        Command::Eval(a) => eval(a),
        Command::Saliency(a) => saliency(a),
        Command::Faults(a) => faults(a),
        Command::GuardEval(a) => guard_eval(a),
        Command::Simulate(a) => tmf_sim::cli::run(a),
        Command::CropShards(a) => crop_shards(a),
        Command::CropEval(a) => crop_eval(a),
        Command::PipelineEval(a) => pipeline_eval(a),
        Command::TrackEval(a) => track_eval(a),
    };
    if let Err(e) = result {
        // A reader that stopped reading (`| head`) is not a failure of the command: stop quietly,
        // as the Unix tools do.
        if e.chain().any(|c| c.downcast_ref::<std::io::Error>().is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)) {
            return;
        }
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
