//! Criterion benches of the full forward pass, single-threaded: fusion and visual baseline,
//! f32 and int8 (when its fixture blobs exist). Inputs: golden case 11 (an ordinary frame with a range).
//! And the f32 pipeline on a 512×512 sensor frame (a simulator frame with its LRF reading, the
//! shipped locator and pose networks), beside the crop pose network alone on its crop.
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

fn pipeline(c: &mut Criterion) {
    use tmf_nostd::pipeline::{Pipeline, PipelineState, SensorFrame};
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let read = |p: &str| AlignedBytes::read(&root.join(p)).unwrap_or_else(|e| panic!("{e:#}"));
    let (locator, pose) = (read("weights/tmf-net-s.f32.postcard"), read("weights/tmf-net-s-crop.f32.postcard"));
    let p = Pipeline::new_checked(locator.as_bytes(), pose.as_bytes()).unwrap_or_else(|e| panic!("pipeline: {e}"));
    let f = tmf_sim::Simulator::new(tmf_sim::Config::new(tmf_sim::CaseSel::A)).sensor_frame(20_261_212, 3);
    let (visible, thermal) = (f.visible.as_slice().try_into().unwrap_or_else(|_| panic!("size")), f.thermal.as_slice().try_into().unwrap_or_else(|_| panic!("size")));
    let frame = SensorFrame { visible, thermal, range_m: f.labels.range_valid.then_some(f.labels.range_m) };
    let mut state = Box::new(PipelineState::new());
    c.bench_function("pipeline_f32_fusion", |b| b.iter(|| p.infer(&mut state, std::hint::black_box(&frame))));
    // The host tools' default: the pose network on the crop's four quarter turns.
    let p4 = p.with_views(tmf_nostd::views::Views::Four);
    c.bench_function("pipeline_f32_fusion_views4", |b| b.iter(|| p4.infer(&mut state, std::hint::black_box(&frame))));
    let (locator8, pose8) = (read("weights/tmf-net-s.int8.postcard"), read("weights/tmf-net-s-crop.int8.postcard"));
    let p8 = tmf_nostd::pipeline::Int8Pipeline::new_checked(locator8.as_bytes(), pose8.as_bytes()).unwrap_or_else(|e| panic!("int8 pipeline: {e}"));
    let mut state8 = Box::new(tmf_nostd::pipeline::Int8PipelineState::new());
    c.bench_function("pipeline_int8_fusion", |b| b.iter(|| p8.infer(&mut state8, std::hint::black_box(&frame))));
    let p8v4 = p8.with_views(tmf_nostd::views::Views::Four);
    c.bench_function("pipeline_int8_fusion_views4", |b| b.iter(|| p8v4.infer(&mut state8, std::hint::black_box(&frame))));
    // The crop pose network alone, on the crop the pipeline read.
    let e = p.infer(&mut state, &frame);
    let (cv, ct) = (Box::new(*state.crops().0), Box::new(*state.crops().1));
    let net = tmf_nostd::CropModel::new_checked(pose.as_bytes()).unwrap_or_else(|e| panic!("pose: {e}"));
    let mut crs = Box::new(tmf_nostd::CropRunState::new());
    let crop = Frame { visible: &cv, thermal: &ct, range_m: frame.range_m };
    c.bench_function("crop_pose_f32_fusion", |b| b.iter(|| net.infer(&mut crs, std::hint::black_box(&crop), &e.window)));
}

criterion_group!(benches, forward, pipeline);
criterion_main!(benches);
