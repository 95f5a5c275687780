//! The flight crate's probe (`tmf_nostd::probe`): every network announces its stages in pass order
//! in both precisions, and the f32 networks report their activations at every named site, with the
//! row counts and widths the pass computes, without changing an output bit. The host's int8
//! calibration (`tmf convert --int8`) and stage benches (`benches/stages.rs`) are built on it.

use std::collections::HashMap;
use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::{crop_golden_window, CropTier1, Tier1};
use tmf_nostd::config::{DIM, FOURIER_FEATURES, LAYERS, MLP_HIDDEN, PATCHES, PATCH_DIM, STEM_C1, STEM_C2, STEM_C3, STEM_SIDES};
use tmf_nostd::int8::crop::{Int8CropModel, Int8CropRunState};
use tmf_nostd::pnp::PinholeCamera;
use tmf_nostd::probe::{HeadId, LinearId, Probe, Site, Stage};
use tmf_nostd::{CropModel, CropRunState, Frame, Int8Model, Int8RunState, Model, RunState, IMAGE};

fn blob(rel: &str) -> AlignedBytes {
    AlignedBytes::read(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)).unwrap()
}

/// Records the stages a pass enters.
#[derive(Default)]
struct Stages(Vec<Stage>);

impl Probe for Stages {
    fn stage(&mut self, stage: Stage) {
        self.0.push(stage);
    }
}

/// Counts the rows reported at each site, checking that every row of a site has one width.
#[derive(Default)]
struct Sites {
    rows: HashMap<Site, (usize, usize)>,
    /// The first row reported at each site.
    first: HashMap<Site, Vec<f32>>,
}

impl Probe for Sites {
    const ACTIVATIONS: bool = true;
    fn activation(&mut self, site: Site, row: &[f32]) {
        let e = self.rows.entry(site).or_insert((0, row.len()));
        assert_eq!(e.1, row.len(), "{site:?}: rows of two widths");
        e.0 += 1;
        self.first.entry(site).or_insert_with(|| row.to_vec());
    }
}

impl Sites {
    fn count(&self, site: Site) -> (usize, usize) {
        self.rows.get(&site).copied().unwrap_or((0, 0))
    }
}

fn pass_order() -> Vec<Stage> {
    let mut v = vec![Stage::Embed];
    v.extend((0..LAYERS).map(Stage::Layer));
    v.extend([Stage::Heads, Stage::Decode, Stage::End]);
    v
}

#[test]
fn every_network_announces_its_stages_in_pass_order_in_both_precisions() {
    let tier1 = Tier1::read(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/tier1/fusion.safetensors")).unwrap();
    let case = &tier1.cases[11];
    let frame = Frame { visible: &case.visible, thermal: &case.thermal, range_m: case.range_m };
    let f32_blob = blob("fixtures/blobs/fusion-random.f32.postcard");
    let mut seen = Stages::default();
    Model::new_checked(f32_blob.as_bytes()).unwrap().infer_probed(&mut Box::new(RunState::new()), &frame, &mut seen);
    assert_eq!(seen.0, pass_order(), "f32");
    let int8_blob = blob("fixtures/blobs/fusion-random.int8.postcard");
    let mut seen = Stages::default();
    Int8Model::new_checked(int8_blob.as_bytes()).unwrap().infer_probed(&mut Box::new(Int8RunState::new()), &frame, &mut seen);
    assert_eq!(seen.0, pass_order(), "int8");

    let crops = CropTier1::read(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/tier1/crop-fusion.safetensors")).unwrap();
    let case = &crops.cases[0];
    let frame = Frame { visible: &case.visible, thermal: &case.thermal, range_m: case.range_m };
    let camera = PinholeCamera::crop(&crop_golden_window(), IMAGE as u32);
    let f32_blob = blob("fixtures/blobs/crop-fusion-random.f32.postcard");
    let mut seen = Stages::default();
    CropModel::new_checked(f32_blob.as_bytes()).unwrap().infer_probed(&mut Box::new(CropRunState::new()), &frame, &camera, &mut seen);
    assert_eq!(seen.0, pass_order(), "crop f32");
    let int8_blob = blob("fixtures/blobs/crop-fusion-random.int8.postcard");
    let mut seen = Stages::default();
    Int8CropModel::new_checked(int8_blob.as_bytes()).unwrap().infer_probed(&mut Box::new(Int8CropRunState::new()), &frame, &camera, &mut seen);
    assert_eq!(seen.0, pass_order(), "crop int8");
}

#[test]
fn the_full_frame_network_reports_every_site_and_no_bit_changes() {
    let tier1 = Tier1::read(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/tier1/fusion.safetensors")).unwrap();
    let case = &tier1.cases[11];
    assert!(case.range_m.is_some(), "the case must use the range encoding");
    let frame = Frame { visible: &case.visible, thermal: &case.thermal, range_m: case.range_m };
    let b = blob("fixtures/blobs/fusion-random.f32.postcard");
    let model = Model::new_checked(b.as_bytes()).unwrap();
    let mut state = Box::new(RunState::new());
    let plain = model.infer(&mut state, &frame);
    let mut sites = Sites::default();
    let probed = model.infer_probed(&mut state, &frame, &mut sites);
    assert_eq!(format!("{plain:?}"), format!("{probed:?}"), "an activation probe changed the pass");

    let tokens = 1 + 2 * PATCHES + 1;
    let last = LAYERS - 1;
    assert_eq!(sites.count(Site::Input(LinearId::VisibleProj)), (PATCHES, PATCH_DIM));
    assert_eq!(sites.count(Site::Input(LinearId::ThermalProj)), (PATCHES, PATCH_DIM));
    assert_eq!(sites.count(Site::Input(LinearId::RangeFc1)), (1, FOURIER_FEATURES));
    // The embeddings, then attention and MLP of every query: all tokens in the first layers, CLS in the last.
    assert_eq!(sites.count(Site::Residual), (tokens + 2 * tokens * last + 2, DIM));
    for l in 0..LAYERS {
        let queries = if l == last { 1 } else { tokens };
        assert_eq!(sites.count(Site::Ln1(l)), (tokens, DIM), "layer {l}");
        assert_eq!(sites.count(Site::Output(LinearId::K(l))), (tokens, DIM), "layer {l}");
        assert_eq!(sites.count(Site::Output(LinearId::V(l))), (tokens, DIM), "layer {l}");
        assert_eq!(sites.count(Site::Output(LinearId::Q(l))), (queries, DIM), "layer {l}");
        assert_eq!(sites.count(Site::Input(LinearId::Out(l))), (queries, DIM), "layer {l}");
        assert_eq!(sites.count(Site::Ln2(l)), (queries, DIM), "layer {l}");
        assert_eq!(sites.count(Site::Output(LinearId::Fc1(l))), (queries, MLP_HIDDEN), "layer {l}");
        assert_eq!(sites.count(Site::Input(LinearId::Fc2(l))), (queries, MLP_HIDDEN), "layer {l}");
    }
    assert_eq!(sites.count(Site::FinalNorm), (1, DIM));
    for h in [HeadId::Translation, HeadId::Rotation, HeadId::Pointing] {
        assert_eq!(sites.count(Site::Input(LinearId::HeadFc1(h))).0, 1, "{h}");
        assert_eq!(sites.count(Site::Input(LinearId::HeadFc2(h))).0, 1, "{h}");
    }
    // The heads' last layers write the raw outputs.
    let out = |h| sites.first[&Site::Output(LinearId::HeadFc2(h))].clone();
    assert_eq!(out(HeadId::Translation), plain.raw.translation.to_vec());
    assert_eq!(out(HeadId::Rotation), plain.raw.rotation.to_vec());
    // The fc2 input is the GELU of the fc1 output (exact erf GELU, to f32 rounding of the crate's form).
    let (pre, post) = (&sites.first[&Site::Output(LinearId::Fc1(0))], &sites.first[&Site::Input(LinearId::Fc2(0))]);
    for (a, g) in pre.iter().zip(post) {
        let want = 0.5 * *a as f64 * (1.0 + libm::erf(*a as f64 / std::f64::consts::SQRT_2));
        assert!((want - *g as f64).abs() < 1e-5, "GELU({a}) = {g}, want {want}");
    }
    // The final norm's row is what the heads read.
    assert_eq!(sites.first[&Site::FinalNorm], sites.first[&Site::Input(LinearId::HeadFc1(HeadId::Pointing))]);
}

#[test]
fn the_crop_network_reports_each_stem_pixels_taps_as_the_convolution_reads_them() {
    let crops = CropTier1::read(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/tier1/crop-fusion.safetensors")).unwrap();
    let case = &crops.cases[0];
    let frame = Frame { visible: &case.visible, thermal: &case.thermal, range_m: case.range_m };
    let camera = PinholeCamera::crop(&crop_golden_window(), IMAGE as u32);
    let b = blob("fixtures/blobs/crop-fusion-random.f32.postcard");
    let model = CropModel::new_checked(b.as_bytes()).unwrap();
    let mut state = Box::new(CropRunState::new());
    let plain = model.infer(&mut state, &frame, &crop_golden_window());
    let mut sites = Sites::default();
    let probed = model.infer_probed(&mut state, &frame, &camera, &mut sites);
    assert_eq!(format!("{plain:?}"), format!("{probed:?}"), "an activation probe changed the pass");

    let widths = [1, STEM_C1, STEM_C2, STEM_C3];
    let outs = [STEM_C1, STEM_C2, STEM_C3, DIM];
    for l in 0..4 {
        let pixels = STEM_SIDES[l] * STEM_SIDES[l];
        assert_eq!(sites.count(Site::Input(LinearId::Stem(l))), (pixels, 9 * widths[l]), "stem {l}");
        assert_eq!(sites.count(Site::Output(LinearId::Stem(l))), (pixels, outs[l]), "stem {l}");
    }
    // Pixel (0, 0) of the first convolution reads rows −1..=1 and columns −1..=1 of the image:
    // the row above and the column to the left are zero padding; the rest are normalised pixels.
    let taps = &sites.first[&Site::Input(LinearId::Stem(0))];
    let n = model_input_norm(&b);
    let px = |y: usize, x: usize| (case.visible[y * IMAGE + x] as f32 / 255.0 - n.0) / n.1;
    assert_eq!(taps, &vec![0.0, 0.0, 0.0, 0.0, px(0, 0), px(0, 1), 0.0, px(1, 0), px(1, 1)]);
    // The stem's last convolution writes the visible tokens (before their embeddings).
    assert_eq!(sites.count(Site::Output(LinearId::Stem(3))).0, PATCHES);
    for h in [HeadId::Keypoints, HeadId::TieBreak] {
        assert_eq!(sites.count(Site::Input(LinearId::HeadFc1(h))).0, 1, "{h}");
    }
    assert_eq!(sites.first[&Site::Output(LinearId::HeadFc2(HeadId::Keypoints))], plain.raw.keypoints.to_vec());
}

/// The visible normalisation (mean, std) of a blob.
fn model_input_norm(b: &AlignedBytes) -> (f32, f32) {
    let blob = tmf_nostd::blob::Blob::parse(b.as_bytes()).unwrap();
    let n = blob.info().norm;
    (n.visible_mean, n.visible_std)
}
