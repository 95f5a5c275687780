//! The shipped models as evaluation engines: every `(model, precision)` blob found in a
//! weights directory, loaded once into the flight crate: the full-frame networks ([`Engine`]) and
//! the locate → crop → estimate pipelines they are the locators of ([`PipelineEngine`]).

use crate::aligned::AlignedBytes;
use crate::fixtures::sha256_hex;
use anyhow::{anyhow, bail};
use std::path::{Path, PathBuf};
use tmf_nostd::guard::RangeGuard;
use tmf_nostd::pipeline::{Int8Pipeline, Int8PipelineState, Pipeline, PipelineEstimate, PipelineState, SensorFrame};
use tmf_nostd::probe::Probe;
use tmf_nostd::views::Views;
use tmf_nostd::{Estimate, Frame, Int8Model, Int8RunState, ModalitySet, Model, RunState};

/// The two shipped models: (report name, file stem).
pub const MODELS: [(&str, &str); 2] = [("fusion", "tmf-net-s"), ("baseline", "visual-baseline")];
/// Precisions, in report order; a precision is evaluated when its blobs exist.
pub const PRECISIONS: [&str; 2] = ["f32", "int8"];
/// The crop pose network of model `stem` in precision `precision` is `{stem}{CROP_SUFFIX}.{precision}.postcard`.
pub const CROP_SUFFIX: &str = "-crop";

/// A blob file read once and kept for the whole process (engines borrow it).
fn leak(path: &Path) -> anyhow::Result<&'static [u8]> {
    let bytes: &'static AlignedBytes = Box::leak(Box::new(AlignedBytes::read(path)?));
    Ok(bytes.as_bytes())
}

/// One loaded blob.
pub struct Engine {
    /// `fusion` or `baseline`.
    pub model: &'static str,
    /// `f32` or `int8`.
    pub precision: &'static str,
    /// Where the blob came from.
    pub path: PathBuf,
    /// SHA-256 of the blob file.
    pub sha256: String,
    net: Net,
}

/// The flight crate's model of either precision.
enum Net {
    F32(Model<'static>),
    Int8(Int8Model<'static>),
}

impl Engine {
    /// Load one blob. The bytes are leaked: engines live for the whole process.
    pub fn load(model: &'static str, precision: &'static str, path: &Path) -> anyhow::Result<Self> {
        let bytes = leak(path)?;
        let net = match precision {
            "f32" => Net::F32(Model::new_checked(bytes).map_err(|e| anyhow!("weights {}: {e}", path.display()))?),
            "int8" => Net::Int8(Int8Model::new_checked(bytes).map_err(|e| anyhow!("weights {}: {e}", path.display()))?),
            other => bail!("weights {}: no {other} engine in this build", path.display()),
        };
        Ok(Engine { model, precision, path: path.to_path_buf(), sha256: sha256_hex(bytes), net })
    }

    /// Run one frame (a fresh run state per call keeps engines shareable across threads).
    pub fn estimate(&self, frame: &Frame<'_>) -> Estimate {
        self.estimate_probed(frame, &mut ())
    }

    /// Run one frame behind the modality-contention guard (`tmf_nostd::guard`).
    pub fn estimate_guarded(&self, frame: &Frame<'_>, guard: &RangeGuard) -> Estimate {
        match &self.net {
            Net::F32(m) => m.infer_guarded(&mut Box::new(RunState::new()), frame, guard),
            Net::Int8(m) => m.infer_guarded(&mut Box::new(Int8RunState::new()), frame, guard),
        }
    }

    /// Run one frame, showing it to `probe` (attention rollout, say).
    pub fn estimate_probed<P: Probe>(&self, frame: &Frame<'_>, probe: &mut P) -> Estimate {
        match &self.net {
            Net::F32(m) => m.infer_probed(&mut Box::new(RunState::new()), frame, probe),
            Net::Int8(m) => m.infer_probed(&mut Box::new(Int8RunState::new()), frame, probe),
        }
    }

    /// Sequence length of the model.
    pub fn tokens(&self) -> usize {
        self.modalities().tokens()
    }

    /// Which sensors the model consumes.
    pub fn modalities(&self) -> ModalitySet {
        match &self.net {
            Net::F32(m) => m.modalities(),
            Net::Int8(m) => m.modalities(),
        }
    }
}

/// Every engine in `dir`: both f32 models are required; other precisions are loaded when
/// both of their blobs are present.
pub fn discover(dir: &Path) -> anyhow::Result<Vec<Engine>> {
    let mut out = Vec::new();
    for precision in PRECISIONS {
        let paths: Vec<_> = MODELS.iter().map(|(m, stem)| (*m, dir.join(format!("{stem}.{precision}.postcard")))).collect();
        let present = paths.iter().filter(|(_, p)| p.exists()).count();
        if present == 0 && precision != "f32" {
            continue;
        }
        for (m, p) in paths {
            if !p.exists() {
                bail!("weights {}: missing (needed beside the other {precision} blob)", p.display());
            }
            out.push(Engine::load(m, precision, &p)?);
        }
    }
    Ok(out)
}

/// One locate → crop → estimate pipeline: a full-frame network as locator and a crop pose network.
pub struct PipelineEngine {
    /// `fusion` or `baseline`.
    pub model: &'static str,
    /// `f32` or `int8` (both networks in that precision).
    pub precision: &'static str,
    /// The locator blob.
    pub locator_path: PathBuf,
    /// The crop pose network blob.
    pub pose_path: PathBuf,
    /// SHA-256 of the crop pose network blob (the locator's is its [`Engine`]'s).
    pub pose_sha256: String,
    pipeline: Pipelines,
}

/// The flight crate's pipeline of either precision.
enum Pipelines {
    F32(Pipeline<'static>),
    Int8(Int8Pipeline<'static>),
}

impl PipelineEngine {
    /// Load and bind a locator blob and a crop pose network blob, both of `precision`.
    pub fn load(model: &'static str, precision: &'static str, locator: &Path, pose: &Path) -> anyhow::Result<Self> {
        let (locator_bytes, pose_bytes) = (leak(locator)?, leak(pose)?);
        let context = |e: tmf_nostd::Error| anyhow!("pipeline of locator {} and pose network {}: {e}", locator.display(), pose.display());
        let pipeline = match precision {
            "f32" => Pipelines::F32(Pipeline::new_checked(locator_bytes, pose_bytes).map_err(context)?),
            "int8" => Pipelines::Int8(Int8Pipeline::new_checked(locator_bytes, pose_bytes).map_err(context)?),
            other => bail!("pose network {}: no {other} pipeline in this build", pose.display()),
        };
        Ok(PipelineEngine {
            model,
            precision,
            locator_path: locator.to_path_buf(),
            pose_path: pose.to_path_buf(),
            pose_sha256: sha256_hex(pose_bytes),
            pipeline,
        })
    }

    /// Load a locator blob and a crop pose network blob in the locator's precision (a pose blob of
    /// the other precision is the loader's `WrongPrecision`); the model is named by the modality set.
    pub fn open(locator: &Path, pose: &Path) -> anyhow::Result<Self> {
        let bytes = leak(locator)?;
        let blob = tmf_nostd::blob::Blob::parse(bytes).map_err(|e| anyhow!("locator {}: {e}", locator.display()))?;
        let precision = if blob.precision() == tmf_nostd::blob::Precision::Int8 { "int8" } else { "f32" };
        let model = if blob.info().modalities.fused() { "fusion" } else { "baseline" };
        Self::load(model, precision, locator, pose)
    }

    /// The same pipeline with its pose network run on `views` of each crop (one view unless set).
    pub fn with_views(self, views: Views) -> Self {
        let pipeline = match self.pipeline {
            Pipelines::F32(p) => Pipelines::F32(p.with_views(views)),
            Pipelines::Int8(p) => Pipelines::Int8(p.with_views(views)),
        };
        PipelineEngine { pipeline, ..self }
    }

    /// How many views of each crop the pose network sees.
    pub fn views(&self) -> Views {
        match &self.pipeline {
            Pipelines::F32(p) => p.views(),
            Pipelines::Int8(p) => p.views(),
        }
    }

    /// Which sensors the pipeline consumes (the visual baseline ignores the range).
    pub fn modalities(&self) -> ModalitySet {
        match &self.pipeline {
            Pipelines::F32(p) => p.modalities(),
            Pipelines::Int8(p) => p.modalities(),
        }
    }

    /// Run one sensor frame (a fresh state per call keeps engines shareable across threads).
    pub fn estimate(&self, frame: &SensorFrame<'_>) -> PipelineEstimate {
        match &self.pipeline {
            Pipelines::F32(p) => p.infer(&mut Box::new(PipelineState::new()), frame),
            Pipelines::Int8(p) => p.infer(&mut Box::new(Int8PipelineState::new()), frame),
        }
    }
}

/// The pipelines of `dir`: per precision, none when it holds no crop pose network of that
/// precision; otherwise both models', each locator the model's full-frame blob of the same
/// precision (f32 first, as [`PRECISIONS`]).
pub fn discover_pipelines(dir: &Path) -> anyhow::Result<Vec<PipelineEngine>> {
    let mut out = Vec::new();
    for precision in PRECISIONS {
        let pose = |stem: &str| dir.join(format!("{stem}{CROP_SUFFIX}.{precision}.postcard"));
        if MODELS.iter().all(|(_, stem)| !pose(stem).exists()) {
            continue;
        }
        for (m, stem) in MODELS {
            let p = pose(stem);
            if !p.exists() {
                bail!("weights {}: missing (needed beside the other {precision} crop pose network)", p.display());
            }
            out.push(PipelineEngine::load(m, precision, &dir.join(format!("{stem}.{precision}.postcard")), &p)?);
        }
    }
    Ok(out)
}
