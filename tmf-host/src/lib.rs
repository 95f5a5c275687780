//! # tmf-host — the std harness around the flight crate
//!
//! - [`blob_writer`]: encodes the weight blob (the inverse of `tmf_nostd::blob`);
//! - [`convert`]: safetensors → blob (`tmf convert`);
//! - [`crop_eval`]: the crop pose network on crop windows with known poses (`tmf crop-eval`);
//! - [`aligned`]: loads a blob file into a 16-byte-aligned buffer for in-place views;
//! - [`images`]: reads and checks visible / thermal PNGs (`tmf infer`);
//! - [`fixtures`]: the golden-vector tiers (docs/architecture.md, golden tiers) and their comparison;
//! - [`quantise`]: post-training int8 quantisation and calibration (`tmf convert --int8`);
//! - [`report`]: the JSON form of an estimate;
//! - [`engines`], [`eval`], [`plot`]: `tmf eval` (Table I, Fig. 3) on simulator scenarios;
//! - [`pipeline_eval`]: locate → crop → estimate on simulator sensor frames (`tmf pipeline-eval`);
//! - [`track_eval`]: the pipelines frame by frame and through the tracking filter on simulated
//!   sequences, with the rangefinder pointed in closed loop (`tmf track-eval`);
//! - [`faults`]: the single-bit-flip campaign against the SEU scrubber (`tmf faults`);
//! - [`saliency`]: attention rollout and the Fig. 2 panels (`tmf saliency`).

pub mod aligned;
pub mod blob_writer;
pub mod convert;
pub mod crop_eval;
pub mod crop_shards;
pub mod engines;
pub mod eval;
pub mod faults;
pub mod fixtures;
pub mod guard_eval;
pub mod images;
pub mod pipeline_eval;
pub mod plot;
pub mod quantise;
pub mod report;
pub mod saliency;
pub mod track_eval;
