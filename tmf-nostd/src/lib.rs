//! # tmf-nostd — the TMF-Net flight core
//!
//! A `no_std`, allocation-free, panic-free f32 forward pass of TMF-Net-S (docs/architecture.md):
//! visible and thermal patch tokens, a Fourier-encoded LRF range token, a pre-LayerNorm
//! transformer encoder, and translation, rotation and pointing (Δq) heads.
//!
//! Layers, bottom up:
//! - [`config`]: the compile-time sizes and the [`ModalitySet`];
//! - [`crop`]: sensor frames (512×512) to network inputs, integer-only: the 4×4 binning and the crop;
//! - [`pipeline_geometry`]: the crop window for a centroid and distance, `q_ray`, and the decode of
//!   crop-relative outputs into a camera-frame pose;
//! - [`pipeline`]: locate → crop → estimate on 512×512 sensor frames (f32): the locator, the crop, the
//!   crop pose network ([`CropModel`]) and the pose solve, in one [`pipeline::PipelineState`];
//! - [`lrf`]: where the rangefinder's beam meets the body, and the centroid distance a pose and a
//!   range call for;
//! - [`pnp`]: the camera-frame pose from Tango's 11 keypoints in an image (fixed-cost, total);
//! - [`views`]: the crop pose network on the crop turned by quarter turns, the views combined;
//! - [`track`]: the relative-navigation filter over the pipeline's per-frame estimates and the LRF
//!   range (a multiplicative EKF, fixed size);
//! - [`blob`]: the weight-blob wire format (structure, alignment, checksums) and its [`blob::Precision`];
//! - `bind`: what binding a blob shares across precisions (configuration, normalisation, tensor lookup);
//! - [`weights`]: typed fixed-size views of every tensor, bound to the compiled configuration;
//! - [`kernels`]: the f32 kernels, with a fixed operation order (bit-reproducible);
//! - `walk`: the one model walk both precisions run ([`Frame`] in, [`Estimate`] out);
//! - [`Model`], [`RunState`]: the f32 network's stages;
//! - [`int8`]: the integer-only int8 forward pass ([`Int8Model`], [`Int8RunState`]),
//!   specified in `docs/int8-spec.md`, sharing the model walk with the f32 path; on x86_64
//!   with AVX-512 VNNI (builds that enable it, `cfg(tmf_avx512)`, or the run-time tiers that
//!   have it; GELU also needs VBMI) its kernels have explicit-SIMD forms with the same bits
//!   (`int8::avx512`), and on `thumbv7em` (the Cortex-M7, `cfg(tmf_arm_dsp)`) packed DSP forms
//!   (`int8::dsp`);
//! - [`dispatch`] (feature `dispatch`, x86_64 hosts built for baseline x86-64): the hot kernels
//!   of both precisions compiled once per tier (AVX2, AVX-512, AVX-512 VNNI, VBMI), chosen at
//!   run time by the CPU.
//!
//! `int8::avx512`, `int8::dsp` and `dispatch` hold the crate's only `unsafe`.
//!
//! Weights are immutable and read in place from the blob; all mutable memory is the
//! caller's [`RunState`] ([`RunState::BYTES`] bytes).
#![no_std]
// `deny`, not `forbid`: three modules allow `unsafe`, each for one kind of build and each
// saying why in its header: `int8::avx512` (x86_64 AVX-512 builds, and host builds with the
// `dispatch` feature) and `dispatch` (those host builds) for the calls into their
// `#[target_feature]` functions, and `int8::dsp` (`thumbv7em` builds) for its `asm!` blocks.
// Nothing else may.
#![deny(unsafe_code)]
#![deny(clippy::undocumented_unsafe_blocks)]
#![deny(missing_docs)]
#![deny(clippy::unwrap_used, clippy::expect_used, clippy::panic, clippy::indexing_slicing)]

#[cfg(target_endian = "big")]
compile_error!("the blob stores little-endian tensors that are viewed in place");

mod bind;
pub mod blob;
pub mod config;
pub mod crop;
mod crop_model;
#[cfg(all(feature = "dispatch", target_arch = "x86_64"))]
pub mod dispatch;
pub mod guard;
mod error;
pub mod int8;
pub mod kernels;
pub mod lrf;
mod model;
mod output;
pub mod pipeline;
pub mod pipeline_geometry;
pub mod pnp;
pub mod probe;
pub mod scrub;
mod state;
mod stem;
pub mod track;
pub mod views;
mod walk;
pub mod weights;

pub use blob::Normalisation;
pub use config::{ModalitySet, ModelConfig, IMAGE, PIXELS};
pub use error::{Error, TensorName};
pub use int8::{Int8Model, Int8RunState};
pub use model::Model;
pub use crop_model::CropModel;
pub use walk::{Frame, ThermalImage, VisibleImage};
pub use output::{CropEstimate, Estimate, Flags, HeadOutputs, KeypointHeads};
pub use state::{CropRunState, RunState};
