//! Criterion benches of where a forward pass spends its time, single-threaded: the crate's own
//! pass, timed stage by stage through its probe (`tmf_nostd::probe`: each `Stage` it enters closes
//! the previous one), for the full-frame fusion and visual networks and the crop pose network, f32
//! and int8; and single kernel calls at the model's shapes (`kernel/*`).
//!
//! Each `pass/NET` bench runs whole passes; criterion times the pass (the probe's `Embed` to
//! `End`), and the stages' shares of that time, over every pass criterion ran, are printed after
//! it and written to `target/criterion/stages.json`:
//!
//! `pass = embed + layers (LAYERS − 1 of them) + last_layer (CLS query only) + heads + decode`
//!
//! Inputs: tier-1 golden case 11 (full frame; an ordinary frame with a range) and the first crop
//! golden case, on the fixture random-init blobs.
//!
//! Run: `nice -n 19 cargo bench --bench stages` (see docs/perf/README.md).

use criterion::{criterion_group, criterion_main, Criterion};
use std::collections::BTreeMap;
use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::{crop_golden_window, CropTier1, Tier1};
use tmf_nostd::config::{DIM, LAYERS, MAX_TOKENS, MLP_HIDDEN, PATCH_DIM, HEAD_DIM};
use tmf_nostd::int8::crop::{Int8CropModel, Int8CropRunState};
use tmf_nostd::kernels::{dot, gelu, layer_norm, linear, softmax_rows, TOKEN_BLOCK};
use tmf_nostd::pnp::PinholeCamera;
use tmf_nostd::probe::{Probe, Stage};
use tmf_nostd::{CropModel, CropRunState, Frame, Int8Model, Int8RunState, Model, RunState, IMAGE};

/// The stage names of the report, in pass order.
const STAGES: [&str; 5] = ["embed", "layers", "last_layer", "heads", "decode"];

fn stage_name(stage: Stage) -> &'static str {
    match stage {
        Stage::Embed => STAGES[0],
        Stage::Layer(l) if l + 1 < LAYERS => STAGES[1],
        Stage::Layer(_) => STAGES[2],
        Stage::Heads => STAGES[3],
        _ => STAGES[4],
    }
}

/// A probe that adds up the time spent in each stage.
#[derive(Default)]
struct StageClock {
    current: Option<(Stage, Instant)>,
    spent: BTreeMap<&'static str, Duration>,
    passes: u64,
}

impl Probe for StageClock {
    fn stage(&mut self, stage: Stage) {
        let now = Instant::now();
        if let Some((open, since)) = self.current.take() {
            *self.spent.entry(stage_name(open)).or_default() += now - since;
        }
        match stage {
            Stage::End => self.passes += 1,
            _ => self.current = Some((stage, now)),
        }
    }
}

impl StageClock {
    fn total(&self) -> Duration {
        self.spent.values().sum()
    }
}

/// One network's stage profile in `stages.json`.
struct Profile {
    passes: u64,
    /// Mean µs per pass.
    pass_us: f64,
    /// Mean µs per pass of each stage (`layers`: all LAYERS − 1 of them).
    stage_us: BTreeMap<&'static str, f64>,
    /// Each stage's share of the pass.
    share: BTreeMap<&'static str, f64>,
}

fn profile(clock: &StageClock) -> Profile {
    let n = clock.passes.max(1) as f64;
    let us = |d: &Duration| d.as_secs_f64() * 1e6 / n;
    let total = clock.total();
    Profile {
        passes: clock.passes,
        pass_us: us(&total),
        stage_us: clock.spent.iter().map(|(k, d)| (*k, us(d))).collect(),
        share: clock.spent.iter().map(|(k, d)| (*k, d.as_secs_f64() / total.as_secs_f64().max(f64::MIN_POSITIVE))).collect(),
    }
}

fn read(root: &Path, rel: &str) -> AlignedBytes {
    AlignedBytes::read(&root.join(rel)).unwrap_or_else(|e| panic!("bench input missing: {e:#}"))
}

fn stages(c: &mut Criterion) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut report = BTreeMap::new();
    // `pass` runs one probed pass; the closure keeps each network's own run state.
    let mut bench = |name: String, pass: &mut dyn FnMut(&mut StageClock)| {
        let mut clock = StageClock::default();
        // The probe's contract, checked before timing: every stage of the pass was entered.
        pass(&mut clock);
        assert_eq!(clock.passes, 1, "{name}: the pass did not reach Stage::End");
        assert!(STAGES.iter().all(|s| clock.spent.contains_key(s)), "{name}: stages seen {:?}", clock.spent.keys());
        let mut clock = StageClock::default();
        c.bench_function(&format!("pass/{name}"), |b| {
            b.iter_custom(|iters| {
                let before = clock.total();
                for _ in 0..iters {
                    pass(&mut clock);
                }
                clock.total() - before
            })
        });
        if clock.passes == 0 {
            return; // filtered out on the command line
        }
        let p = profile(&clock);
        let shares: Vec<String> = STAGES.iter().map(|s| format!("{s} {:.1} %", 100.0 * p.share.get(s).copied().unwrap_or(0.0))).collect();
        println!("pass/{name}: {:.1} µs over {} passes; {}", p.pass_us, p.passes, shares.join(", "));
        report.insert(name, serde_json::json!({ "passes": p.passes, "pass_us": p.pass_us, "stage_us": p.stage_us, "share": p.share }));
    };
    for set in ["fusion", "visual"] {
        let tier1 = Tier1::read(&root.join(format!("fixtures/tier1/{set}.safetensors"))).unwrap_or_else(|e| panic!("{e:#}"));
        let case = &tier1.cases[11];
        let frame = Frame { visible: &case.visible, thermal: &case.thermal, range_m: case.range_m };
        let blob = read(&root, &format!("fixtures/blobs/{set}-random.f32.postcard"));
        let model = Model::new_checked(blob.as_bytes()).unwrap_or_else(|e| panic!("{set} f32: {e}"));
        let mut state = Box::new(RunState::new());
        bench(format!("{set}/f32"), &mut |clock| {
            black_box(model.infer_probed(&mut state, black_box(&frame), clock));
        });
        let blob = read(&root, &format!("fixtures/blobs/{set}-random.int8.postcard"));
        let model = Int8Model::new_checked(blob.as_bytes()).unwrap_or_else(|e| panic!("{set} int8: {e}"));
        let mut state = Box::new(Int8RunState::new());
        bench(format!("{set}/int8"), &mut |clock| {
            black_box(model.infer_probed(&mut state, black_box(&frame), clock));
        });
    }
    let tier1 = CropTier1::read(&root.join("fixtures/tier1/crop-fusion.safetensors")).unwrap_or_else(|e| panic!("{e:#}"));
    let case = &tier1.cases[0];
    let frame = Frame { visible: &case.visible, thermal: &case.thermal, range_m: case.range_m };
    let camera = PinholeCamera::crop(&crop_golden_window(), IMAGE as u32);
    let blob = read(&root, "fixtures/blobs/crop-fusion-random.f32.postcard");
    let model = CropModel::new_checked(blob.as_bytes()).unwrap_or_else(|e| panic!("crop-fusion f32: {e}"));
    let mut state = Box::new(CropRunState::new());
    bench("crop-fusion/f32".into(), &mut |clock| {
        black_box(model.infer_probed(&mut state, black_box(&frame), &camera, clock));
    });
    let blob = read(&root, "fixtures/blobs/crop-fusion-random.int8.postcard");
    let model = Int8CropModel::new_checked(blob.as_bytes()).unwrap_or_else(|e| panic!("crop-fusion int8: {e}"));
    let mut state = Box::new(Int8CropRunState::new());
    bench("crop-fusion/int8".into(), &mut |clock| {
        black_box(model.infer_probed(&mut state, black_box(&frame), &camera, clock));
    });
    if report.is_empty() {
        return;
    }
    let out = root.join("target/criterion/stages.json");
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    }
    std::fs::write(&out, serde_json::to_string_pretty(&report).unwrap_or_default()).unwrap_or_else(|e| panic!("{}: {e}", out.display()));
}

/// Single kernel calls at the model's shapes: the per-token cost inside each stage.
fn kernels(c: &mut Criterion) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let blob = read(&root, "fixtures/blobs/fusion-random.f32.postcard");
    let model = Model::new_checked(blob.as_bytes()).unwrap_or_else(|e| panic!("fusion f32: {e}"));
    let w = model.weights();
    let layer = &w.layers[0];
    let eps = model.normalisation().layernorm_eps;
    let x: [f32; DIM] = std::array::from_fn(|i| (i as f32 * 0.37).sin());
    let xp: [f32; PATCH_DIM] = std::array::from_fn(|i| (i as f32 * 0.11).cos());
    let xh: [f32; MLP_HIDDEN] = std::array::from_fn(|i| (i as f32 * 0.23).sin() * 2.0);
    let mut y = [0.0f32; DIM];
    let mut yh = [0.0f32; MLP_HIDDEN];
    let mut g = c.benchmark_group("kernel");
    g.bench_function("linear_256x64_patch", |b| b.iter(|| linear(&w.visible, black_box(&xp), &mut y)));
    g.bench_function("linear_64x64_qkvo", |b| b.iter(|| linear(&layer.q, black_box(&x), &mut y)));
    g.bench_function("linear_64x256_fc1", |b| b.iter(|| linear(&layer.fc1, black_box(&x), &mut yh)));
    g.bench_function("linear_256x64_fc2", |b| b.iter(|| linear(&layer.fc2, black_box(&xh), &mut y)));
    g.bench_function("layer_norm_64", |b| b.iter(|| layer_norm(&layer.ln1, eps, black_box(&x), &mut y)));
    g.bench_function("gelu_256", |b| {
        b.iter(|| {
            yh = xh;
            gelu(black_box(&mut yh))
        })
    });
    let block: [[f32; MAX_TOKENS]; TOKEN_BLOCK] = std::array::from_fn(|r| std::array::from_fn(|i| ((i + r) as f32 * 0.7).sin() * 3.0));
    let mut rs = block;
    g.bench_function("softmax_130x4", |b| {
        b.iter(|| {
            rs = block;
            softmax_rows(black_box(&mut rs), MAX_TOKENS)
        })
    });
    g.bench_function("dot_16", |b| b.iter(|| dot(black_box(&x[..HEAD_DIM]), black_box(&x[HEAD_DIM..2 * HEAD_DIM]))));
    g.finish();
}

criterion_group!(benches, stages, kernels);
criterion_main!(benches);
