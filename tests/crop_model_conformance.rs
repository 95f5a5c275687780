//! The crop pose network (`tmf_nostd::CropModel`), tiers 1 and 2: its raw keypoint and tie-break
//! outputs against the PyTorch reference (`training/tmf_net.py` `CropPoseNet`, float64, written by
//! `training/make_golden.py --crop`) within the crate's tier-1 tolerance, and every output (heads and
//! the PnP decode) bit for bit against the frozen `fixtures/tier2/crop-M.json` in every build; the
//! blob `tmf convert` makes from the fixture weights loads only as a crop pose network.

use std::path::{Path, PathBuf};
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::{self, CropTier1, Tier2, TIER1_TOLERANCE};
use tmf_nostd::{CropModel, Error, Model};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The fixture weights as `tmf convert` makes them (only the fusion blob is committed).
fn blob(modalities: &str) -> AlignedBytes {
    let st = read(&root().join(format!("fixtures/models/crop-{modalities}-random.safetensors")));
    AlignedBytes::from_bytes(&tmf_host::convert::safetensors_to_blob(&st).unwrap())
}

fn tier1(modalities: &str) -> CropTier1 {
    CropTier1::read(&root().join(format!("fixtures/tier1/crop-{modalities}.safetensors"))).unwrap()
}

fn tier2(modalities: &str) -> Tier2 {
    serde_json::from_slice(&read(&root().join(format!("fixtures/tier2/crop-{modalities}.json")))).unwrap()
}

#[test]
fn tier1_matches_pytorch() {
    for m in ["fusion", "visual"] {
        let blob = blob(m);
        let model = CropModel::new_checked(blob.as_bytes()).unwrap();
        let t1 = tier1(m);
        assert_eq!(t1.modalities, m);
        assert!(t1.cases.len() >= 16, "{m}: {} cases", t1.cases.len());
        let e = fixtures::crop_tier1_error(&model, &t1).unwrap();
        eprintln!("crop-{m}: max |crate − PyTorch| {e:.2e}");
        assert!(e <= TIER1_TOLERANCE, "crop-{m}: {e} exceeds {TIER1_TOLERANCE}");
    }
}

#[test]
fn tier2_reproduces_frozen_bits() {
    for m in ["fusion", "visual"] {
        let blob = blob(m);
        let model = CropModel::new_checked(blob.as_bytes()).unwrap();
        let frozen = tier2(m);
        assert_eq!(frozen.provenance.blob_sha256, fixtures::sha256_hex(blob.as_bytes()), "crop-{m}: tier 2 was frozen for another blob");
        let bad = fixtures::crop_tier2_mismatches(&model, &tier1(m), &frozen).unwrap();
        assert!(bad.is_empty(), "crop-{m}: bits differ on {bad:?}");
    }
}

#[test]
fn tier2_detects_a_one_ulp_change() {
    let blob = blob("fusion");
    let model = CropModel::new_checked(blob.as_bytes()).unwrap();
    let t1 = tier1("fusion");
    // One flipped bit in a keypoint and one in the solved translation, in two different cases.
    for (case, word) in [(2, 5), (9, 26)] {
        let mut frozen = tier2("fusion");
        let w = &mut frozen.cases[case].bits[word];
        let v = u32::from_str_radix(w.trim_start_matches("0x"), 16).unwrap() ^ 1;
        *w = format!("{v:#010x}");
        assert_eq!(fixtures::crop_tier2_mismatches(&model, &t1, &frozen).unwrap(), vec![t1.cases[case].name.clone()]);
    }
}

#[test]
fn the_committed_fixture_blob_is_what_convert_makes() {
    let committed = read(&root().join("fixtures/blobs/crop-fusion-random.f32.postcard"));
    assert!(committed == blob("fusion").as_bytes(), "fixtures/blobs/crop-fusion-random.f32.postcard is stale: reconvert it");
}

#[test]
fn a_blob_binds_only_as_the_network_it_holds() {
    let crop = blob("fusion");
    assert_eq!(Model::new_checked(crop.as_bytes()).err(), Some(Error::WrongStage));
    assert_eq!(tmf_nostd::Int8Model::new_checked(crop.as_bytes()).err(), Some(Error::WrongPrecision));
    let full = AlignedBytes::read(&root().join("fixtures/blobs/fusion-random.f32.postcard")).unwrap();
    assert_eq!(CropModel::new_checked(full.as_bytes()).err(), Some(Error::WrongStage));
    let parsed = tmf_nostd::blob::Blob::parse(crop.as_bytes()).unwrap();
    assert_eq!(parsed.info().stage, tmf_nostd::config::Stage::Crop);
}

#[test]
fn a_used_range_sets_the_centroid_depth() {
    use tmf_nostd::pipeline_geometry::{CENTROID_BODY_M, LRF_CENTROID_OFFSET_M};
    let blob = blob("fusion");
    let model = CropModel::new_checked(blob.as_bytes()).unwrap();
    let mut state = Box::new(tmf_nostd::CropRunState::new());
    let t1 = tier1("fusion");
    let case = t1.cases.iter().find(|c| c.name == "scene-0").unwrap();
    let window = fixtures::crop_golden_window();
    for r in [3.0f32, 8.5, 20.0] {
        let frame = tmf_nostd::Frame { visible: &case.visible, thermal: &case.thermal, range_m: Some(r) };
        let e = model.infer(&mut state, &frame, &window);
        assert!(e.flags.range_used && e.flags.translation_valid);
        assert!((e.centroid_m.z - (r + LRF_CENTROID_OFFSET_M)).abs() < 1e-5 * r, "{r}: {:?}", e.centroid_m);
        let t = e.centroid_m - e.rotation * nalgebra::Vector3::from(CENTROID_BODY_M);
        assert!((t - e.translation_m).norm() < 1e-5 * r);
    }
    // Without a range the depth is the PnP's own.
    let frame = tmf_nostd::Frame { visible: &case.visible, thermal: &case.thermal, range_m: None };
    let e = model.infer(&mut state, &frame, &window);
    assert!(!e.flags.range_used);
    let t = e.centroid_m - e.rotation * nalgebra::Vector3::from(CENTROID_BODY_M);
    assert!((t - e.translation_m).norm() < 1e-4 * e.centroid_m.norm().max(1.0));
}
