//! Deterministic multi-modal (visible, thermal, LRF) synthetic data for TMF-Net on the Tango spacecraft.
//!
//! The physics and the dataset format are described in the crate's `README.md`. The entry points are
//! [`Simulator`] (precompute once, then [`Simulator::frame`] makes any frame from `(seed, index)` in memory),
//! [`Tango`] (geometry and ray casting for evaluation), [`shard`] (safetensors shards and manifest) and
//! [`cli`] (the `tmf simulate` front-end).
#![warn(missing_docs)]

pub mod camera;
pub mod cli;
pub mod frame;
pub mod geometry;
pub mod preview;
pub mod render;
pub mod shard;
pub mod thermal;

pub use camera::Camera;
pub use frame::{Case, CaseSel, Config, Frame, Labels, Simulator};
pub use geometry::{Pose, Tango};

/// Generator version recorded in every manifest (bump on any change that alters output bytes).
pub const GENERATOR_VERSION: &str = concat!("tmf-sim ", env!("CARGO_PKG_VERSION"), " format 1");
