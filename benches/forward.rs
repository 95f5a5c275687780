//! Criterion benches of the full f32 forward pass, single-threaded (fusion and visual
//! baseline on a golden input). Stage benches and peer comparisons: issue 8.

use criterion::{criterion_group, criterion_main, Criterion};
use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::Tier1;
use tmf_nostd::{Frame, Model, RunState};

fn forward(c: &mut Criterion) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    for set in ["fusion", "visual"] {
        let blob = AlignedBytes::read(&root.join(format!("fixtures/blobs/{set}-random.f32.postcard"))).unwrap();
        let model = Model::new_checked(blob.as_bytes()).unwrap();
        let tier1 = Tier1::read(&root.join(format!("fixtures/tier1/{set}.safetensors"))).unwrap();
        let case = &tier1.cases[11];
        let frame = Frame { visible: &case.visible, thermal: &case.thermal, range_m: case.range_m };
        let mut state = Box::new(RunState::new());
        c.bench_function(&format!("forward_f32_{set}"), |b| b.iter(|| model.infer(&mut state, std::hint::black_box(&frame))));
    }
}

criterion_group!(benches, forward);
criterion_main!(benches);
