//! # tmf-host — the std harness around the flight crate
//!
//! - [`blob_writer`]: encodes the weight blob (the inverse of `tmf_nostd::blob`);
//! - [`convert`]: safetensors → blob (`tmf convert`);
//! - [`aligned`]: loads a blob file into a 16-byte-aligned buffer for in-place views;
//! - [`images`]: reads and checks visible / thermal PNGs (`tmf infer`);
//! - [`fixtures`]: the golden-vector tiers (DESIGN.md §5) and their comparison;
//! - [`report`]: the JSON form of an estimate;
//! - [`engines`], [`eval`], [`plot`]: `tmf eval` (Table I, Fig. 3) on simulator scenarios;
//! - [`saliency`]: attention rollout and the Fig. 2 panels (`tmf saliency`).

pub mod aligned;
pub mod blob_writer;
pub mod convert;
pub mod engines;
pub mod eval;
pub mod fixtures;
pub mod images;
pub mod plot;
pub mod report;
pub mod saliency;
