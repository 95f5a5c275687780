//! Locate → crop → estimate (`tmf_nostd::pipeline`) on 512×512 frames: each stage is what its
//! parts compute on their own (binning, the guarded locator, the window, the integer crop, the crop
//! pose network), the crop is sized by the admitted range or else by the locator, and bad input is
//! flagged, never a panic.
//!
//! The sensor frames here are simulator frames upsampled 4× (each pixel a 4×4 block), so the
//! binned frame is exactly the simulator's 128×128 frame the shipped locator was trained on.

use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_nostd::crop::{crop, CropWindow, SENSOR, SENSOR_PIXELS};
use tmf_nostd::guard::RangeGuard;
use tmf_nostd::int8::crop::{Int8CropModel, Int8CropRunState};
use tmf_nostd::pipeline::{Int8Pipeline, Int8PipelineState, Pipeline, PipelineEstimate, PipelineState, SensorFrame};
use tmf_nostd::pipeline_geometry::crop_for;
use tmf_nostd::{CropEstimate, CropModel, CropRunState, Error, Estimate, Frame, Int8Model, Int8RunState, Model, RunState, IMAGE, PIXELS};
use tmf_sim::{CaseSel, Config, Simulator};

fn blob(path: &str) -> AlignedBytes {
    AlignedBytes::read(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(path)).unwrap()
}

fn upsample<T: Copy + Default>(img: &[T]) -> Vec<T> {
    let mut out = vec![T::default(); SENSOR_PIXELS];
    for (i, o) in out.iter_mut().enumerate() {
        let (r, c) = (i / SENSOR, i % SENSOR);
        *o = img[(r / 4) * IMAGE + c / 4];
    }
    out
}

struct Sensor {
    visible: Vec<u8>,
    thermal: Vec<u16>,
    binned: (Box<[u8; PIXELS]>, Box<[u16; PIXELS]>),
    range: Option<f32>,
}

fn sensor(index: u64) -> Sensor {
    let sim = Simulator::new(Config::new(CaseSel::A));
    let f = sim.frame(4242, index);
    let range = f.labels.range_valid.then_some(f.labels.range_m);
    Sensor {
        visible: upsample(&f.visible),
        thermal: upsample(&f.thermal),
        binned: (f.visible.clone().try_into().unwrap(), f.thermal.clone().try_into().unwrap()),
        range,
    }
}

impl Sensor {
    fn frame(&self, range_m: Option<f32>) -> SensorFrame<'_> {
        SensorFrame { visible: self.visible.as_slice().try_into().unwrap(), thermal: self.thermal.as_slice().try_into().unwrap(), range_m }
    }
}

/// Run `infer` (a pipeline, returning its estimate and the crops it read) on simulator frames with
/// and without their range, and check each stage against `locate` and `pose` run on their own.
fn check_stages(
    mut infer: impl FnMut(&SensorFrame<'_>) -> (PipelineEstimate, Box<[u8; PIXELS]>, Box<[u16; PIXELS]>),
    mut locate: impl FnMut(&Frame<'_>) -> Estimate,
    mut pose: impl FnMut(&Frame<'_>, &CropWindow) -> CropEstimate,
) {
    let mut sized_by_range = 0;
    for index in 0..6 {
        let s = sensor(index);
        for range in [s.range, None] {
            let (est, crop_v, crop_t) = infer(&s.frame(range));
            // Stage 1: the guarded locator on the binned frame.
            let binned = Frame { visible: &s.binned.0, thermal: &s.binned.1, range_m: range };
            let want = locate(&binned);
            assert_eq!(est.locator, want, "frame {index}");
            // The window: the admitted range, else the locator's distance.
            let admitted = want.flags.range_used.then_some(range).flatten();
            assert_eq!(est.range_sized, admitted.is_some());
            let d = admitted.unwrap_or(want.translation_m.norm());
            assert_eq!(est.crop_distance_m, d);
            assert_eq!(est.window, crop_for(&want.translation_m, d));
            sized_by_range += usize::from(est.range_sized);
            // Stage 2: the integer crop of both modalities, then the pose network with the admitted range.
            let (mut cv, mut ct) = (Box::new([0u8; PIXELS]), Box::new([0u16; PIXELS]));
            crop(s.visible.as_slice().try_into().unwrap(), &est.window, &mut cv);
            crop(s.thermal.as_slice().try_into().unwrap(), &est.window, &mut ct);
            assert!(crop_v == cv && crop_t == ct, "frame {index}: crop bytes");
            let p = pose(&Frame { visible: &cv, thermal: &ct, range_m: admitted }, &est.window);
            assert_eq!(est.pose, p, "frame {index}");
        }
    }
    assert!(sized_by_range >= 3, "the range sized only {sized_by_range} crops");
}

#[test]
fn each_stage_is_what_its_parts_compute() {
    let (loc, pose) = (blob("weights/tmf-net-s.f32.postcard"), blob("fixtures/blobs/crop-fusion-random.f32.postcard"));
    let pipeline = Pipeline::new_checked(loc.as_bytes(), pose.as_bytes()).unwrap();
    let locator = Model::new_checked(loc.as_bytes()).unwrap();
    let pose_net = CropModel::new_checked(pose.as_bytes()).unwrap();
    let mut state = Box::new(PipelineState::new());
    let (mut rs, mut crs) = (Box::new(RunState::new()), Box::new(CropRunState::new()));
    check_stages(
        |f| {
            let e = pipeline.infer(&mut state, f);
            (e, Box::new(*state.crops().0), Box::new(*state.crops().1))
        },
        |f| locator.infer_guarded(&mut rs, f, &RangeGuard::DEFAULT),
        |f, w| pose_net.infer(&mut crs, f, w),
    );
}

#[test]
fn the_int8_pipeline_runs_the_same_stages() {
    let (loc, pose) = (blob("weights/tmf-net-s.int8.postcard"), blob("fixtures/blobs/crop-fusion-random.int8.postcard"));
    let pipeline = Int8Pipeline::new_checked(loc.as_bytes(), pose.as_bytes()).unwrap();
    let locator = Int8Model::new_checked(loc.as_bytes()).unwrap();
    let pose_net = Int8CropModel::new_checked(pose.as_bytes()).unwrap();
    let mut state = Box::new(Int8PipelineState::new());
    let (mut rs, mut crs) = (Box::new(Int8RunState::new()), Box::new(Int8CropRunState::new()));
    check_stages(
        |f| {
            let e = pipeline.infer(&mut state, f);
            (e, Box::new(*state.crops().0), Box::new(*state.crops().1))
        },
        |f| locator.infer_guarded(&mut rs, f, &RangeGuard::DEFAULT),
        |f, w| pose_net.infer(&mut crs, f, w),
    );
    // A pair of mixed precisions or modality sets is a typed error.
    let f32_pose = blob("fixtures/blobs/crop-fusion-random.f32.postcard");
    assert_eq!(Int8Pipeline::new_checked(loc.as_bytes(), f32_pose.as_bytes()).err(), Some(Error::WrongPrecision));
    let visual_pose = blob("fixtures/blobs/crop-visual-random.int8.postcard");
    assert_eq!(Int8Pipeline::new_checked(loc.as_bytes(), visual_pose.as_bytes()).err(), Some(Error::PipelineMismatch));
}

#[test]
fn a_contended_range_does_not_size_the_crop() {
    let (loc, pose) = (blob("weights/tmf-net-s.f32.postcard"), blob("fixtures/blobs/crop-fusion-random.f32.postcard"));
    let pipeline = Pipeline::new_checked(loc.as_bytes(), pose.as_bytes()).unwrap();
    let mut state = Box::new(PipelineState::new());
    let s = sensor(1);
    // A return far shorter than the images say (multipath, debris): the guard drops it.
    let est = pipeline.infer(&mut state, &s.frame(Some(0.5)));
    assert!(est.locator.flags.range_contended && !est.range_sized);
    assert!(!est.pose.flags.range_used, "the pose network must not see a contended range");
    assert_eq!(est.crop_distance_m, est.locator.translation_m.norm());
}

#[test]
fn the_visual_pipeline_sizes_from_its_locator() {
    let pose_st = std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/models/crop-visual-random.safetensors")).unwrap();
    let pose = AlignedBytes::from_bytes(&tmf_host::convert::safetensors_to_blob(&pose_st).unwrap());
    let loc = blob("weights/visual-baseline.f32.postcard");
    let pipeline = Pipeline::new_checked(loc.as_bytes(), pose.as_bytes()).unwrap();
    let mut state = Box::new(PipelineState::new());
    let s = sensor(2);
    let est = pipeline.infer(&mut state, &s.frame(Some(7.0)));
    assert!(!est.range_sized && !est.locator.flags.range_used && !est.pose.flags.range_used);
    assert_eq!(est.crop_distance_m, est.locator.translation_m.norm());
}

#[test]
fn a_mismatched_pair_is_a_typed_error() {
    let pose = blob("fixtures/blobs/crop-fusion-random.f32.postcard");
    let visual = blob("fixtures/blobs/visual-random.f32.postcard");
    assert_eq!(Pipeline::new_checked(visual.as_bytes(), pose.as_bytes()).err(), Some(Error::PipelineMismatch));
    // Swapped: each blob is checked as the network its slot needs.
    let fusion = blob("fixtures/blobs/fusion-random.f32.postcard");
    assert_eq!(Pipeline::new_checked(pose.as_bytes(), fusion.as_bytes()).err(), Some(Error::WrongStage));
}

#[test]
fn extreme_frames_are_finite_or_flagged() {
    let (loc, pose) = (blob("fixtures/blobs/fusion-random.f32.postcard"), blob("fixtures/blobs/crop-fusion-random.f32.postcard"));
    let pipeline = Pipeline::new_checked(loc.as_bytes(), pose.as_bytes()).unwrap();
    let mut state = Box::new(PipelineState::new());
    for (v, t) in [(0u8, 0u16), (255, 16383), (255, 0)] {
        let (vis, tir) = (vec![v; SENSOR_PIXELS], vec![t; SENSOR_PIXELS]);
        for range in [None, Some(f32::NAN), Some(-3.0), Some(1e30), Some(3.0)] {
            let f = SensorFrame { visible: vis.as_slice().try_into().unwrap(), thermal: tir.as_slice().try_into().unwrap(), range_m: range };
            let e = pipeline.infer(&mut state, &f);
            assert!(e.pose.finite_or_flagged() && e.locator.finite_or_flagged(), "{v} {t} {range:?}");
            assert!((32..=1024).contains(&e.window.side()));
        }
    }
}

/// The bits of one pipeline pass: the window (x0, y0, side), the CRC-32 of the visible and the thermal
/// crop, the crop distance, whether the range sized it, the locator's estimate
/// (`tmf_host::fixtures::bits`) and the pose (`crop_bits`).
fn pipeline_bits(e: &tmf_nostd::pipeline::PipelineEstimate, crops: (&[u8; PIXELS], &[u16; PIXELS])) -> Vec<String> {
    use tmf_nostd::blob::CRC32;
    let thermal: Vec<u8> = crops.1.iter().flat_map(|v| v.to_le_bytes()).collect();
    let mut w = vec![e.window.x0() as u32, e.window.y0() as u32, e.window.side(), CRC32.checksum(crops.0), CRC32.checksum(&thermal)];
    w.push(e.crop_distance_m.to_bits());
    w.push(u32::from(e.range_sized));
    w.extend(tmf_host::fixtures::bits(&e.locator));
    w.extend(tmf_host::fixtures::crop_bits(&e.pose));
    w.iter().map(|b| format!("{b:#010x}")).collect()
}

/// Tier 2 of the pipeline: the 20 tier-1 inputs upsampled 4× to sensor frames, through the fixture
/// locator and crop pose network; every output frozen as bits in `fixtures/tier2/pipeline-fusion.json`
/// (provenance recorded) and reproduced in every build. `TMF_BLESS_PIPELINE=1` re-freezes, with the
/// reason in `TMF_BLESS_REASON`.
#[test]
fn pipeline_tier2_reproduces_frozen_bits() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let (loc, pose) = (blob("fixtures/blobs/fusion-random.f32.postcard"), blob("fixtures/blobs/crop-fusion-random.f32.postcard"));
    let pipeline = Pipeline::new_checked(loc.as_bytes(), pose.as_bytes()).unwrap();
    let tier1 = tmf_host::fixtures::Tier1::read(&root.join("fixtures/tier1/fusion.safetensors")).unwrap();
    let mut state = Box::new(PipelineState::new());
    let mut cases = Vec::new();
    for c in &tier1.cases {
        let (v, t) = (upsample(&c.visible[..]), upsample(&c.thermal[..]));
        let f = SensorFrame { visible: v.as_slice().try_into().unwrap(), thermal: t.as_slice().try_into().unwrap(), range_m: c.range_m };
        let e = pipeline.infer(&mut state, &f);
        cases.push(tmf_host::fixtures::FrozenCase { name: c.name.clone(), bits: pipeline_bits(&e, state.crops()) });
    }
    let path = root.join("fixtures/tier2/pipeline-fusion.json");
    if std::env::var_os("TMF_BLESS_PIPELINE").is_some() {
        let provenance = tmf_host::fixtures::Provenance {
            reason: std::env::var("TMF_BLESS_REASON").expect("TMF_BLESS_REASON: why the bits are re-frozen"),
            rustc: String::from_utf8(std::process::Command::new("rustc").arg("--version").output().unwrap().stdout).unwrap().trim().to_string(),
            target: std::env::consts::ARCH.to_string() + "-" + std::env::consts::OS,
            profile: if cfg!(debug_assertions) { "debug" } else { "release" }.into(),
            blob_sha256: tmf_host::fixtures::sha256_hex(&[loc.as_bytes(), pose.as_bytes()].concat()),
            inputs: "fixtures/tier1/fusion.safetensors, each image upsampled 4× (pixel → 4×4 block)".into(),
        };
        let t2 = tmf_host::fixtures::Tier2 { provenance, cases };
        std::fs::write(&path, serde_json::to_string_pretty(&t2).unwrap() + "\n").unwrap();
        return;
    }
    let frozen: tmf_host::fixtures::Tier2 = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    assert_eq!(frozen.provenance.blob_sha256, tmf_host::fixtures::sha256_hex(&[loc.as_bytes(), pose.as_bytes()].concat()), "frozen for other blobs");
    assert_eq!(frozen.cases.len(), cases.len());
    let bad: Vec<&str> = cases.iter().zip(&frozen.cases).filter(|(a, b)| a != b).map(|(a, _)| a.name.as_str()).collect();
    assert!(bad.is_empty(), "pipeline bits differ on {bad:?}");
}
