//! Deterministic multi-modal (visible, thermal, LRF) synthetic data for TMF-Net on the Tango spacecraft.
//!
//! The physics and the dataset format are described in the crate's `README.md`. The entry points are
//! [`Simulator`] (precompute once, then [`Simulator::frame`] makes any frame from `(seed, index)` in memory),
//! [`Tango`] (geometry and ray casting for evaluation), [`sequence`] (time-ordered frames with consistent
//! motion, and the steered LRF), [`shard`] (safetensors shards and manifest) and
//! [`cli`] (the `tmf simulate` front-end).
//!
//! ```
//! use tmf_sim::{CaseSel, Config, Simulator};
//! use nalgebra::Vector3;
//!
//! let sim = Simulator::new(Config::new(CaseSel::B));
//! let f = sim.frame(42, 7); // frame 7 of the dataset with seed 42, no files involved
//! assert_eq!(f.visible.len(), 128 * 128);
//! // Sensor-lock check: cast the boresight against the true geometry at the true pose.
//! let hit = sim.tango.ray_hit(&Vector3::zeros(), &Vector3::z(), &f.pose);
//! assert!(hit.map_or(true, |r| (3.0..21.0).contains(&r)));
//! ```
#![warn(missing_docs)]

pub mod camera;
pub mod cli;
pub mod frame;
pub mod geometry;
pub mod preview;
pub mod render;
pub mod sequence;
pub mod shard;
pub mod thermal;

pub use camera::Camera;
pub use frame::{
    generate_frame, Case, CaseSel, Config, CropJitter, CropWindow, Frame, Labels, Lrf, Simulator,
};
pub use sequence::{Sequence, SequenceConfig, SequenceFrame, TimeLabels};
pub use geometry::{Pose, Tango};

/// Generator version recorded in every manifest (bump on any change that alters output bytes).
pub const GENERATOR_VERSION: &str = concat!("tmf-sim ", env!("CARGO_PKG_VERSION"), " format 1");
