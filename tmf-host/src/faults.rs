//! `tmf faults`: a single-bit-flip campaign against the SEU scrubber.
//!
//! Each trial copies the blob into RAM, flips one uniformly drawn bit anywhere in it (header,
//! tensor table, weights, quantisation scales and tables, padding, trailer), and runs the
//! scrubber — made from the pristine blob — for one full cycle over the corrupted copy.

use crate::aligned::AlignedBytes;
use rand::{RngExt, SeedableRng};
use serde::Serialize;
use std::collections::BTreeMap;
use tmf_nostd::scrub::{ScrubError, Scrubber};

/// Campaign result (`faults.json`).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Campaign {
    /// Blob bytes.
    pub blob_bytes: usize,
    /// Trials.
    pub flips: usize,
    /// Trials whose flip the scrubber reported within one cycle.
    pub detected: usize,
    /// `detected / flips`.
    pub detection_rate: f64,
    /// Detected flips by the scrubber's verdict (`header`, `tensor`, `padding`, `trailer`).
    pub by_verdict: BTreeMap<String, usize>,
    /// Detected tensor flips by tensor class (the name's first component, e.g. `layers`).
    pub by_tensor_class: BTreeMap<String, usize>,
    /// Seed of the bit positions.
    pub seed: u64,
}

/// Run `flips` trials on `blob`.
pub fn campaign(blob: &[u8], flips: usize, seed: u64) -> anyhow::Result<Campaign> {
    let pristine = AlignedBytes::from_bytes(blob);
    let reference = Scrubber::new(pristine.as_bytes()).map_err(|e| anyhow::anyhow!("blob: {e}"))?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut copy = pristine.clone();
    let mut c = Campaign { blob_bytes: blob.len(), flips, detected: 0, detection_rate: 0.0, by_verdict: BTreeMap::new(), by_tensor_class: BTreeMap::new(), seed };
    for _ in 0..flips {
        let bit = rng.random_range(0..blob.len() * 8);
        copy.as_bytes_mut()[bit / 8] ^= 1 << (bit % 8);
        let mut scrub = reference.clone();
        if let Err(e) = scrub.cycle(copy.as_bytes()) {
            c.detected += 1;
            let verdict = match &e {
                ScrubError::Header => "header".to_string(),
                ScrubError::Tensor { name } => {
                    *c.by_tensor_class.entry(name.split('.').next().unwrap_or("").to_string()).or_default() += 1;
                    "tensor".to_string()
                }
                ScrubError::Padding { .. } => "padding".to_string(),
                ScrubError::Trailer => "trailer".to_string(),
                other => format!("{other:?}"),
            };
            *c.by_verdict.entry(verdict).or_default() += 1;
        }
        copy.as_bytes_mut()[bit / 8] ^= 1 << (bit % 8);
    }
    c.detection_rate = c.detected as f64 / flips.max(1) as f64;
    Ok(c)
}
