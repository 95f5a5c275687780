//! The shipped models as evaluation engines: every `(model, precision)` blob found in a
//! weights directory, loaded once into the flight crate.

use crate::aligned::AlignedBytes;
use crate::fixtures::sha256_hex;
use anyhow::{anyhow, bail};
use std::path::{Path, PathBuf};
use tmf_nostd::{AttentionObserver, Estimate, Frame, Model, RunState};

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
    net: Model<'static>,
}

impl Engine {
    /// Load one blob. The bytes are leaked: engines live for the whole process.
    pub fn load(model: &'static str, precision: &'static str, path: &Path) -> anyhow::Result<Self> {
        let bytes: &'static AlignedBytes = Box::leak(Box::new(AlignedBytes::read(path)?));
        let net = match precision {
            "f32" => Model::new_checked(bytes.as_bytes()).map_err(|e| anyhow!("weights {}: {e}", path.display()))?,
            other => bail!("weights {}: no {other} engine in this build", path.display()),
        };
        Ok(Engine { model, precision, path: path.to_path_buf(), sha256: sha256_hex(bytes.as_bytes()), net })
    }

    /// Run one frame (a fresh run state per call keeps engines shareable across threads).
    pub fn estimate(&self, frame: &Frame<'_>) -> Estimate {
        let mut state = Box::new(RunState::new());
        self.net.infer(&mut state, frame)
    }

    /// Run one frame, reporting attention to `observer`.
    pub fn estimate_observed<O: AttentionObserver>(&self, frame: &Frame<'_>, observer: &mut O) -> Estimate {
        let mut state = Box::new(RunState::new());
        self.net.infer_observed(&mut state, frame, observer)
    }

    /// Sequence length of the model.
    pub fn tokens(&self) -> usize {
        self.net.modalities().tokens()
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
