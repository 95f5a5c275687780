//! Criterion benches of the full forward pass, single-threaded: fusion and visual baseline,
//! f32 and int8 (when its fixture blobs exist). Inputs: golden case 11 (an ordinary frame with a range).
//! Where the time goes inside the pass: benches/stages.rs. Against other engines:
//! benches/compare_peers.sh.

use criterion::{criterion_group, criterion_main, Criterion};
use std::path::{Path, PathBuf};
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::Tier1;
use tmf_nostd::{Frame, Model, RunState};

fn blob(root: &Path, set: &str, precision: &str) -> Option<AlignedBytes> {
    let path = root.join(format!("fixtures/blobs/{set}-random.{precision}.postcard"));
    if !path.exists() {
        return None;
    }
    Some(AlignedBytes::read(&path).unwrap_or_else(|e| panic!("{e:#}")))
}

fn forward(c: &mut Criterion) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    for set in ["fusion", "visual"] {
        let tier1 = Tier1::read(&root.join(format!("fixtures/tier1/{set}.safetensors"))).unwrap_or_else(|e| panic!("{e:#}"));
        let case = &tier1.cases[11];
        let frame = Frame { visible: &case.visible, thermal: &case.thermal, range_m: case.range_m };

        let f32_blob = blob(&root, set, "f32").unwrap_or_else(|| panic!("fixtures/blobs/{set}-random.f32.postcard is missing"));
        let model = Model::new_checked(f32_blob.as_bytes()).unwrap_or_else(|e| panic!("{set} f32 blob: {e}"));
        let mut state = Box::new(RunState::new());
        c.bench_function(&format!("forward_f32_{set}"), |b| b.iter(|| model.infer(&mut state, std::hint::black_box(&frame))));

        match blob(&root, set, "int8") {
            Some(int8_blob) => {
                let model = tmf_nostd::Int8Model::new_checked(int8_blob.as_bytes()).unwrap_or_else(|e| panic!("{set} int8 blob: {e}"));
                let mut state = Box::new(tmf_nostd::Int8RunState::new());
                c.bench_function(&format!("forward_int8_{set}"), |b| b.iter(|| model.infer(&mut state, std::hint::black_box(&frame))));
            }
            None => eprintln!("forward_int8_{set}: skipped, fixtures/blobs/{set}-random.int8.postcard is missing"),
        }
    }
}

criterion_group!(benches, forward);
criterion_main!(benches);
