//! The Rust engines of the side-by-side latency comparison, behind a line protocol
//! so that `benches/compare_peers.py` can interleave them with ONNX Runtime and PyTorch,
//! which run in the Python driver process.
//!
//! ```text
//! tmf-peers --blob-f32 B.f32.postcard [--blob-int8 B.int8.postcard] --onnx M.onnx --inputs TIER1.safetensors
//! ```
//!
//! On start it loads every engine and prints `ready ENGINE...`. Then, per line on stdin:
//! - `run ENGINE N`: N single-frame inferences over the golden inputs in order (case
//!   `i mod cases`); prints the N wall-clock times in nanoseconds on one line;
//! - `outputs ENGINE`: prints the 11 raw head outputs (translation 3, rotation 4, pointing 4)
//!   of every case on one line, so the driver can check that all engines run the same model;
//! - `kernels`: prints the crate's kernel tier (`tmf_nostd::dispatch::kernel_tier`: the run-time
//!   selection of a default build, `TMF_KERNELS` to force one).
//!
//! Every engine is single-threaded: the crate by construction, tract by its default
//! executor (`Executor::SingleThread`; the multithreaded one is behind a feature not enabled
//! here). Errors go to stderr with context and exit non-zero.

use anyhow::{anyhow, bail, Context, Result};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;
use tract_onnx::prelude::*;

const SIDE: usize = tmf_nostd::IMAGE;
const PIXELS: usize = tmf_nostd::PIXELS;

/// One golden input, in both the crate's and the ONNX graph's representation.
struct Case {
    visible: Box<[u8; PIXELS]>,
    thermal: Box<[u16; PIXELS]>,
    range_m: Option<f32>,
    /// `visible`, `thermal` (as int32 counts), `range_m`, `range_present`, batch 1. The
    /// tensors are built once: building them is input marshalling, not inference, and the
    /// crate's Frame borrows its images for free.
    tract_inputs: TVec<TValue>,
}

fn read_cases(path: &Path) -> Result<Vec<Case>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read inputs {}", path.display()))?;
    let st = safetensors::SafeTensors::deserialize(&bytes).with_context(|| format!("{} is not safetensors", path.display()))?;
    let get = |name: &str| st.tensor(name).map_err(|e| anyhow!("{}: no tensor `{name}` ({e})", path.display()));
    let (vis, tir, range, present) = (get("visible")?, get("thermal")?, get("range_m")?, get("range_present")?);
    let n = range.shape().first().copied().ok_or_else(|| anyhow!("{}: `range_m` has no rows", path.display()))?;
    if vis.data().len() != n * PIXELS || tir.data().len() != n * PIXELS * 2 || present.data().len() != n {
        bail!("{}: expected {n} cases of {SIDE}x{SIDE} u8 visible and u16 thermal images", path.display());
    }
    let mut cases = Vec::with_capacity(n);
    for i in 0..n {
        let visible: Box<[u8; PIXELS]> = vis.data()[i * PIXELS..(i + 1) * PIXELS].to_vec().into_boxed_slice().try_into().map_err(|_| anyhow!("size"))?;
        let thermal: Vec<u16> =
            tir.data()[i * PIXELS * 2..(i + 1) * PIXELS * 2].chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
        let thermal: Box<[u16; PIXELS]> = thermal.into_boxed_slice().try_into().map_err(|_| anyhow!("size"))?;
        let r = range.data()[i * 4..i * 4 + 4].try_into().map(f32::from_le_bytes)?;
        let is_present = present.data()[i] != 0;
        let tract_inputs = tvec![
            tract_ndarray::Array3::from_shape_vec((1, SIDE, SIDE), visible.to_vec())?.into_tensor().into_tvalue(),
            tract_ndarray::Array3::from_shape_vec((1, SIDE, SIDE), thermal.iter().map(|&c| c as i32).collect())?
                .into_tensor()
                .into_tvalue(),
            tensor1(&[r]).into_tvalue(),
            tensor1(&[is_present]).into_tvalue(),
        ];
        cases.push(Case { visible, thermal, range_m: is_present.then_some(r), tract_inputs });
    }
    Ok(cases)
}

/// A 16-byte-aligned copy of a blob file (the flight crate views tensors in place).
fn read_aligned(path: &Path) -> Result<&'static [u8]> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read blob {}", path.display()))?;
    let mut words = vec![0u128; bytes.len().div_ceil(16)];
    bytemuck::cast_slice_mut::<u128, u8>(&mut words)[..bytes.len()].copy_from_slice(&bytes);
    // Leaked on purpose: the models borrow the blob for the life of the process.
    Ok(&bytemuck::cast_slice::<u128, u8>(Vec::leak(words))[..bytes.len()])
}

type Outputs = [f32; 11];

trait Engine {
    fn infer(&mut self, case: &Case) -> Result<Outputs>;
}

fn flatten(h: &tmf_nostd::HeadOutputs) -> Outputs {
    let mut o = [0.0; 11];
    o[..3].copy_from_slice(&h.translation);
    o[3..7].copy_from_slice(&h.rotation);
    o[7..].copy_from_slice(&h.pointing);
    o
}

struct CrateF32 {
    model: tmf_nostd::Model<'static>,
    state: Box<tmf_nostd::RunState>,
}

impl Engine for CrateF32 {
    fn infer(&mut self, c: &Case) -> Result<Outputs> {
        let frame = tmf_nostd::Frame { visible: &c.visible, thermal: &c.thermal, range_m: c.range_m };
        Ok(flatten(&self.model.infer(&mut self.state, std::hint::black_box(&frame)).raw))
    }
}

struct CrateInt8 {
    model: tmf_nostd::Int8Model<'static>,
    state: Box<tmf_nostd::Int8RunState>,
}

impl Engine for CrateInt8 {
    fn infer(&mut self, c: &Case) -> Result<Outputs> {
        let frame = tmf_nostd::Frame { visible: &c.visible, thermal: &c.thermal, range_m: c.range_m };
        Ok(flatten(&self.model.infer(&mut self.state, std::hint::black_box(&frame)).raw))
    }
}

struct Tract {
    state: TypedSimpleState,
}

impl Engine for Tract {
    fn infer(&mut self, c: &Case) -> Result<Outputs> {
        // Cloning a TVec of TValues clones reference-counted handles, not image data.
        let out = self.state.run(c.tract_inputs.clone())?;
        let mut o = [0.0; 11];
        let mut at = 0;
        for t in out.iter() {
            let view = t.to_plain_array_view::<f32>()?;
            let v = view.as_slice().ok_or_else(|| anyhow!("tract: output is not contiguous"))?;
            o.get_mut(at..at + v.len()).ok_or_else(|| anyhow!("tract: unexpected output sizes"))?.copy_from_slice(v);
            at += v.len();
        }
        if at != 11 {
            bail!("tract: outputs hold {at} values, expected 3 + 4 + 4");
        }
        Ok(o)
    }
}

fn tract_engine(onnx: &Path) -> Result<Tract> {
    let model = tract_onnx::onnx()
        .model_for_path(onnx)
        .with_context(|| format!("tract cannot load {}", onnx.display()))?
        // Batch 1, as the crate runs: fixing the symbolic batch lets tract plan static shapes.
        .with_input_fact(0, u8::fact([1, SIDE, SIDE]).into())?
        .with_input_fact(1, i32::fact([1, SIDE, SIDE]).into())?
        .with_input_fact(2, f32::fact([1]).into())?
        .with_input_fact(3, bool::fact([1]).into())?
        .into_optimized()
        .context("tract cannot optimise the model")?
        .into_runnable()?;
    Ok(Tract { state: model.spawn()? })
}

struct Args {
    blob_f32: PathBuf,
    blob_int8: Option<PathBuf>,
    onnx: PathBuf,
    inputs: PathBuf,
}

fn args() -> Result<Args> {
    let usage = "usage: tmf-peers --blob-f32 B --onnx M.onnx --inputs TIER1.safetensors [--blob-int8 B]";
    let (mut blob_f32, mut blob_int8, mut onnx, mut inputs) = (None, None, None, None);
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let value = it.next().map(PathBuf::from).ok_or_else(|| anyhow!("{flag} needs a value; {usage}"))?;
        match flag.as_str() {
            "--blob-f32" => blob_f32 = Some(value),
            "--blob-int8" => blob_int8 = Some(value),
            "--onnx" => onnx = Some(value),
            "--inputs" => inputs = Some(value),
            other => bail!("unknown flag {other}; {usage}"),
        }
    }
    Ok(Args {
        blob_f32: blob_f32.ok_or_else(|| anyhow!("--blob-f32 is required; {usage}"))?,
        blob_int8,
        onnx: onnx.ok_or_else(|| anyhow!("--onnx is required; {usage}"))?,
        inputs: inputs.ok_or_else(|| anyhow!("--inputs is required; {usage}"))?,
    })
}

fn engines(a: &Args) -> Result<Vec<(&'static str, Box<dyn Engine>)>> {
    let mut out: Vec<(&'static str, Box<dyn Engine>)> = Vec::new();
    let blob = read_aligned(&a.blob_f32)?;
    let model = tmf_nostd::Model::new_checked(blob).map_err(|e| anyhow!("{}: {e}", a.blob_f32.display()))?;
    out.push(("crate-f32", Box::new(CrateF32 { model, state: Box::new(tmf_nostd::RunState::new()) })));
    match &a.blob_int8 {
        Some(path) => {
            let model = tmf_nostd::Int8Model::new_checked(read_aligned(path)?).map_err(|e| anyhow!("{}: {e}", path.display()))?;
            out.push(("crate-int8", Box::new(CrateInt8 { model, state: Box::new(tmf_nostd::Int8RunState::new()) })));
        }
        None => {}
    }
    out.push(("tract-f32", Box::new(tract_engine(&a.onnx)?)));
    Ok(out)
}

fn serve() -> Result<()> {
    let a = args()?;
    let cases = read_cases(&a.inputs)?;
    if cases.is_empty() {
        bail!("{}: no cases", a.inputs.display());
    }
    let mut engines = engines(&a)?;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let names: Vec<&str> = engines.iter().map(|(n, _)| *n).collect();
    writeln!(out, "ready {}", names.join(" "))?;
    out.flush()?;
    for line in std::io::stdin().lock().lines() {
        let line = line?;
        let words: Vec<&str> = line.split_whitespace().collect();
        let find = |name: &str, engines: &mut Vec<(&'static str, Box<dyn Engine>)>| {
            engines.iter().position(|(n, _)| *n == name).ok_or_else(|| anyhow!("unknown engine `{name}` (have: {})", names.join(", ")))
        };
        match words.as_slice() {
            ["run", name, n] => {
                let n: usize = n.parse().with_context(|| format!("bad iteration count `{n}`"))?;
                let ix = find(name, &mut engines)?;
                let engine = &mut engines[ix].1;
                let mut times = Vec::with_capacity(n);
                for i in 0..n {
                    let case = &cases[i % cases.len()];
                    let t0 = Instant::now();
                    let o = engine.infer(case)?;
                    times.push(t0.elapsed().as_nanos());
                    std::hint::black_box(o);
                }
                let line: Vec<String> = times.iter().map(|t| t.to_string()).collect();
                writeln!(out, "{}", line.join(" "))?;
            }
            ["outputs", name] => {
                let ix = find(name, &mut engines)?;
                let mut vals = Vec::with_capacity(cases.len() * 11);
                for case in &cases {
                    vals.extend(engines[ix].1.infer(case)?.iter().map(|v| format!("{v:e}")));
                }
                writeln!(out, "{}", vals.join(" "))?;
            }
            ["kernels"] => writeln!(out, "{}", tmf_nostd::dispatch::kernel_tier().name())?,
            [] => continue,
            _ => bail!("bad command `{line}` (expected `run ENGINE N`, `outputs ENGINE` or `kernels`)"),
        }
        out.flush()?;
    }
    Ok(())
}

fn main() {
    if let Err(e) = serve() {
        eprintln!("tmf-peers: {e:#}");
        std::process::exit(1);
    }
}
