//! Golden vectors (docs/architecture.md, golden tiers).
//!
//! - Tier 1 (`fixtures/tier1/M.safetensors`): inputs and float64 PyTorch outputs, written by
//!   `training/make_golden.py`. The crate must agree within [`TIER1_TOLERANCE`].
//! - Tier 2 (`fixtures/tier2/M.json`): the crate's own f32 outputs, frozen as bits by
//!   `tmf golden --freeze`, with their provenance. Every build must reproduce them exactly.
//! - The crop pose network has both tiers too (`fixtures/tier1/crop-M.safetensors`, written by
//!   `make_golden.py --crop`; `fixtures/tier2/crop-M.json`): [`CropTier1`], [`crop_bits`].

use anyhow::{anyhow, bail, Context};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};
use std::path::Path;
use tmf_nostd::crop::CropWindow;
use tmf_nostd::{CropEstimate, CropModel, CropRunState, Estimate, Frame, Model, RunState, ThermalImage, VisibleImage, PIXELS};

/// Tier-1 bound on `|crate − PyTorch(float64)|` for every raw head output, every quaternion
/// component and `t / range_scale`.
///
/// Why 1e-5: the outputs are O(1); each passes through ~20 dependent f32 reductions of
/// length ≤ 256 (patch projections, 4 layers of attention and MLP, heads). With unit
/// roundoff 6e-8 and errors that grow like √n per reduction, the expected accumulated
/// error is ~1e-6; 1e-5 leaves a 10× margin while still catching any semantic slip
/// (a wrong order of patches, a missing bias or LayerNorm affine moves outputs by ≥ 1e-3).
pub const TIER1_TOLERANCE: f64 = 1e-5;

/// One golden input with its PyTorch expectation.
#[derive(Clone, Debug)]
pub struct Case {
    /// Case name (e.g. `lrf-null`).
    pub name: String,
    /// Visible image.
    pub visible: Box<VisibleImage>,
    /// Thermal image.
    pub thermal: Box<ThermalImage>,
    /// Range input as the crate receives it.
    pub range_m: Option<f32>,
    /// PyTorch outputs.
    pub expected: Expected,
}

/// The PyTorch (float64) outputs of one case.
#[derive(Clone, Debug, PartialEq)]
pub struct Expected {
    /// Raw translation head (`t / range_scale`).
    pub raw_translation: [f64; 3],
    /// Raw rotation head.
    pub raw_rotation: [f64; 4],
    /// Raw pointing head.
    pub raw_pointing: [f64; 4],
    /// Unit rotation, `w ≥ 0`.
    pub rotation: [f64; 4],
    /// Unit Δq, `w ≥ 0`.
    pub pointing: [f64; 4],
    /// Whether the range token came from the measured range.
    pub range_used: bool,
}

/// A tier-1 fixture file.
#[derive(Clone, Debug)]
pub struct Tier1 {
    /// `fusion` or `visual`.
    pub modalities: String,
    /// The cases.
    pub cases: Vec<Case>,
}

fn tensor<'a>(st: &'a SafeTensors<'a>, name: &str) -> anyhow::Result<safetensors::tensor::TensorView<'a>> {
    st.tensor(name).with_context(|| format!("fixture lacks tensor `{name}`"))
}

fn f64s(st: &SafeTensors<'_>, name: &str) -> anyhow::Result<Vec<f64>> {
    Ok(tensor(st, name)?.data().chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap_or([0; 8]))).collect())
}

fn row<const K: usize>(v: &[f64], i: usize) -> [f64; K] {
    let mut out = [0.0; K];
    out.copy_from_slice(&v[i * K..(i + 1) * K]);
    out
}

/// The inputs of a tier-1 file: case names, images and ranges (as the crate receives them).
struct Inputs {
    names: Vec<String>,
    modalities: String,
    frames: Vec<(Box<VisibleImage>, Box<ThermalImage>, Option<f32>)>,
}

fn read_inputs(bytes: &[u8]) -> anyhow::Result<(SafeTensors<'_>, Inputs)> {
    let st = SafeTensors::deserialize(bytes).context("tier-1 fixture is not safetensors")?;
    let (_, meta) = SafeTensors::read_metadata(bytes)?;
    let md = meta.metadata().clone().unwrap_or_default();
    let names: Vec<String> = serde_json::from_str(md.get("cases").ok_or_else(|| anyhow!("no `cases` metadata"))?)?;
    let modalities = md.get("modalities").cloned().unwrap_or_default();
    let n = names.len();
    let vis = tensor(&st, "visible")?;
    let tir = tensor(&st, "thermal")?;
    if vis.data().len() != n * PIXELS || tir.data().len() != n * PIXELS * 2 {
        bail!("tier-1 fixture images do not match {n} cases");
    }
    let range: Vec<f32> = tensor(&st, "range_m")?.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    let present = tensor(&st, "range_present")?.data().to_vec();
    let mut frames = Vec::with_capacity(n);
    for i in 0..n {
        let visible: Box<VisibleImage> = vis.data()[i * PIXELS..(i + 1) * PIXELS].to_vec().into_boxed_slice().try_into().map_err(|_| anyhow!("size"))?;
        let thermal: Vec<u16> = tir.data()[i * PIXELS * 2..(i + 1) * PIXELS * 2].chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
        let thermal: Box<ThermalImage> = thermal.into_boxed_slice().try_into().map_err(|_| anyhow!("size"))?;
        frames.push((visible, thermal, (present[i] != 0).then_some(range[i])));
    }
    Ok((st, Inputs { names, modalities, frames }))
}

impl Tier1 {
    /// Read a tier-1 fixture.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        let (st, inputs) = read_inputs(&bytes)?;
        let used = tensor(&st, "expected.range_used")?.data().to_vec();
        let (rt, rr, rp) = (f64s(&st, "expected.raw.translation")?, f64s(&st, "expected.raw.rotation")?, f64s(&st, "expected.raw.pointing")?);
        let (q, dq) = (f64s(&st, "expected.rotation")?, f64s(&st, "expected.pointing")?);
        let cases = inputs
            .names
            .into_iter()
            .zip(inputs.frames)
            .enumerate()
            .map(|(i, (name, (visible, thermal, range_m)))| Case {
                name,
                visible,
                thermal,
                range_m,
                expected: Expected {
                    raw_translation: row(&rt, i),
                    raw_rotation: row(&rr, i),
                    raw_pointing: row(&rp, i),
                    rotation: row(&q, i),
                    pointing: row(&dq, i),
                    range_used: used[i] != 0,
                },
            })
            .collect();
        Ok(Tier1 { modalities: inputs.modalities, cases })
    }
}

/// One crop-network golden input with its PyTorch expectation.
#[derive(Clone, Debug)]
pub struct CropCase {
    /// Case name.
    pub name: String,
    /// Visible crop.
    pub visible: Box<VisibleImage>,
    /// Thermal crop.
    pub thermal: Box<ThermalImage>,
    /// Range input as the crate receives it.
    pub range_m: Option<f32>,
    /// PyTorch's raw keypoint head.
    pub keypoints: [f64; 22],
    /// PyTorch's raw tie-break head.
    pub tie_break: [f64; 4],
    /// PyTorch's raw depth head, for a network with one.
    pub depth: Option<f64>,
    /// Whether PyTorch's range token came from the measured range.
    pub range_used: bool,
}

/// A crop-network tier-1 file (`make_golden.py --crop`).
#[derive(Clone, Debug)]
pub struct CropTier1 {
    /// `fusion` or `visual`.
    pub modalities: String,
    /// The cases.
    pub cases: Vec<CropCase>,
    /// `[keypoints, tie-break, depth]`: `max |PyTorch f32 − PyTorch f64|` of each head over all cases
    /// (the tie-break as its softmax probabilities, [`crop_tier1_errors`]; 0 for a network without a
    /// depth head), where the fixture records PyTorch's own f32 forward pass (the trained sets).
    pub f32_reference_err: Option<[f64; 3]>,
}

/// The crop window every crop golden case is decoded in (the raw heads do not depend on it; the pose
/// solve does).
pub fn crop_golden_window() -> CropWindow {
    CropWindow::from_centre(256.0, 256.0, 172.0)
}

impl CropTier1 {
    /// Read a crop-network tier-1 fixture.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        let (st, inputs) = read_inputs(&bytes)?;
        let used = tensor(&st, "expected.range_used")?.data().to_vec();
        let (kp, tie) = (f64s(&st, "expected.raw.keypoints")?, f64s(&st, "expected.raw.tie_break")?);
        // Only a network with a depth head has its tensor.
        let depth = f64s(&st, "expected.raw.depth").ok();
        // Optional: PyTorch's f32 outputs (as float64), written for the trained sets.
        let d = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        let p = |logits: &[f64]| logits.chunks_exact(4).filter_map(|c| c.try_into().ok()).flat_map(softmax4).collect::<Vec<_>>();
        let depth_ref_err = match (&depth, f64s(&st, "reference_f32.raw.depth")) {
            (Some(e), Ok(r)) if r.len() == e.len() => Some(d(&r, e)),
            (None, _) => Some(0.0),
            _ => None,
        };
        let f32_reference_err = match (f64s(&st, "reference_f32.raw.keypoints"), f64s(&st, "reference_f32.raw.tie_break"), depth_ref_err) {
            (Ok(k), Ok(t), Some(dr)) if k.len() == kp.len() && t.len() == tie.len() => Some([d(&k, &kp), d(&p(&t), &p(&tie)), dr]),
            _ => None,
        };
        if depth.as_ref().is_some_and(|v| v.len() != inputs.frames.len()) {
            bail!("{}: expected.raw.depth has {} values for {} cases", path.display(), depth.as_ref().map_or(0, Vec::len), inputs.frames.len());
        }
        let cases = inputs
            .names
            .into_iter()
            .zip(inputs.frames)
            .enumerate()
            .map(|(i, (name, (visible, thermal, range_m)))| CropCase {
                name,
                visible,
                thermal,
                range_m,
                keypoints: row(&kp, i),
                tie_break: row(&tie, i),
                depth: depth.as_ref().and_then(|v| v.get(i).copied()),
                range_used: used[i] != 0,
            })
            .collect();
        Ok(CropTier1 { modalities: inputs.modalities, cases, f32_reference_err })
    }

    /// The tier-1 bounds `[keypoints, tie-break probabilities, depth]`: [`TIER1_TOLERANCE`], or for a head
    /// whose PyTorch f32 forward pass is farther than that from its f64 one on this fixture, that
    /// distance: the crate is then asked to be no less accurate than the reference framework in the
    /// same precision. `TIER1_TOLERANCE` assumes the ~1e-6 error growth of well-conditioned weights;
    /// a trained network can amplify f32 rounding beyond it (measured on PyTorch's own f32 pass of
    /// the visual crop network shipped 2026-12-17: tie-break logits up to 6.4 in magnitude, 2.0e-5
    /// from float64; keypoints within 3.6e-6).
    pub fn tier1_bounds(&self) -> [f64; 3] {
        self.f32_reference_err.map_or([TIER1_TOLERANCE; 3], |e| e.map(|v| v.max(TIER1_TOLERANCE)))
    }

    /// Whether `path` is a crop-network tier-1 file (its `stage` metadata is `crop`).
    pub fn is_crop(path: &Path) -> bool {
        let Ok(bytes) = std::fs::read(path) else { return false };
        SafeTensors::read_metadata(&bytes).ok().and_then(|(_, m)| m.metadata().as_ref().and_then(|m| m.get("stage").cloned())).as_deref() == Some("crop")
    }
}

/// Run the crop pose network on one case (decoded in [`crop_golden_window`]).
pub fn crop_run(model: &CropModel<'_>, state: &mut CropRunState, case: &CropCase) -> CropEstimate {
    model.infer(state, &Frame { visible: &case.visible, thermal: &case.thermal, range_m: case.range_m }, &crop_golden_window())
}

/// `max |crate − PyTorch f64|` of each head's normalised output on each case: `(case, [keypoints,
/// tie-break, depth])`. The keypoints are compared as they are (crop coordinates over the half side,
/// in [-1, 1]), the depth head's log ratio too (0 without one; a head on one side only is an error);
/// the tie-break, a classifier whose logits have no scale of their own (a constant added to
/// all four changes nothing), as its softmax probabilities, which are what it means. Also checks that
/// the range flag and the chosen symmetry (the logits' first maximum) agree with PyTorch's.
pub fn crop_tier1_errors(model: &CropModel<'_>, fixture: &CropTier1) -> anyhow::Result<Vec<(String, [f64; 3])>> {
    let mut state = Box::new(CropRunState::new());
    let mut out = Vec::new();
    for case in &fixture.cases {
        let est = crop_run(model, &mut state, case);
        if est.flags.range_used != case.range_used {
            bail!("case {}: range_used {} but PyTorch used {}", case.name, est.flags.range_used, case.range_used);
        }
        let crate_p = softmax4(&est.raw.tie_break.map(f64::from));
        let reference_p = softmax4(&case.tie_break);
        let chosen = first_max(&case.tie_break);
        if usize::from(est.symmetry) != chosen {
            bail!("case {}: the crate chose symmetry {} but PyTorch {chosen} (logits {:?} vs {:?})", case.name, est.symmetry, est.raw.tie_break, case.tie_break);
        }
        let p_err = crate_p.iter().zip(&reference_p).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        let depth_err = match (est.raw.depth, case.depth) {
            (Some(a), Some(b)) => (f64::from(a) - b).abs(),
            (None, None) => 0.0,
            (a, b) => bail!("case {}: depth head {} in the crate, {} in PyTorch", case.name, if a.is_some() { "present" } else { "absent" }, if b.is_some() { "present" } else { "absent" }),
        };
        out.push((case.name.clone(), [max_err(&est.raw.keypoints, &case.keypoints), p_err, depth_err]));
    }
    Ok(out)
}

/// The softmax of four logits, in float64.
fn softmax4(z: &[f64; 4]) -> [f64; 4] {
    let m = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let e = z.map(|v| (v - m).exp());
    let sum: f64 = e.iter().sum();
    e.map(|v| v / sum)
}

/// The index of the first maximum, as the crate's decode chooses the symmetry.
fn first_max(logits: &[f64]) -> usize {
    let mut best = (0, f64::NEG_INFINITY);
    for (k, &v) in logits.iter().enumerate() {
        if v > best.1 {
            best = (k, v);
        }
    }
    best.0
}

/// The largest `|crate − PyTorch|` over both heads' normalised outputs ([`crop_tier1_errors`]) of
/// every case; also checks the range flag and the chosen symmetry.
pub fn crop_tier1_error(model: &CropModel<'_>, fixture: &CropTier1) -> anyhow::Result<f64> {
    Ok(crop_tier1_errors(model, fixture)?.iter().flat_map(|c| c.1).fold(0.0, f64::max))
}

/// A crop tier-1 case outside its bound: `(case, errors, bounds)`, `[keypoints, tie-break, depth]` each.
pub type CropTier1Failure = (String, [f64; 3], [f64; 3]);

/// The cases with a head farther from PyTorch than its bound ([`CropTier1::tier1_bounds`]); empty
/// when tier 1 passes.
pub fn crop_tier1_failures(model: &CropModel<'_>, fixture: &CropTier1) -> anyhow::Result<Vec<CropTier1Failure>> {
    let bounds = fixture.tier1_bounds();
    Ok(crop_tier1_errors(model, fixture)?.into_iter().filter(|(_, e)| e.iter().zip(&bounds).any(|(v, b)| v > b)).map(|(n, e)| (n, e, bounds)).collect())
}

/// The bits of every output of one crop estimate, in a fixed order: raw keypoints (22), raw
/// tie-break (4), t (3), q (4), centroid (3), Δq (4), pointing error, RMS reprojection error; then the
/// chosen symmetry and the flags (as [`bits`]) as one word each; last, for a network with a depth
/// head, its raw output.
pub fn crop_bits(e: &CropEstimate) -> Vec<u32> {
    e.raw.keypoints.iter()
        .chain(&e.raw.tie_break)
        .chain(e.translation_m.iter())
        .chain(&crate::report::wxyz(&e.rotation))
        .chain(e.centroid_m.iter())
        .chain(&crate::report::wxyz(&e.pointing))
        .chain([&e.pointing_error_rad, &e.rms_px])
        .map(|v| v.to_bits())
        .chain([u32::from(e.symmetry), flag_word(&e.flags)])
        .chain(e.raw.depth.map(f32::to_bits))
        .collect()
}

fn flag_word(f: &tmf_nostd::Flags) -> u32 {
    [f.range_used, f.range_rejected, f.translation_valid, f.rotation_valid, f.pointing_valid]
        .iter()
        .enumerate()
        .fold(0u32, |w, (i, &b)| w | (u32::from(b) << i))
}

/// Freeze the crop network's outputs on `fixture`.
pub fn crop_freeze(model: &CropModel<'_>, fixture: &CropTier1, provenance: Provenance) -> Tier2 {
    let mut state = Box::new(CropRunState::new());
    let cases = fixture.cases.iter().map(|c| frozen_case(&c.name, &crop_bits(&crop_run(model, &mut state, c)))).collect();
    Tier2 { provenance, cases }
}

/// Names of the crop cases whose outputs differ from the frozen bits (empty: all match).
pub fn crop_tier2_mismatches(model: &CropModel<'_>, fixture: &CropTier1, frozen: &Tier2) -> anyhow::Result<Vec<String>> {
    mismatches(&crop_freeze(model, fixture, frozen.provenance.clone()), frozen)
}

fn frozen_case(name: &str, bits: &[u32]) -> FrozenCase {
    FrozenCase { name: name.to_string(), bits: bits.iter().map(|b| format!("{b:#010x}")).collect() }
}

fn mismatches(now: &Tier2, frozen: &Tier2) -> anyhow::Result<Vec<String>> {
    if frozen.cases.len() != now.cases.len() {
        bail!("tier 2 has {} cases, tier 1 has {}", frozen.cases.len(), now.cases.len());
    }
    Ok(now.cases.iter().zip(&frozen.cases).filter(|(a, b)| a != b).map(|(a, _)| a.name.clone()).collect())
}

/// Run the crate on one case.
pub fn run(model: &Model<'_>, state: &mut RunState, case: &Case) -> Estimate {
    model.infer(state, &Frame { visible: &case.visible, thermal: &case.thermal, range_m: case.range_m })
}

/// Maximum absolute error of each output group over a set of cases.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Tier1Errors {
    /// Raw translation head (= `t / range_scale`).
    pub translation: f64,
    /// Raw rotation head.
    pub raw_rotation: f64,
    /// Raw pointing head.
    pub raw_pointing: f64,
    /// Unit rotation quaternion.
    pub rotation: f64,
    /// Unit Δq.
    pub pointing: f64,
}

impl Tier1Errors {
    /// The largest of all groups.
    pub fn max(&self) -> f64 {
        [self.translation, self.raw_rotation, self.raw_pointing, self.rotation, self.pointing]
            .into_iter()
            .fold(0.0, f64::max)
    }
}

fn max_err(a: &[f32], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| (x as f64 - y).abs()).fold(0.0, f64::max)
}

/// Compare the crate with PyTorch on every case; also checks the range flag agrees.
pub fn tier1_errors(model: &Model<'_>, fixture: &Tier1) -> anyhow::Result<Tier1Errors> {
    let mut state = Box::new(RunState::new());
    let mut e = Tier1Errors::default();
    for case in &fixture.cases {
        let est = run(model, &mut state, case);
        if est.flags.range_used != case.expected.range_used {
            bail!("case {}: range_used {} but PyTorch used {}", case.name, est.flags.range_used, case.expected.range_used);
        }
        let x = &case.expected;
        e.translation = e.translation.max(max_err(&est.raw.translation, &x.raw_translation));
        e.raw_rotation = e.raw_rotation.max(max_err(&est.raw.rotation, &x.raw_rotation));
        e.raw_pointing = e.raw_pointing.max(max_err(&est.raw.pointing, &x.raw_pointing));
        e.rotation = e.rotation.max(max_err(&crate::report::wxyz(&est.rotation), &x.rotation));
        e.pointing = e.pointing.max(max_err(&crate::report::wxyz(&est.pointing), &x.pointing));
    }
    Ok(e)
}

/// The bits of every f32 output of one estimate, in a fixed order: raw translation (3),
/// raw rotation (4), raw pointing (4), t (3), q (4), Δq (4), pointing error; then the flags
/// as one word (bit 0 range_used, 1 range_rejected, 2 translation, 3 rotation, 4 pointing).
pub fn bits(e: &Estimate) -> Vec<u32> {
    let flags = flag_word(&e.flags);
    e.raw.translation.iter()
        .chain(&e.raw.rotation)
        .chain(&e.raw.pointing)
        .chain(e.translation_m.iter())
        .chain(&crate::report::wxyz(&e.rotation))
        .chain(&crate::report::wxyz(&e.pointing))
        .chain(std::iter::once(&e.pointing_error_rad))
        .map(|v| v.to_bits())
        .chain(std::iter::once(flags))
        .collect()
}

/// Where and how a tier-2 file was frozen.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Provenance {
    /// Why the bits were (re)frozen.
    pub reason: String,
    /// `rustc --version` of the freezing build.
    pub rustc: String,
    /// Target triple of the freezing build.
    pub target: String,
    /// Cargo profile (`debug` or `release`).
    pub profile: String,
    /// SHA-256 of the blob.
    pub blob_sha256: String,
    /// The tier-1 file whose inputs were run.
    pub inputs: String,
}

/// One frozen case.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct FrozenCase {
    /// Case name.
    pub name: String,
    /// See [`bits`], as `0x…` hex words.
    pub bits: Vec<String>,
}

/// A tier-2 file.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Tier2 {
    /// Provenance.
    pub provenance: Provenance,
    /// Cases, in tier-1 order.
    pub cases: Vec<FrozenCase>,
}

/// Hex SHA-256.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Freeze the crate's outputs on `fixture`.
pub fn freeze(model: &Model<'_>, fixture: &Tier1, provenance: Provenance) -> Tier2 {
    let mut state = Box::new(RunState::new());
    let cases = fixture
        .cases
        .iter()
        .map(|c| frozen_case(&c.name, &bits(&run(model, &mut state, c))))
        .collect();
    Tier2 { provenance, cases }
}

/// Names of the cases whose outputs differ from the frozen bits (empty: all match).
pub fn tier2_mismatches(model: &Model<'_>, fixture: &Tier1, frozen: &Tier2) -> anyhow::Result<Vec<String>> {
    mismatches(&freeze(model, fixture, frozen.provenance.clone()), frozen)
}

/// One tier-3 (int8) golden case: inputs and the numpy reference's outputs.
#[derive(Clone, Debug)]
pub struct Tier3Case {
    /// Case name.
    pub name: String,
    /// Visible image.
    pub visible: Box<VisibleImage>,
    /// Thermal image.
    pub thermal: Box<ThermalImage>,
    /// Range input as the crate receives it.
    pub range_m: Option<f32>,
    /// Q16 head outputs: full-frame network raw translation 3, rotation 4, pointing 4; crop pose
    /// network keypoints 22, tie-break 4.
    pub q16: Vec<i32>,
    /// Bits of the same outputs as f32 (`q16 × 2^-16`).
    pub raw_bits: Vec<u32>,
    /// Whether the range token came from the measured range.
    pub range_used: bool,
}

/// A tier-3 fixture file (`fixtures/tier3/M.safetensors`, written by `training/int8_ref.py`).
#[derive(Clone, Debug)]
pub struct Tier3 {
    /// The cases.
    pub cases: Vec<Tier3Case>,
    /// SHA-256 of the int8 blob the expectations were computed for.
    pub blob_sha256: String,
}

impl Tier3 {
    /// Read a tier-3 fixture.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        let st = SafeTensors::deserialize(&bytes).context("tier-3 fixture is not safetensors")?;
        let (_, meta) = SafeTensors::read_metadata(&bytes)?;
        let md = meta.metadata().clone().unwrap_or_default();
        let get = |k: &str| md.get(k).cloned().ok_or_else(|| anyhow!("tier-3 fixture lacks `{k}` metadata"));
        let names: Vec<String> = serde_json::from_str(&get("cases")?)?;
        let t = |n: &str| tensor(&st, n).map(|v| v.data().to_vec());
        let (vis, tir, rng, present) = (t("visible")?, t("thermal")?, t("range_m")?, t("range_present")?);
        let (q16, raw, used) = (t("expected.q16")?, t("expected.raw")?, t("expected.range_used")?);
        let n = names.len();
        // 11 outputs per case for the full-frame network, 26 for the crop pose network (27 with a depth head).
        let width = q16.len() / (4 * n.max(1));
        if vis.len() != n * PIXELS || tir.len() != 2 * n * PIXELS || ![11, 26, 27].contains(&width) || q16.len() != 4 * width * n || raw.len() != q16.len() {
            bail!("tier-3 fixture tensors do not match {n} cases of 11, 26 or 27 outputs");
        }
        let word = |b: &[u8], i: usize| u32::from_le_bytes([b[4 * i], b[4 * i + 1], b[4 * i + 2], b[4 * i + 3]]);
        let mut cases = Vec::with_capacity(n);
        for (i, name) in names.into_iter().enumerate() {
            let thermal: Vec<u16> = tir[2 * i * PIXELS..2 * (i + 1) * PIXELS].chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
            cases.push(Tier3Case {
                name,
                visible: vis[i * PIXELS..(i + 1) * PIXELS].to_vec().into_boxed_slice().try_into().map_err(|_| anyhow!("size"))?,
                thermal: thermal.into_boxed_slice().try_into().map_err(|_| anyhow!("size"))?,
                range_m: (present[i] != 0).then(|| f32::from_bits(word(&rng, i))),
                q16: (0..width).map(|k| word(&q16, width * i + k) as i32).collect(),
                raw_bits: (0..width).map(|k| word(&raw, width * i + k)).collect(),
                range_used: used[i] != 0,
            });
        }
        Ok(Tier3 { cases, blob_sha256: get("blob_sha256")? })
    }
}
