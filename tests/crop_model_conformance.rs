//! Tier 1 for the crop pose network (`tmf_nostd::CropModel`): its raw keypoint and tie-break
//! outputs against the PyTorch reference (`training/tmf_net.py` `CropPoseNet`, float64, written by
//! `training/make_golden.py --crop`) on every case, within the crate's tier-1 tolerance; the blob
//! `tmf convert` makes from the fixture weights loads only as a crop pose network.

use safetensors::SafeTensors;
use std::path::{Path, PathBuf};
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::TIER1_TOLERANCE;
use tmf_nostd::crop::CropWindow;
use tmf_nostd::{CropModel, CropRunState, Error, Frame, Model, ThermalImage, VisibleImage, PIXELS};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn blob(modalities: &str) -> AlignedBytes {
    let st = read(&root().join(format!("fixtures/models/crop-{modalities}-random.safetensors")));
    AlignedBytes::from_bytes(&tmf_host::convert::safetensors_to_blob(&st).unwrap())
}

fn f64s(st: &SafeTensors<'_>, name: &str) -> Vec<f64> {
    st.tensor(name).unwrap().data().chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap())).collect()
}

fn check(modalities: &str) {
    let blob = blob(modalities);
    let model = CropModel::new_checked(blob.as_bytes()).unwrap();
    let bytes = read(&root().join(format!("fixtures/tier1/crop-{modalities}.safetensors")));
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let names: Vec<String> = serde_json::from_str(&meta.metadata().as_ref().unwrap()["cases"]).unwrap();
    let vis = st.tensor("visible").unwrap();
    let tir = st.tensor("thermal").unwrap();
    let range: Vec<f32> = st.tensor("range_m").unwrap().data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
    let present = st.tensor("range_present").unwrap().data().to_vec();
    let used = st.tensor("expected.range_used").unwrap().data().to_vec();
    let (kp, tie) = (f64s(&st, "expected.raw.keypoints"), f64s(&st, "expected.raw.tie_break"));
    assert!(names.len() >= 16, "{} cases", names.len());
    let window = CropWindow::new_checked(170, 170, 172).unwrap();
    let mut state = Box::new(CropRunState::new());
    let mut worst = 0.0f64;
    for (i, name) in names.iter().enumerate() {
        let visible: Box<VisibleImage> = vis.data()[i * PIXELS..(i + 1) * PIXELS].to_vec().into_boxed_slice().try_into().unwrap();
        let thermal: Vec<u16> = tir.data()[i * PIXELS * 2..(i + 1) * PIXELS * 2].chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
        let thermal: Box<ThermalImage> = thermal.into_boxed_slice().try_into().unwrap();
        let frame = Frame { visible: &visible, thermal: &thermal, range_m: (present[i] != 0).then_some(range[i]) };
        let est = model.infer(&mut state, &frame, &window);
        assert_eq!(est.flags.range_used, used[i] != 0, "{name}: range used");
        let got = est.raw.keypoints.iter().chain(&est.raw.tie_break);
        let want = kp[i * 22..(i + 1) * 22].iter().chain(&tie[i * 4..(i + 1) * 4]);
        for (k, (&g, &w)) in got.zip(want).enumerate() {
            let e = (f64::from(g) - w).abs();
            assert!(e <= TIER1_TOLERANCE, "{modalities} {name} output {k}: crate {g} vs PyTorch {w} ({e:.2e})");
            worst = worst.max(e);
        }
        // The decode is total: the pose is finite or flagged.
        assert!(!est.flags.rotation_valid || est.rotation.coords.iter().all(|v| v.is_finite()), "{name}");
    }
    eprintln!("crop-{modalities}: {} cases, max |crate − PyTorch| {worst:.2e}", names.len());
}

#[test]
fn crop_fusion_matches_pytorch() {
    check("fusion");
}

#[test]
fn crop_visual_matches_pytorch() {
    check("visual");
}

#[test]
fn the_committed_fixture_blob_is_what_convert_makes() {
    let committed = read(&root().join("fixtures/blobs/crop-fusion-random.f32.postcard"));
    assert!(committed == blob("fusion").as_bytes(), "fixtures/blobs/crop-fusion-random.f32.postcard is stale: reconvert it");
}

#[test]
fn a_blob_binds_only_as_the_network_it_holds() {
    let crop = blob("fusion");
    assert!(matches!(Model::new_checked(crop.as_bytes()), Err(Error::MissingTensor { .. })));
    let full = AlignedBytes::read(&root().join("fixtures/blobs/fusion-random.f32.postcard")).unwrap();
    assert!(matches!(CropModel::new_checked(full.as_bytes()), Err(Error::MissingTensor { .. })));
}
