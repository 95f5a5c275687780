//! Criterion benches of the stages of the f32 forward pass, single-threaded, rebuilt from the
//! flight crate's public API (`tmf_nostd::kernels` and the typed views of `model.weights()`),
//! in the same loop structure and operation order as `tmf-nostd/src/model.rs`.
//!
//! Why rebuild rather than call into the crate: the crate exposes only the whole forward pass
//! (its run state is private, by design), and a profile needs to know where that pass
//! spends its time. The stages here add up to one forward pass:
//!
//! `forward ≈ tokenise + (LAYERS − 1) × (attention + mlp) + last_layer + heads`
//!
//! Before timing, the stages run once in order and must give the crate's output bits (so this
//! copy cannot drift from `tmf-nostd/src/model.rs` unnoticed; CI runs that check through
//! `cargo bench --bench stages -- --test`). `kernel/*` benches time single kernel calls at the
//! shapes the model uses (what one token costs in each stage).
//!
//! Run: `nice -n 19 cargo bench --bench stages` (see docs/perf/README.md).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use std::hint::black_box;
use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::Tier1;
use tmf_nostd::config::{
    DIM, FOURIER, FOURIER_FEATURES, GRID, HEAD_DIM, HEAD_HIDDEN, IMAGE, LAYERS, MAX_TOKENS, MLP_HIDDEN, PATCH,
    PATCHES, PATCH_DIM, RANGE_HIDDEN,
};
use tmf_nostd::kernels::{add_assign, attention_context_rows, attention_scores_rows, dot, gelu, layer_norm, layer_norm_rows, linear, linear_rows, softmax_rows, store_key_column, TOKEN_BLOCK};
use tmf_nostd::weights::{Head, Layer, Linear};
use tmf_nostd::{Frame, Model, PIXELS};

/// `1 / √HEAD_DIM`, as the crate scales queries (exactly 0.25 for HEAD_DIM = 16).
const SCALE: f32 = 0.25;
const _: () = assert!(HEAD_DIM == 16, "SCALE above assumes HEAD_DIM = 16");

/// The same working memory as `tmf_nostd::RunState` (whose fields are private to the crate):
/// per-token working rows for blocks of `TOKEN_BLOCK` tokens.
struct Scratch {
    x: [[f32; DIM]; MAX_TOKENS],
    kt: [[f32; MAX_TOKENS]; DIM],
    v: [[f32; DIM]; MAX_TOKENS],
    scores: [[f32; MAX_TOKENS]; TOKEN_BLOCK],
    patch: [[f32; PATCH_DIM]; TOKEN_BLOCK],
    h: [[f32; DIM]; TOKEN_BLOCK],
    q: [[f32; DIM]; TOKEN_BLOCK],
    ctx: [[f32; DIM]; TOKEN_BLOCK],
    proj: [[f32; DIM]; TOKEN_BLOCK],
    hidden: [[f32; MLP_HIDDEN]; TOKEN_BLOCK],
    gamma: [f32; FOURIER_FEATURES],
    small: [f32; RANGE_HIDDEN],
}

impl Scratch {
    fn new() -> Box<Self> {
        Box::new(Scratch {
            x: [[0.0; DIM]; MAX_TOKENS],
            kt: [[0.0; MAX_TOKENS]; DIM],
            v: [[0.0; DIM]; MAX_TOKENS],
            scores: [[0.0; MAX_TOKENS]; TOKEN_BLOCK],
            patch: [[0.0; PATCH_DIM]; TOKEN_BLOCK],
            h: [[0.0; DIM]; TOKEN_BLOCK],
            q: [[0.0; DIM]; TOKEN_BLOCK],
            ctx: [[0.0; DIM]; TOKEN_BLOCK],
            proj: [[0.0; DIM]; TOKEN_BLOCK],
            hidden: [[0.0; MLP_HIDDEN]; TOKEN_BLOCK],
            gamma: [0.0; FOURIER_FEATURES],
            small: [0.0; RANGE_HIDDEN],
        })
    }
}

/// `f::<TOKEN_BLOCK>(start)` for every whole block of `TOKEN_BLOCK` rows in `0..n`, `f::<1>(i)` for the rest:
/// the crate's blocking.
macro_rules! in_blocks {
    ($n:expr, $f:ident($($arg:expr),*)) => {
        for start in (0..$n).step_by(TOKEN_BLOCK) {
            if start + TOKEN_BLOCK <= $n {
                $f::<TOKEN_BLOCK>($($arg,)* start);
            } else {
                for i in start..$n {
                    $f::<1>($($arg,)* i);
                }
            }
        }
    };
}

/// The first `R` rows of a block buffer.
fn rows<T, const R: usize>(b: &mut [T; TOKEN_BLOCK]) -> &mut [T; R] {
    b.first_chunk_mut::<R>().expect("R <= TOKEN_BLOCK")
}

/// Rows `start .. start + R` of a token table.
fn tokens_at<T, const R: usize>(t: &mut [T], start: usize) -> &mut [T; R] {
    (&mut t[start..start + R]).try_into().expect("R rows")
}

fn gather_patch<T: Copy>(patch: &mut [f32; PATCH_DIM], image: &[T; PIXELS], index: usize, pixel: impl Fn(T) -> f32) {
    let (gy, gx) = (index / GRID, index % GRID);
    for (dy, row) in patch.chunks_exact_mut(PATCH).enumerate() {
        let start = (gy * PATCH + dy) * IMAGE + gx * PATCH;
        for (out, &p) in row.iter_mut().zip(&image[start..start + PATCH]) {
            *out = pixel(p);
        }
    }
}

/// Stage 1: `[CLS, T_v, (T_t, T_r)]` with positional and modality embeddings.
fn tokenise(model: &Model<'_>, s: &mut Scratch, frame: &Frame<'_>) {
    let w = model.weights();
    let n = model.normalisation();
    s.x[0] = *w.cls;
    add_assign(&mut s.x[0], &w.pos[0]);
    add_assign(&mut s.x[0], &w.modality[0]);
    // Image tokens TOKEN_BLOCK patches at a time (PATCHES is a multiple of TOKEN_BLOCK).
    let embed = |proj: &Linear<'_, PATCH_DIM, DIM>, patch: &[[f32; PATCH_DIM]; TOKEN_BLOCK], x: &mut [[f32; DIM]], first: usize, m: usize| {
        linear_rows(proj, patch, tokens_at(x, first));
        for r in 0..TOKEN_BLOCK {
            add_assign(&mut x[first + r], &w.pos[first + r]);
            add_assign(&mut x[first + r], &w.modality[m]);
        }
    };
    for b in (0..PATCHES).step_by(TOKEN_BLOCK) {
        for r in 0..TOKEN_BLOCK {
            gather_patch(&mut s.patch[r], frame.visible, b + r, |v| (v as f32 / 255.0 - n.visible_mean) / n.visible_std);
        }
        embed(&w.visible, &s.patch, &mut s.x, 1 + b, 1);
    }
    let Some(fusion) = &w.fusion else { return };
    for b in (0..PATCHES).step_by(TOKEN_BLOCK) {
        for r in 0..TOKEN_BLOCK {
            gather_patch(&mut s.patch[r], frame.thermal, b + r, |c| (c as f32 / n.thermal_full_scale - n.thermal_mean) / n.thermal_std);
        }
        embed(&fusion.thermal, &s.patch, &mut s.x, 1 + PATCHES + b, 2);
    }
    let slot = 1 + 2 * PATCHES;
    let x = &mut s.x[slot];
    match frame.range_m {
        Some(r) => {
            let r = r / n.range_scale_m;
            let (cos, sin) = s.gamma.split_at_mut(FOURIER);
            for ((b, c), si) in fusion.range.b.iter().zip(cos.iter_mut()).zip(sin.iter_mut()) {
                let arg = core::f32::consts::TAU * b * r;
                *c = libm::cosf(arg);
                *si = libm::sinf(arg);
            }
            linear(&fusion.range.fc1, &s.gamma, &mut s.small);
            gelu(&mut s.small);
            linear(&fusion.range.fc2, &s.small, x);
        }
        None => *x = *fusion.range.null,
    }
    add_assign(x, &w.pos[slot]);
    add_assign(x, &w.modality[3]);
}

/// LN1 and the K, V projections of every token (the part of attention that is linear in N).
fn attention_kv(layer: &Layer<'_>, eps: f32, s: &mut Scratch, tokens: usize) {
    in_blocks!(tokens, kv_block(layer, eps, s));
}

fn kv_block<const R: usize>(layer: &Layer<'_>, eps: f32, s: &mut Scratch, start: usize) {
    let (h, proj) = (rows::<_, R>(&mut s.h), rows::<_, R>(&mut s.proj));
    layer_norm_rows(&layer.ln1, eps, s.x[start..start + R].try_into().expect("R rows"), h);
    linear_rows(&layer.k, h, proj);
    for (r, pr) in proj.iter().enumerate() {
        store_key_column(&mut s.kt, start + r, pr);
    }
    linear_rows(&layer.v, h, tokens_at(&mut s.v, start));
}

/// Attention for the first `queries` tokens, given K and V: LN1, Q, scores, softmax,
/// weighted values, output projection, residual (the part that is quadratic in N). The crate
/// runs this and [`mlp`] block by block; splitting them changes no value (each token's MLP
/// reads only its own row).
fn attention_queries(layer: &Layer<'_>, eps: f32, s: &mut Scratch, tokens: usize, queries: usize) {
    in_blocks!(queries, query_block(layer, eps, s, tokens));
}

fn query_block<const R: usize>(layer: &Layer<'_>, eps: f32, s: &mut Scratch, tokens: usize, start: usize) {
    let Scratch { x, kt, v, scores, h, q, ctx, proj, .. } = s;
    let (h, q, ctx, proj) = (rows::<_, R>(h), rows::<_, R>(q), rows::<_, R>(ctx), rows::<_, R>(proj));
    layer_norm_rows(&layer.ln1, eps, x[start..start + R].try_into().expect("R rows"), h);
    linear_rows(&layer.q, h, q);
    let (kt_heads, _) = kt.as_chunks::<HEAD_DIM>();
    let scores = rows::<_, R>(scores);
    for (head, kh) in kt_heads.iter().enumerate() {
        let cols = head * HEAD_DIM..(head + 1) * HEAD_DIM;
        let qh: [[f32; HEAD_DIM]; R] = std::array::from_fn(|r| q[r][cols.clone()].try_into().expect("one head"));
        attention_scores_rows(&qh, kh, SCALE, scores, tokens);
        softmax_rows(scores, tokens);
        for (r, ch) in attention_context_rows(scores, tokens, v, head).iter().enumerate() {
            ctx[r][cols.clone()].copy_from_slice(ch);
        }
    }
    linear_rows(&layer.out, ctx, proj);
    for r in 0..R {
        add_assign(&mut x[start + r], &proj[r]);
    }
}

/// The MLP sub-layer for the first `queries` tokens: LN2, fc1, GELU, fc2, residual.
fn mlp(layer: &Layer<'_>, eps: f32, s: &mut Scratch, queries: usize) {
    in_blocks!(queries, mlp_block(layer, eps, s));
}

fn mlp_block<const R: usize>(layer: &Layer<'_>, eps: f32, s: &mut Scratch, start: usize) {
    let Scratch { x, h, hidden, proj, .. } = s;
    let (h, hidden, proj) = (rows::<_, R>(h), rows::<_, R>(hidden), rows::<_, R>(proj));
    layer_norm_rows(&layer.ln2, eps, x[start..start + R].try_into().expect("R rows"), h);
    linear_rows(&layer.fc1, h, hidden);
    for hr in hidden.iter_mut() {
        gelu(hr);
    }
    linear_rows(&layer.fc2, hidden, proj);
    for r in 0..R {
        add_assign(&mut x[start + r], &proj[r]);
    }
}

fn head<const K: usize>(h: &Head<'_, K>, cls: &[f32; DIM], hidden: &mut [f32; HEAD_HIDDEN]) -> [f32; K] {
    let mut out = [0.0; K];
    linear(&h.fc1, cls, hidden);
    gelu(hidden);
    linear(&h.fc2, hidden, &mut out);
    out
}

/// Final norm of CLS and the three heads (raw outputs; the quaternion normalisation is a few
/// dozen flops and is left to the full-forward bench).
fn heads(model: &Model<'_>, s: &mut Scratch) -> ([f32; 3], [f32; 4], [f32; 4]) {
    let w = model.weights();
    layer_norm(&w.norm, model.normalisation().layernorm_eps, &s.x[0], &mut s.h[0]);
    let h = &s.h[0];
    (head(&w.translation, h, &mut s.small), head(&w.rotation, h, &mut s.small), head(&w.pointing, h, &mut s.small))
}

struct Loaded {
    name: &'static str,
    // Kept alive for `model`, which borrows it.
    _blob: &'static AlignedBytes,
    model: Model<'static>,
    tier1: Tier1,
}

fn load(set: &'static str) -> Loaded {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let path = root.join(format!("fixtures/blobs/{set}-random.f32.postcard"));
    let blob: &'static AlignedBytes =
        Box::leak(Box::new(AlignedBytes::read(&path).unwrap_or_else(|e| panic!("bench input missing: {e:#}"))));
    let model = Model::new_checked(blob.as_bytes()).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let tier1 = Tier1::read(&root.join(format!("fixtures/tier1/{set}.safetensors"))).unwrap_or_else(|e| panic!("{e:#}"));
    Loaded { name: set, _blob: blob, model, tier1 }
}

fn stages(c: &mut Criterion) {
    for m in [load("fusion"), load("visual")] {
        // Case 11 as in benches/forward.rs: an ordinary frame with a range return.
        let case = &m.tier1.cases[11];
        let frame = Frame { visible: &case.visible, thermal: &case.thermal, range_m: case.range_m };
        let tokens = m.model.modalities().tokens();
        let eps = m.model.normalisation().layernorm_eps;
        let layers = &m.model.weights().layers;
        let mut s = Scratch::new();
        // The stages are a faithful copy only if, run in order, they give the crate's bits.
        tokenise(&m.model, &mut s, &frame);
        for (l, layer) in layers.iter().enumerate() {
            let queries = if l + 1 == LAYERS { 1 } else { tokens };
            attention_kv(layer, eps, &mut s, tokens);
            attention_queries(layer, eps, &mut s, tokens, queries);
            mlp(layer, eps, &mut s, queries);
        }
        let (t, r, p) = heads(&m.model, &mut s);
        let mut state = Box::new(tmf_nostd::RunState::new());
        let raw = m.model.infer(&mut state, &frame).raw;
        assert_eq!(
            (t.map(f32::to_bits), r.map(f32::to_bits), p.map(f32::to_bits)),
            (raw.translation.map(f32::to_bits), raw.rotation.map(f32::to_bits), raw.pointing.map(f32::to_bits)),
            "{}: the stage copy has drifted from tmf-nostd/src/model.rs",
            m.name
        );
        // Realistic activations for the encoder stages: the frame's own tokens.
        tokenise(&m.model, &mut s, &frame);
        let x0 = s.x;

        let mut g = c.benchmark_group("stage");
        g.bench_function(BenchmarkId::new("tokenise", m.name), |b| b.iter(|| tokenise(&m.model, &mut s, black_box(&frame))));
        // Each encoder bench restores the residual stream first so every iteration sees the
        // same values (a 33 KB copy, ~2 µs: a few % of attention_kv, < 1 % of the others).
        g.bench_function(BenchmarkId::new("attention_kv", m.name), |b| {
            b.iter(|| {
                s.x = x0;
                attention_kv(&layers[0], eps, &mut s, tokens)
            })
        });
        g.bench_function(BenchmarkId::new("attention", m.name), |b| {
            b.iter(|| {
                s.x = x0;
                attention_kv(&layers[0], eps, &mut s, tokens);
                attention_queries(&layers[0], eps, &mut s, tokens, tokens)
            })
        });
        g.bench_function(BenchmarkId::new("mlp", m.name), |b| {
            b.iter(|| {
                s.x = x0;
                mlp(&layers[0], eps, &mut s, tokens)
            })
        });
        g.bench_function(BenchmarkId::new("last_layer", m.name), |b| {
            b.iter(|| {
                s.x = x0;
                attention_kv(&layers[LAYERS - 1], eps, &mut s, tokens);
                attention_queries(&layers[LAYERS - 1], eps, &mut s, tokens, 1);
                mlp(&layers[LAYERS - 1], eps, &mut s, 1)
            })
        });
        g.bench_function(BenchmarkId::new("heads", m.name), |b| b.iter(|| black_box(heads(&m.model, &mut s))));
        g.finish();
    }
}

/// Single kernel calls at the model's shapes: the per-token cost inside each stage.
fn kernels(c: &mut Criterion) {
    let m = load("fusion");
    let w = m.model.weights();
    let layer = &w.layers[0];
    let eps = m.model.normalisation().layernorm_eps;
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
