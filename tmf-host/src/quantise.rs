//! Post-training quantisation: `tmf convert --int8 --calib DIR` (`docs/int8-spec.md` §9).
//!
//! Deterministic on every host: the only transcendental functions are `libm`'s, there is
//! no threading, and the frame order is the sorted file order.
//!
//! 1. Read calibration frames (simulator shards or any safetensors with `visible`, `thermal`,
//!    `range_m` and `range_valid` / `range_present`).
//! 2. Run the flight crate's f32 model on them and record, through its probe, the activations
//!    at every quantisation site.
//! 3. For each activation-range method ([`Method`]) choose the site scales, quantise (weights
//!    symmetric per output channel), build the int8 blob, and measure it against the f32
//!    crate on held-out frames; keep the method with the smallest error.

use crate::aligned::AlignedBytes;
use crate::blob_writer::{encode_typed, BlobMeta, Tensor, TensorData, TypedTensor};
use anyhow::{anyhow, bail, Context};
use safetensors::{Dtype, SafeTensors};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use tmf_nostd::config::*;
use tmf_nostd::int8::{THERMAL_ZERO, VISIBLE_ZERO};
use tmf_nostd::int8::crop::{Int8CropModel, Int8CropRunState};
use tmf_nostd::probe::{LinearId, Probe, Site};
use tmf_nostd::{CropModel, CropRunState, Frame, Int8Model, Int8RunState, Model, RunState, ThermalImage, VisibleImage};

/// One calibration or evaluation frame.
#[derive(Clone)]
pub struct InputFrame {
    /// Visible image.
    pub visible: Box<VisibleImage>,
    /// Thermal image.
    pub thermal: Box<ThermalImage>,
    /// Range, `None` for a null return.
    pub range_m: Option<f32>,
}

impl InputFrame {
    /// As a crate frame.
    pub fn frame(&self) -> Frame<'_> {
        Frame { visible: &self.visible, thermal: &self.thermal, range_m: self.range_m }
    }
}

/// Read every frame of one safetensors file (`range_valid` or `range_present` marks ranges).
pub fn read_frames_file(path: &Path) -> anyhow::Result<Vec<InputFrame>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let st = SafeTensors::deserialize(&bytes).with_context(|| format!("{} is not safetensors", path.display()))?;
    let get = |n: &str| st.tensor(n).with_context(|| format!("{} lacks tensor `{n}`", path.display()));
    let vis = get("visible")?;
    let tir = get("thermal")?;
    let rng = get("range_m")?;
    let valid = st.tensor("range_valid").or_else(|_| st.tensor("range_present")).with_context(|| format!("{} lacks `range_valid`", path.display()))?;
    if vis.dtype() != Dtype::U8 || tir.dtype() != Dtype::U16 || rng.dtype() != Dtype::F32 || valid.dtype() != Dtype::U8 {
        bail!("{}: expected visible U8, thermal U16, range_m F32, range_valid U8", path.display());
    }
    let n = vis.shape().first().copied().unwrap_or(0);
    if vis.shape() != [n, IMAGE, IMAGE] || tir.shape() != [n, IMAGE, IMAGE] || rng.shape() != [n] || valid.shape() != [n] {
        bail!(
            "{}: shapes must be [N,{IMAGE},{IMAGE}] and [N] (got visible {:?}; sensor frames are binned or rendered at {IMAGE}×{IMAGE} with `tmf simulate --image binned|render`)",
            path.display(),
            vis.shape()
        );
    }
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let visible: Box<VisibleImage> = vis.data()[i * PIXELS..(i + 1) * PIXELS].to_vec().into_boxed_slice().try_into().map_err(|_| anyhow!("size"))?;
        let thermal: Vec<u16> = tir.data()[i * 2 * PIXELS..(i + 1) * 2 * PIXELS].chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
        let thermal: Box<ThermalImage> = thermal.into_boxed_slice().try_into().map_err(|_| anyhow!("size"))?;
        let r = f32::from_le_bytes(rng.data()[i * 4..i * 4 + 4].try_into()?);
        out.push(InputFrame { visible, thermal, range_m: (valid.data()[i] != 0).then_some(r) });
    }
    Ok(out)
}

/// The `cases` metadata (JSON list of names) of a fixture file, if it has one.
pub fn case_names(path: &Path) -> Option<Vec<String>> {
    let bytes = std::fs::read(path).ok()?;
    let (_, meta) = SafeTensors::read_metadata(&bytes).ok()?;
    serde_json::from_str(meta.metadata().as_ref()?.get("cases")?).ok()
}

/// Read every `*.safetensors` of a directory (sorted by name), or one file.
pub fn read_frames(path: &Path) -> anyhow::Result<Vec<InputFrame>> {
    if path.is_file() {
        return read_frames_file(path);
    }
    let mut files: Vec<_> = std::fs::read_dir(path)
        .with_context(|| format!("cannot list {}", path.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{} holds no .safetensors files", path.display());
    }
    let mut out = Vec::new();
    for f in files {
        out.extend(read_frames_file(&f)?);
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Activation recording: the flight crate's own f32 pass, probed.

type Tensors = HashMap<String, Tensor>;

fn t<'a>(w: &'a Tensors, name: &str) -> anyhow::Result<&'a Tensor> {
    w.get(name).ok_or_else(|| anyhow!("weights lack `{name}`"))
}

/// Exact (erf) GELU in f64.
pub fn gelu64(x: f64) -> f64 {
    0.5 * x * (1.0 + libm::erf(x / std::f64::consts::SQRT_2))
}

/// The activations of the f32 pass, recorded per quantisation site (absolute values of symmetric
/// int8 sites) through the crate's [`Probe`]: what the int8 blob will be asked to reproduce.
#[derive(Default)]
struct Recorder {
    sites: BTreeMap<String, Vec<f32>>,
    /// Per linear layer: the sum of its float input rows and their count (for bias correction).
    inputs: BTreeMap<String, (Vec<f64>, usize)>,
    /// The names of the sites seen so far (each formatted once).
    names: HashMap<Site, String>,
}

impl Recorder {
    fn name(&mut self, site: Site) -> String {
        self.names
            .entry(site)
            .or_insert_with(|| match site {
                Site::Input(l) | Site::Output(l) => l.to_string(),
                Site::Ln1(l) => format!("layers.{l}.ln1"),
                Site::Ln2(l) => format!("layers.{l}.ln2"),
                Site::FinalNorm => "norm".into(),
                Site::Residual => "resid".into(),
                _ => format!("{site:?}"),
            })
            .clone()
    }

    fn add(&mut self, site: String, x: &[f32]) {
        self.sites.entry(site).or_default().extend(x.iter().map(|v| v.abs()));
    }

    fn means(&self) -> BTreeMap<String, Vec<f64>> {
        self.inputs.iter().map(|(k, (s, n))| (k.clone(), s.iter().map(|v| v / (*n).max(1) as f64).collect())).collect()
    }
}

impl Probe for Recorder {
    const ACTIVATIONS: bool = true;

    fn activation(&mut self, site: Site, row: &[f32]) {
        let name = self.name(site);
        match site {
            Site::Input(l) => {
                // The attention context is the output projection's input.
                if let LinearId::Out(i) = l {
                    self.add(format!("layers.{i}.attn.ctx"), row);
                }
                let e = self.inputs.entry(name).or_insert_with(|| (vec![0.0; row.len()], 0));
                for (s, v) in e.0.iter_mut().zip(row) {
                    *s += *v as f64;
                }
                e.1 += 1;
            }
            // The int8 sites at linear outputs: where the integer path requantises to int8 (the
            // residual-stream writers and the last layers of the heads keep wider integers).
            Site::Output(
                LinearId::RangeFc1 | LinearId::Q(_) | LinearId::K(_) | LinearId::V(_) | LinearId::Fc1(_) | LinearId::HeadFc1(_),
            ) => self.add(name, row),
            Site::Output(LinearId::Stem(l)) if l < 3 => self.add(name, row),
            Site::Output(_) => {}
            _ => self.add(name, row),
        }
    }
}

/// The heads of a network of `stage` with weights `w`, in blob order (the crop pose network's depth
/// head where `w` has one).
fn head_names(stage: Stage, w: &Tensors) -> &'static [&'static str] {
    match stage {
        Stage::Crop if w.contains_key("head.depth.fc1.w") => &["keypoints", "tie_break", "depth"],
        Stage::Crop => &["keypoints", "tie_break"],
        _ => &["translation", "rotation", "pointing"],
    }
}

/// Run the crate's f32 network of `f32_blob` on every frame, recording every site (the blob bound
/// and the run state allocated once).
fn record(f32_blob: &[u8], stage: Stage, frames: &[InputFrame], rec: &mut Recorder) -> anyhow::Result<()> {
    if stage == Stage::Crop {
        let model = CropModel::new_checked(f32_blob).map_err(|e| anyhow!("{e}"))?;
        let camera = tmf_nostd::pnp::PinholeCamera::crop(&crate::fixtures::crop_golden_window(), IMAGE as u32);
        let mut state = Box::new(CropRunState::new());
        for f in frames {
            model.infer_probed(&mut state, &f.frame(), &camera, rec);
        }
    } else {
        let model = Model::new_checked(f32_blob).map_err(|e| anyhow!("{e}"))?;
        let mut state = Box::new(RunState::new());
        for f in frames {
            model.infer_probed(&mut state, &f.frame(), rec);
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Range methods.

/// How an activation site's clipping range is chosen from its recorded |values|.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The largest |value| seen.
    MinMax,
    /// The 99.99th percentile of |value|.
    Percentile,
    /// The clip (over a grid of fractions of the maximum) minimising the int8
    /// quantisation mean squared error of the recorded values.
    Mse,
}

impl Method {
    /// All methods, in report order.
    pub const ALL: [Method; 3] = [Method::MinMax, Method::Percentile, Method::Mse];

    fn clip(self, sorted_abs: &[f32]) -> f64 {
        let max = sorted_abs.last().copied().unwrap_or(0.0) as f64;
        let c = match self {
            Method::MinMax => max,
            Method::Percentile => {
                let i = ((sorted_abs.len() as f64 - 1.0) * 0.9999).round() as usize;
                sorted_abs.get(i).copied().unwrap_or(0.0) as f64
            }
            Method::Mse => {
                // Subsample for speed; the error of a clip c: rounding noise inside, clipping outside.
                let step = (sorted_abs.len() / 20_000).max(1);
                let sample: Vec<f64> = sorted_abs.iter().step_by(step).map(|&v| v as f64).collect();
                let mut best = (f64::INFINITY, max);
                for k in 1..=40 {
                    let c = max * k as f64 / 40.0;
                    let s = c / 127.0;
                    let err: f64 = sample.iter().map(|&v| {
                        let q = (v / s).round().min(127.0) * s;
                        (v - q) * (v - q)
                    }).sum();
                    if err < best.0 {
                        best = (err, c);
                    }
                }
                best.1
            }
        };
        if c > 0.0 { c } else { 1e-6 }
    }
}

// ---------------------------------------------------------------------------------------------
// Quantisation.

/// `(M, s)` with `M · 2^-s ≈ r`, `M ∈ [2^30, 2^31)` where possible, `s ∈ [1, 62]`.
pub fn multiplier(r: f64) -> anyhow::Result<(i32, i32)> {
    if r.is_nan() || r < 0.0 || !r.is_finite() {
        bail!("bad requantisation scale {r}");
    }
    if r == 0.0 {
        return Ok((0, 1));
    }
    let mut e = libm::floor(libm::log2(r)) as i32 + 1; // r = f · 2^e, f ∈ [0.5, 1)
    let mut f = r / 2f64.powi(e);
    if f >= 1.0 {
        f /= 2.0;
        e += 1;
    } else if f < 0.5 {
        f *= 2.0;
        e -= 1;
    }
    let mut m = (f * 2f64.powi(31)).round() as i64;
    if m == 1 << 31 {
        m = 1 << 30;
        e += 1;
    }
    let s = 31 - e;
    if s < 1 {
        bail!("requantisation scale {r} too large");
    }
    if s > 62 {
        return Ok(((r * 2f64.powi(62)).round() as i32, 62));
    }
    Ok((m as i32, s))
}

fn round_i32(v: f64, what: &str) -> anyhow::Result<i32> {
    let r = v.round();
    if r.is_nan() || r.abs() > tmf_nostd::int8::weights::MAX_BIAS as f64 {
        bail!("{what}: {v} exceeds the ±2^29 bias bound (scale choice too fine)");
    }
    Ok(r as i32)
}

fn sat_i16(v: f64) -> i16 {
    v.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

/// The quantisation scales chosen for one model (documented in the report).
#[derive(Clone, Debug, Serialize)]
pub struct Scales {
    /// Residual stream scale (i16).
    pub resid: f64,
    /// Per-site int8 scales.
    pub sites: BTreeMap<String, f64>,
}

struct Builder<'w> {
    w: &'w Tensors,
    out: Vec<TypedTensor>,
    /// Mean float input of each linear over the calibration frames; `None`: no bias correction.
    means: Option<&'w BTreeMap<String, Vec<f64>>>,
}

impl Builder<'_> {
    fn push(&mut self, name: &str, shape: &[usize], data: TensorData) {
        self.out.push(TypedTensor { name: name.into(), shape: shape.iter().map(|&d| d as u32).collect(), data });
    }

    /// Quantise linear `base`: input scale `s_in` (with zero point `z_in` folded into the
    /// bias, and a float input offset `c_in` folded too), output scale `s_out`.
    fn linear(&mut self, base: &str, s_in: f64, z_in: i32, c_in: f64, s_out: f64) -> anyhow::Result<()> {
        let wt = t(self.w, &format!("{base}.w"))?;
        let b = &t(self.w, &format!("{base}.b"))?.data;
        let (i, o) = (wt.shape[0] as usize, wt.shape[1] as usize);
        // Stored `[out, in]` (`.wt`): each output's weights contiguous for the crate's dot products.
        let mut wq = vec![0i8; i * o];
        let mut rq = vec![0i32; 3 * o];
        for col in 0..o {
            let maxabs = (0..i).map(|r| wt.data[r * o + col].abs() as f64).fold(0.0, f64::max);
            let sw = if maxabs > 0.0 { maxabs / 127.0 } else { 1.0 };
            let mut sum_q = 0i64;
            let mut sum_f = 0f64;
            for r in 0..i {
                let v = wt.data[r * o + col] as f64;
                let q = (v / sw).round().clamp(-127.0, 127.0) as i8;
                wq[col * i + r] = q;
                sum_q += q as i64;
                sum_f += v;
            }
            let acc_scale = s_in * sw;
            // Bias correction: the expected accumulator error of the rounded weights on the
            // mean calibration input, Σ_i E[x_i − c_in]/s_in · (W/s_w − W_q).
            let correction = match self.means.and_then(|m| m.get(base)) {
                Some(mean) => (0..i).map(|r| (mean[r] - c_in) / s_in * (wt.data[r * o + col] as f64 / sw - wq[col * i + r] as f64)).sum::<f64>(),
                None => 0.0,
            };
            let bias = (b[col] as f64 + c_in * sum_f) / acc_scale + correction;
            rq[col] = round_i32(bias - z_in as f64 * sum_q as f64, &format!("{base} bias"))?;
            let (m, s) = multiplier(acc_scale / s_out)?;
            rq[o + col] = m;
            rq[2 * o + col] = s;
        }
        self.push(&format!("{base}.wt"), &[o, i], TensorData::I8(wq));
        self.push(&format!("{base}.rq"), &[3, o], TensorData::I32(rq));
        Ok(())
    }

    fn norm(&mut self, base: &str, eps: f64, s_x: f64, s_out: f64) -> anyhow::Result<()> {
        let g = &t(self.w, &format!("{base}.g"))?.data;
        let b = &t(self.w, &format!("{base}.b"))?.data;
        let gmax = g.iter().map(|v| (v.abs() as f64) / s_out).fold(1e-12, f64::max);
        let bmax = b.iter().map(|v| (v.abs() as f64) / s_out).fold(1e-12, f64::max);
        let mut q = 17;
        while q < 30 && bmax * 2f64.powi(q + 1) <= 2f64.powi(30) && gmax * 2f64.powi(q + 1 - 16) <= 2f64.powi(30) {
            q += 1;
        }
        let mut p: Vec<i32> = g.iter().map(|v| (*v as f64 / s_out * 2f64.powi(q - 16)).round() as i32).collect();
        p.extend(b.iter().map(|v| (*v as f64 / s_out * 2f64.powi(q)).round().clamp(-(2f64.powi(31)) + 1.0, 2f64.powi(31) - 1.0) as i32));
        let e = (4096.0 * eps / (s_x * s_x)).round().clamp(1.0, i32::MAX as f64) as i32;
        p.push(e);
        p.push(q);
        self.push(base, &[2 * DIM + 2], TensorData::I32(p));
        Ok(())
    }

    /// GELU table from input scale `s_a`; returns the output (scale, zero point).
    fn gelu(&mut self, name: &str, s_a: f64) -> (f64, i32) {
        let vals: Vec<f64> = (-128..128).map(|i| gelu64(i as f64 * s_a)).collect();
        let lo = vals.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = vals.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let s = ((hi - lo) / 255.0).max(1e-12);
        let z = -128 - (lo / s).round() as i32;
        let table: Vec<i8> = vals.iter().map(|v| ((v / s).round() as i64 + z as i64).clamp(-128, 127) as i8).collect();
        self.push(name, &[GELU_TABLE_LEN], TensorData::I8(table));
        (s, z)
    }
}

const GELU_TABLE_LEN: usize = tmf_nostd::int8::weights::GELU_TABLE;

/// Build the int8 tensors for the given scales.
fn quantise(w: &Tensors, meta: &BlobMeta, sc: &Scales, means: Option<&BTreeMap<String, Vec<f64>>>) -> anyhow::Result<Vec<TypedTensor>> {
    let n = &meta.norm;
    let site = |s: &str| sc.sites.get(s).copied().ok_or_else(|| anyhow!("no calibration data for site `{s}`"));
    let sx = sc.resid;
    let eps = n.layernorm_eps as f64;
    let mut b = Builder { w, out: Vec::new(), means };
    // Visible: x_norm = (p − 128)/(255σ) + (128/255 − μ)/σ.
    let vs = 1.0 / (255.0 * n.visible_std as f64);
    let vc = (VISIBLE_ZERO as f64 / 255.0 - n.visible_mean as f64) / n.visible_std as f64;
    if meta.stage == Stage::Crop {
        // The first layer reads `pixel − 128`; a padding tap reads the code of the normalised 0.
        let pad = (255.0 * n.visible_mean as f64 - VISIBLE_ZERO as f64).round().clamp(-128.0, 127.0) as i8;
        let s0 = site("visible.stem.0")?;
        b.linear("visible.stem.0", vs, 0, vc, s0)?;
        b.push("visible.stem.0.pad", &[1], TensorData::I8(vec![pad]));
        let (mut sg, mut zg) = b.gelu("visible.stem.0.gelu", s0);
        for l in 1..3 {
            let sl = site(&format!("visible.stem.{l}"))?;
            b.linear(&format!("visible.stem.{l}"), sg, zg, 0.0, sl)?;
            (sg, zg) = b.gelu(&format!("visible.stem.{l}.gelu"), sl);
        }
        b.linear("visible.stem.3", sg, zg, 0.0, sx)?;
    } else {
        b.linear("visible.proj", vs, 0, vc, sx)?;
    }
    let fused = meta.modalities.fused();
    if fused {
        let fs = n.thermal_full_scale as f64;
        let ts = 1.0 / (fs * n.thermal_std as f64);
        let tc = (THERMAL_ZERO as f64 / fs - n.thermal_mean as f64) / n.thermal_std as f64;
        b.linear("thermal.proj", ts, 0, tc, sx)?;
        let fb = &t(w, "fourier.b")?.data;
        let phase: Vec<i32> = fb
            .iter()
            .map(|&bk| {
                let v = (bk as f64 / n.range_scale_m as f64 * 2f64.powi(32) / 1024.0).round();
                if v.abs() < 2f64.powi(31) { Ok(v as i32) } else { Err(anyhow!("Fourier frequency {bk} too high")) }
            })
            .collect::<Result<_, _>>()?;
        b.push("fourier.phase", &[FOURIER], TensorData::I32(phase));
        let sin: Vec<i8> = (0..1024).map(|i| (127.0 * libm::sin(std::f64::consts::TAU * i as f64 / 1024.0)).round() as i8).collect();
        b.push("fourier.sin", &[1024], TensorData::I8(sin));
        let sa = site("range.fc1")?;
        b.linear("range.fc1", 1.0 / 127.0, 0, 0.0, sa)?;
        let (sg, zg) = b.gelu("range.gelu", sa);
        b.linear("range.fc2", sg, zg, 0.0, sx)?;
        let null: Vec<i16> = t(w, "range.null")?.data.iter().map(|v| sat_i16(*v as f64 / sx)).collect();
        b.push("range.null", &[DIM], TensorData::I16(null));
    }
    let cls: Vec<i16> = t(w, "cls")?.data.iter().map(|v| sat_i16(*v as f64 / sx)).collect();
    b.push("cls", &[DIM], TensorData::I16(cls));
    let tokens = meta.modalities.tokens();
    let pos = &t(w, "pos")?.data;
    let modality = &t(w, "modality")?.data;
    let mut embed = Vec::with_capacity(tokens * DIM);
    for slot in 0..tokens {
        let m = if slot == 0 { 0 } else if slot <= PATCHES { 1 } else if slot <= 2 * PATCHES { 2 } else { 3 };
        for d in 0..DIM {
            embed.push(sat_i16((pos[slot * DIM + d] as f64 + modality[m * DIM + d] as f64) / sx));
        }
    }
    b.push("embed", &[tokens, DIM], TensorData::I16(embed));
    for l in 0..LAYERS {
        let p = |s: &str| format!("layers.{l}.{s}");
        let s_ln1 = site(&p("ln1"))?;
        b.norm(&p("ln1"), eps, sx, s_ln1)?;
        let (sq, sk, sv, sc_) = (site(&p("attn.q"))?, site(&p("attn.k"))?, site(&p("attn.v"))?, site(&p("attn.ctx"))?);
        b.linear(&p("attn.q"), s_ln1, 0, 0.0, sq)?;
        b.linear(&p("attn.k"), s_ln1, 0, 0.0, sk)?;
        b.linear(&p("attn.v"), s_ln1, 0, 0.0, sv)?;
        b.linear(&p("attn.out"), sc_, 0, 0.0, sx)?;
        let (m_sm, s_sm) = multiplier(sq * sk / libm::sqrt(HEAD_DIM as f64) * 64.0 / std::f64::consts::LN_2)?;
        let (m_c, s_c) = multiplier(sv / 32768.0 / sc_)?;
        b.push(&p("attn.rq"), &[4], TensorData::I32(vec![m_sm, s_sm, m_c, s_c]));
        let s_ln2 = site(&p("ln2"))?;
        b.norm(&p("ln2"), eps, sx, s_ln2)?;
        let sa = site(&p("mlp.fc1"))?;
        b.linear(&p("mlp.fc1"), s_ln2, 0, 0.0, sa)?;
        let (sg, zg) = b.gelu(&p("mlp.gelu"), sa);
        b.linear(&p("mlp.fc2"), sg, zg, 0.0, sx)?;
    }
    let s_norm = site("norm")?;
    b.norm("norm", eps, sx, s_norm)?;
    for head in head_names(meta.stage, w) {
        let sa = site(&format!("head.{head}.fc1"))?;
        b.linear(&format!("head.{head}.fc1"), s_norm, 0, 0.0, sa)?;
        let (sg, zg) = b.gelu(&format!("head.{head}.gelu"), sa);
        b.linear(&format!("head.{head}.fc2"), sg, zg, 0.0, 1.0 / 65536.0)?;
    }
    let exp2: Vec<i32> = (0..64).map(|f| (32768.0 * libm::exp2(-(f as f64) / 64.0)).round() as i32).collect();
    b.push("softmax.exp2", &[64], TensorData::I32(exp2));
    Ok(b.out)
}

// ---------------------------------------------------------------------------------------------
// Evaluation and the conversion driver.

/// int8 vs f32 deltas over a set of frames.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Deltas {
    /// Frames compared.
    pub frames: usize,
    /// Mean over frames of max |Δ| over the raw head outputs (11 full-frame, 26 crop, 27 with a
    /// depth head).
    pub raw_mean_max_abs: f64,
    /// Largest |Δ| of any raw head output.
    pub raw_max_abs: f64,
    /// Mean |t_int8 − t_f32| in metres.
    pub translation_mean_m: f64,
    /// Largest |t_int8 − t_f32| in metres.
    pub translation_max_m: f64,
    /// Mean angle between the int8 and f32 rotations, degrees.
    pub rotation_mean_deg: f64,
    /// Largest such angle, degrees.
    pub rotation_max_deg: f64,
    /// Mean angle between the int8 and f32 Δq, degrees.
    pub pointing_mean_deg: f64,
    /// Mean spread of the f32 raw outputs across frames (std per output, averaged): the
    /// scale against which the raw deltas are small or not.
    pub f32_raw_spread: f64,
    /// Per frame, in input order.
    pub per_frame: Vec<FrameDelta>,
}

/// int8 vs f32 on one frame.
#[derive(Clone, Debug, Default, Serialize)]
pub struct FrameDelta {
    /// Largest |Δ| over the raw head outputs.
    pub raw_max_abs: f64,
    /// |t_int8 − t_f32|, metres.
    pub translation_m: f64,
    /// Angle between the rotations, degrees.
    pub rotation_deg: f64,
    /// Angle between the Δq, degrees.
    pub pointing_deg: f64,
    /// Norm of the f32 raw rotation output (a small norm makes the direction sensitive);
    /// absent for the crop pose network (its rotation is solved from keypoints).
    pub f32_rotation_norm: Option<f64>,
}

fn angle_deg(a: &nalgebra::UnitQuaternion<f32>, b: &nalgebra::UnitQuaternion<f32>) -> f64 {
    let d = (a.w as f64 * b.w as f64 + a.i as f64 * b.i as f64 + a.j as f64 * b.j as f64 + a.k as f64 * b.k as f64).abs().min(1.0);
    2.0 * d.acos().to_degrees()
}

/// What [`compare`] needs of one model's answer on one frame.
struct Answer {
    /// Every raw head output.
    raw: Vec<f32>,
    translation_m: nalgebra::Vector3<f32>,
    rotation: nalgebra::UnitQuaternion<f32>,
    pointing: nalgebra::UnitQuaternion<f32>,
    /// Norm of the raw rotation output (full-frame network; `None` for the crop pose network,
    /// whose rotation is solved from keypoints).
    rotation_norm: Option<f64>,
}

fn full_frame_answer(e: &tmf_nostd::Estimate) -> Answer {
    Answer {
        raw: e.raw.translation.iter().chain(&e.raw.rotation).chain(&e.raw.pointing).copied().collect(),
        translation_m: e.translation_m,
        rotation: e.rotation,
        pointing: e.pointing,
        rotation_norm: Some(e.raw.rotation.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt()),
    }
}

fn crop_answer(e: &tmf_nostd::CropEstimate) -> Answer {
    Answer {
        raw: e.raw.keypoints.iter().chain(&e.raw.tie_break).chain(&e.raw.depth).copied().collect(),
        translation_m: e.translation_m,
        rotation: e.rotation,
        pointing: e.pointing,
        rotation_norm: None,
    }
}

/// Compare an int8 model with the f32 model on `frames`.
pub fn deltas(f32m: &Model<'_>, i8m: &Int8Model<'_>, frames: &[InputFrame]) -> Deltas {
    let mut s32 = Box::new(RunState::new());
    let mut s8 = Box::new(Int8RunState::new());
    compare(frames, |f| full_frame_answer(&f32m.infer(&mut s32, f)), |f| full_frame_answer(&i8m.infer(&mut s8, f)))
}

/// Compare an int8 crop pose network with the f32 one on `frames` (crops). Both solve their
/// keypoints on the camera of one window for every frame (the golden cases' centred window,
/// [`crate::fixtures::crop_golden_window`]), so the deltas measure the networks, not the window.
pub fn crop_deltas(f32m: &CropModel<'_>, i8m: &Int8CropModel<'_>, frames: &[InputFrame]) -> Deltas {
    let window = crate::fixtures::crop_golden_window();
    let mut s32 = Box::new(CropRunState::new());
    let mut s8 = Box::new(Int8CropRunState::new());
    compare(frames, |f| crop_answer(&f32m.infer(&mut s32, f, &window)), |f| crop_answer(&i8m.infer(&mut s8, f, &window)))
}

fn compare(frames: &[InputFrame], mut f32m: impl FnMut(&Frame<'_>) -> Answer, mut i8m: impl FnMut(&Frame<'_>) -> Answer) -> Deltas {
    let mut d = Deltas { frames: frames.len(), ..Deltas::default() };
    let mut all = Vec::new();
    for f in frames {
        let a = f32m(&f.frame());
        let b = i8m(&f.frame());
        let m = a.raw.iter().zip(&b.raw).map(|(x, y)| (x - y).abs() as f64).fold(0.0, f64::max);
        d.raw_mean_max_abs += m;
        d.raw_max_abs = d.raw_max_abs.max(m);
        let dt = (a.translation_m - b.translation_m).norm() as f64;
        d.translation_mean_m += dt;
        d.translation_max_m = d.translation_max_m.max(dt);
        let dr = angle_deg(&a.rotation, &b.rotation);
        d.rotation_mean_deg += dr;
        d.rotation_max_deg = d.rotation_max_deg.max(dr);
        let dp = angle_deg(&a.pointing, &b.pointing);
        d.pointing_mean_deg += dp;
        d.per_frame.push(FrameDelta { raw_max_abs: m, translation_m: dt, rotation_deg: dr, pointing_deg: dp, f32_rotation_norm: a.rotation_norm });
        all.push(a.raw);
    }
    let n = frames.len().max(1) as f64;
    d.raw_mean_max_abs /= n;
    d.translation_mean_m /= n;
    d.rotation_mean_deg /= n;
    d.pointing_mean_deg /= n;
    let k = all.first().map_or(0, |v| v.len());
    d.f32_raw_spread = (0..k)
        .map(|j| {
            let mean = all.iter().map(|v| v[j] as f64).sum::<f64>() / n;
            (all.iter().map(|v| (v[j] as f64 - mean).powi(2)).sum::<f64>() / n).sqrt()
        })
        .sum::<f64>()
        / k.max(1) as f64;
    d
}

/// One method's result in the calibration report.
#[derive(Clone, Debug, Serialize)]
pub struct MethodResult {
    /// The method.
    pub method: Method,
    /// Held-out deltas against f32.
    pub held_out: Deltas,
}

/// What `tmf convert --int8` reports.
#[derive(Clone, Debug, Serialize)]
pub struct CalibrationReport {
    /// Frames used to choose ranges.
    pub calibration_frames: usize,
    /// Frames held out to compare the methods.
    pub held_out_frames: usize,
    /// Every method tried.
    pub methods: Vec<MethodResult>,
    /// The method kept (smallest mean translation + rotation delta, then raw delta).
    pub chosen: Method,
    /// The chosen method's held-out deltas with the bias correction switched off.
    pub without_bias_correction: Deltas,
    /// Its scales.
    pub scales: Scales,
    /// Bytes of the int8 run state.
    pub int8_run_state_bytes: usize,
    /// Bytes of the int8 blob.
    pub blob_bytes: usize,
}

/// `tmf convert --int8`: the int8 blob of `st_bytes` calibrated on `frames` (every fourth
/// frame is held out to compare the range methods), and the report.
pub fn safetensors_to_int8(st_bytes: &[u8], frames: &[InputFrame]) -> anyhow::Result<(Vec<u8>, CalibrationReport)> {
    if frames.len() < 4 {
        bail!("need at least 4 calibration frames, got {}", frames.len());
    }
    let meta = crate::convert::read_meta(st_bytes)?;
    let crop = meta.stage == Stage::Crop;
    let tensors: Tensors = crate::convert::read_tensors(st_bytes)?
        .into_iter()
        .map(|mut t| {
            // A stem convolution `[3, 3, in, out]` is a linear layer over its `[9·in, out]` taps.
            if crop && t.name.starts_with("visible.stem.") && t.shape.len() == 4 {
                t.shape = vec![t.shape[0] * t.shape[1] * t.shape[2], t.shape[3]];
            }
            (t.name.clone(), t)
        })
        .collect();
    let f32_blob = AlignedBytes::from_bytes(&crate::convert::safetensors_to_blob(st_bytes)?);
    let (calib, held): (Vec<_>, Vec<_>) = frames.iter().enumerate().partition(|(i, _)| i % 4 != 3);
    let calib: Vec<InputFrame> = calib.into_iter().map(|(_, f)| f.clone()).collect();
    let held: Vec<InputFrame> = held.into_iter().map(|(_, f)| f.clone()).collect();
    let mut rec = Recorder::default();
    record(f32_blob.as_bytes(), meta.stage, &calib, &mut rec)?;
    for v in rec.sites.values_mut() {
        v.sort_by(f32::total_cmp);
    }
    let means = rec.means();
    let evaluate = |blob: &[u8]| -> anyhow::Result<Deltas> {
        let aligned = AlignedBytes::from_bytes(blob);
        let unloadable = |e: tmf_nostd::Error| anyhow!("the int8 blob does not load: {e}");
        if crop {
            let f32m = CropModel::new_checked(f32_blob.as_bytes()).map_err(|e| anyhow!("{e}"))?;
            Ok(crop_deltas(&f32m, &Int8CropModel::new_checked(aligned.as_bytes()).map_err(unloadable)?, &held))
        } else {
            let f32m = Model::new_checked(f32_blob.as_bytes()).map_err(|e| anyhow!("{e}"))?;
            Ok(deltas(&f32m, &Int8Model::new_checked(aligned.as_bytes()).map_err(unloadable)?, &held))
        }
    };
    let resid_max = rec.sites.get("resid").and_then(|v| v.last()).copied().unwrap_or(1.0) as f64;
    let mut results = Vec::new();
    let mut best: Option<(f64, Method, Vec<u8>, Scales)> = None;
    for method in Method::ALL {
        let scales = Scales {
            // i16 has resolution to spare: clip at 1.25 × the largest residual seen.
            resid: 1.25 * resid_max / 32767.0,
            sites: rec.sites.iter().filter(|(k, _)| *k != "resid").map(|(k, v)| (k.clone(), method.clip(v) / 127.0)).collect(),
        };
        let blob = encode_typed(&meta, &quantise(&tensors, &meta, &scales, Some(&means))?)?;
        let d = evaluate(&blob)?;
        let score = d.translation_mean_m / meta.norm.range_scale_m as f64 + d.rotation_mean_deg.to_radians() + d.raw_mean_max_abs;
        if best.as_ref().is_none_or(|b| score < b.0) {
            best = Some((score, method, blob, scales));
        }
        results.push(MethodResult { method, held_out: d });
    }
    let (_, chosen, blob, scales) = best.ok_or_else(|| anyhow!("no method"))?;
    // Evidence for the bias correction: the chosen ranges without it.
    let without_bias_correction = evaluate(&encode_typed(&meta, &quantise(&tensors, &meta, &scales, None)?)?)?;
    let report = CalibrationReport {
        calibration_frames: calib.len(),
        held_out_frames: held.len(),
        methods: results,
        chosen,
        without_bias_correction,
        scales,
        int8_run_state_bytes: if crop { Int8CropRunState::BYTES } else { Int8RunState::BYTES },
        blob_bytes: blob.len(),
    };
    Ok((blob, report))
}
