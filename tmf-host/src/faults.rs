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
    let reference = Scrubber::new_checked(pristine.as_bytes()).map_err(|e| anyhow::anyhow!("blob: {e}"))?;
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

/// Impact of undetected flips, per tensor class (`impact.json`).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Impact {
    /// Frames each corrupted model is run on.
    pub frames: usize,
    /// Seed of the bit positions (and of the frames).
    pub seed: u64,
    /// One entry per tensor class.
    pub classes: Vec<ClassImpact>,
}

/// Pose-error impact of single-bit flips in one tensor class, with scrubbing disabled.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ClassImpact {
    /// Tensor class (see [`tensor_class`]).
    pub class: String,
    /// Bytes of weight data in the class.
    pub bytes: usize,
    /// Flips tried.
    pub flips: usize,
    /// Median over flips of the mean |Δt̂| over frames (m).
    pub median_dt_m: f64,
    /// 90th percentile of the same (m).
    pub p90_dt_m: f64,
    /// Largest finite value of the same (m).
    pub max_dt_m: f64,
    /// Median over flips of the mean rotation change (deg).
    pub median_drot_deg: f64,
    /// Flips that move the translation by more than 0.1 m on average.
    pub harmful: usize,
    /// Flips that turn the attitude by more than 1° on average.
    pub harmful_rot: usize,
    /// Flips after which some estimate is flagged invalid (or not finite).
    pub invalid: usize,
    /// Flips the loader's own validation rejects even with the checksums re-sealed (int8
    /// quantisation parameters pushed out of their legal range): their after-load effect
    /// cannot be run through the public API, and they are not in the statistics above.
    pub rejected_by_loader: usize,
}

/// The class a tensor belongs to for the impact plot: `layers.N.attn.q.w` → `attn.q/k/v`,
/// `attn.out`, `mlp.fc1`, `mlp.fc2`, `ln`; other tensors by their first one or two name components.
pub fn tensor_class(name: &str) -> String {
    let parts: Vec<&str> = name.split('.').collect();
    match parts.as_slice() {
        ["layers", _, "attn", "q" | "k" | "v", ..] => "attn.qkv".into(),
        ["layers", _, "attn", "out", ..] => "attn.out".into(),
        ["layers", _, "mlp", fc, ..] => format!("mlp.{fc}"),
        ["layers", _, ln, ..] if ln.starts_with("ln") => "layernorm".into(),
        ["head", h, ..] => format!("head.{h}"),
        ["visible" | "thermal" | "range", ..] => format!("{}.embed", parts[0]),
        ["norm", ..] => "layernorm".into(),
        [first, ..] => (*first).into(),
        [] => String::new(),
    }
}

/// The estimates of a blob on `frames`, with whichever precision it holds.
fn estimates(blob: &[u8], frames: &[tmf_sim::Frame]) -> anyhow::Result<Vec<tmf_nostd::Estimate>> {
    use tmf_nostd::{Frame, Int8Model, Int8RunState, Model, RunState};
    let inputs = frames.iter().map(|f| -> anyhow::Result<Frame<'_>> {
        Ok(Frame {
            visible: f.visible.as_slice().try_into()?,
            thermal: f.thermal.as_slice().try_into()?,
            range_m: f.labels.range_valid.then_some(f.labels.range_m),
        })
    });
    let inputs: Vec<Frame<'_>> = inputs.collect::<anyhow::Result<_>>()?;
    if let Ok(m) = Model::new_checked(blob) {
        let mut s = Box::new(RunState::new());
        return Ok(inputs.iter().map(|f| m.infer(&mut s, f)).collect());
    }
    let m = Int8Model::new_checked(blob).map_err(|e| anyhow::anyhow!("blob: {e}"))?;
    let mut s = Box::new(Int8RunState::new());
    Ok(inputs.iter().map(|f| m.infer(&mut s, f)).collect())
}

/// With scrubbing disabled: for each tensor class, `per_class` trials each flip one random
/// bit of the class's weight data, re-seal the blob (the tensor's CRC in the table and the
/// trailer, as if the flip happened after the load and nothing checked), and measure how far
/// the estimates on `frames` simulator frames move from the pristine blob's.
pub fn impact(blob: &[u8], per_class: usize, frames: usize, seed: u64) -> anyhow::Result<Impact> {
    use crate::blob_writer::{assemble, data_section, decode_header};
    use rayon::prelude::*;
    use tmf_nostd::blob::CRC32;
    let header = decode_header(blob)?;
    let data = data_section(blob, &header)?.to_vec();
    let sim = tmf_sim::Simulator::new(tmf_sim::Config::new(tmf_sim::CaseSel::Mixed));
    let frames: Vec<_> = (0..frames as u64).map(|i| sim.frame(seed, i)).collect();
    let clean = estimates(AlignedBytes::from_bytes(blob).as_bytes(), &frames)?;
    let mut classes: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (i, t) in header.tensors.iter().enumerate() {
        classes.entry(tensor_class(&t.name)).or_default().push(i);
    }
    let bar = indicatif::ProgressBar::new((classes.len() * per_class) as u64);
    let mut out = Vec::new();
    for (ci, (class, members)) in classes.iter().enumerate() {
        let bytes: usize = members.iter().map(|&i| header.tensors[i].len as usize).sum();
        let trials: Vec<Option<(f64, f64, bool)>> = (0..per_class)
            .into_par_iter()
            .map(|trial| -> anyhow::Result<Option<(f64, f64, bool)>> {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ ((ci as u64) << 32) ^ trial as u64);
                let mut pick = rng.random_range(0..bytes * 8);
                let mut h = header.clone();
                let mut d = data.clone();
                for &i in members {
                    let t = &mut h.tensors[i];
                    let bits = t.len as usize * 8;
                    if pick < bits {
                        d[t.offset as usize + pick / 8] ^= 1 << (pick % 8);
                        t.crc32 = CRC32.checksum(&d[t.offset as usize..(t.offset + t.len) as usize]);
                        break;
                    }
                    pick -= bits;
                }
                let corrupted = AlignedBytes::from_bytes(&assemble(h, &d)?);
                let Ok(est) = estimates(corrupted.as_bytes(), &frames) else {
                    bar.inc(1);
                    return Ok(None);
                };
                let mut dt = 0.0;
                let mut dr = 0.0;
                let mut invalid = false;
                for (a, b) in clean.iter().zip(&est) {
                    invalid |= !b.flags.valid();
                    dt += f64::from((a.translation_m - b.translation_m).norm());
                    dr += f64::from(a.rotation.angle_to(&b.rotation)).to_degrees();
                }
                bar.inc(1);
                let n = frames.len().max(1) as f64;
                Ok(Some((dt / n, dr / n, invalid || !dt.is_finite())))
            })
            .collect::<anyhow::Result<_>>()?;
        let rejected_by_loader = trials.iter().filter(|t| t.is_none()).count();
        let trials: Vec<(f64, f64, bool)> = trials.into_iter().flatten().collect();
        let mut dts: Vec<f64> = trials.iter().map(|t| if t.0.is_finite() { t.0 } else { f64::INFINITY }).collect();
        dts.sort_by(f64::total_cmp);
        let mut drs: Vec<f64> = trials.iter().map(|t| t.1).collect();
        drs.sort_by(f64::total_cmp);
        let q = |v: &[f64], p: f64| v.get(((v.len().max(1) - 1) as f64 * p).round() as usize).copied().unwrap_or(f64::NAN);
        out.push(ClassImpact {
            class: class.clone(),
            bytes,
            flips: trials.len(),
            median_dt_m: q(&dts, 0.5),
            p90_dt_m: q(&dts, 0.9),
            max_dt_m: dts.iter().copied().filter(|v| v.is_finite()).fold(0.0, f64::max),
            median_drot_deg: q(&drs, 0.5),
            harmful: trials.iter().filter(|t| t.0 > 0.1 || t.0.is_nan()).count(),
            harmful_rot: trials.iter().filter(|t| t.1 > 1.0 || t.1.is_nan()).count(),
            invalid: trials.iter().filter(|t| t.2).count(),
            rejected_by_loader,
        });
    }
    bar.finish_and_clear();
    Ok(Impact { frames: frames.len(), seed, classes: out })
}

/// `impact.png`: per class, the share of flips that move t̂ by > 0.1 m or invalidate an output, and the 90th-percentile shift.
pub fn plot_impact(imp: &Impact, path: &std::path::Path, title: &str) -> anyhow::Result<()> {
    let cats: Vec<String> = imp.classes.iter().map(|c| c.class.clone()).collect();
    let series = vec![
        ("flips moving the translation > 0.1 m (%)".to_string(), imp.classes.iter().map(|c| 100.0 * c.harmful as f64 / c.flips.max(1) as f64).collect()),
        ("flips turning the attitude > 1° (%)".to_string(), imp.classes.iter().map(|c| 100.0 * c.harmful_rot as f64 / c.flips.max(1) as f64).collect()),
        ("flips making an output invalid (%)".to_string(), imp.classes.iter().map(|c| 100.0 * c.invalid as f64 / c.flips.max(1) as f64).collect()),
        ("90th-percentile translation shift (m)".to_string(), imp.classes.iter().map(|c| c.p90_dt_m.min(1e6)).collect()),
    ];
    crate::plot::bars_log(path, title, "log scale", &cats, &series, 1e-4)
}
