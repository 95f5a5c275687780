//! The shipped models as evaluation engines: every `(model, precision)` blob found in a
//! weights directory, loaded once into the flight crate.

use crate::aligned::AlignedBytes;
use crate::fixtures::sha256_hex;
use anyhow::{anyhow, bail};
use std::path::{Path, PathBuf};
use tmf_nostd::guard::RangeGuard;
use tmf_nostd::{AttentionObserver, Estimate, Frame, Int8Model, Int8RunState, ModalitySet, Model, RunState};

/// The two shipped models: (report name, file stem).
pub const MODELS: [(&str, &str); 2] = [("fusion", "tmf-net-s"), ("baseline", "visual-baseline")];
/// Precisions, in report order; a precision is evaluated when its blobs exist.
pub const PRECISIONS: [&str; 2] = ["f32", "int8"];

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
        let bytes: &'static AlignedBytes = Box::leak(Box::new(AlignedBytes::read(path)?));
        let net = match precision {
            "f32" => Net::F32(Model::new_checked(bytes.as_bytes()).map_err(|e| anyhow!("weights {}: {e}", path.display()))?),
            "int8" => Net::Int8(Int8Model::new_checked(bytes.as_bytes()).map_err(|e| anyhow!("weights {}: {e}", path.display()))?),
            other => bail!("weights {}: no {other} engine in this build", path.display()),
        };
        Ok(Engine { model, precision, path: path.to_path_buf(), sha256: sha256_hex(bytes.as_bytes()), net })
    }

    /// Run one frame (a fresh run state per call keeps engines shareable across threads).
    pub fn estimate(&self, frame: &Frame<'_>) -> Estimate {
        self.estimate_observed(frame, &mut ())
    }

    /// Run one frame behind the modality-contention guard (`tmf_nostd::guard`).
    pub fn estimate_guarded(&self, frame: &Frame<'_>, guard: &RangeGuard) -> Estimate {
        match &self.net {
            Net::F32(m) => m.infer_guarded(&mut Box::new(RunState::new()), frame, guard),
            Net::Int8(m) => m.infer_guarded(&mut Box::new(Int8RunState::new()), frame, guard),
        }
    }

    /// Run one frame, reporting attention to `observer`.
    pub fn estimate_observed<O: AttentionObserver>(&self, frame: &Frame<'_>, observer: &mut O) -> Estimate {
        match &self.net {
            Net::F32(m) => m.infer_observed(&mut Box::new(RunState::new()), frame, observer),
            Net::Int8(m) => m.infer_observed(&mut Box::new(Int8RunState::new()), frame, observer),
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
