//! The crop pose network (`tmf_nostd::CropModel`), tiers 1 and 2, for the random-init fixture
//! networks and the shipped ones: its raw keypoint and tie-break outputs against the PyTorch
//! reference (`training/tmf_net.py` `CropPoseNet`, float64, written by `training/make_golden.py
//! --crop`, with `--trained` for the shipped weights) within the crate's tier-1 tolerance, and every
//! output (heads and the PnP decode) bit for bit against the frozen `fixtures/tier2/SET.json` in
//! every build; the blob `tmf convert` makes from the fixture weights loads only as a crop pose
//! network; the shipped crop blobs are their safetensors converted and bind with their locators.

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

/// The golden sets: `(name, modality set, weights)`. `crop-fusion` / `crop-visual` are the
/// random-init fixture networks, `trained-crop-*` the shipped crop pose networks (their
/// activations have the trained ranges); the fixture names their tier-1 and tier-2 files.
const SETS: [(&str, &str, &str); 4] = [
    ("crop-fusion", "fusion", "fixtures/models/crop-fusion-random.safetensors"),
    ("crop-visual", "visual", "fixtures/models/crop-visual-random.safetensors"),
    ("trained-crop-fusion", "fusion", "weights/tmf-net-s-crop.safetensors"),
    ("trained-crop-visual", "visual", "weights/visual-baseline-crop.safetensors"),
];

/// A set's weights as `tmf convert` makes them.
fn convert(set: &str) -> AlignedBytes {
    let (_, _, path) = SETS.iter().find(|s| s.0 == set).unwrap();
    AlignedBytes::from_bytes(&tmf_host::convert::safetensors_to_blob(&read(&root().join(path))).unwrap())
}

/// The fixture weights as `tmf convert` makes them (only the fusion blob is committed).
fn blob(modalities: &str) -> AlignedBytes {
    convert(&format!("crop-{modalities}"))
}

fn tier1(set: &str) -> CropTier1 {
    let set = if set.contains("crop") { set.to_string() } else { format!("crop-{set}") };
    CropTier1::read(&root().join(format!("fixtures/tier1/{set}.safetensors"))).unwrap()
}

fn tier2(set: &str) -> Tier2 {
    let set = if set.contains("crop") { set.to_string() } else { format!("crop-{set}") };
    serde_json::from_slice(&read(&root().join(format!("fixtures/tier2/{set}.json")))).unwrap()
}

#[test]
fn tier1_matches_pytorch() {
    for (set, m, _) in SETS {
        let blob = convert(set);
        let model = CropModel::new_checked(blob.as_bytes()).unwrap();
        let t1 = tier1(set);
        assert_eq!(t1.modalities, m);
        assert!(t1.cases.len() >= 16, "{set}: {} cases", t1.cases.len());
        let e = fixtures::crop_tier1_error(&model, &t1).unwrap();
        eprintln!("{set}: max |crate − PyTorch| {e:.2e}");
        let failures = fixtures::crop_tier1_failures(&model, &t1).unwrap();
        let bounds = t1.tier1_bounds();
        eprintln!("{set}: bounds (keypoints, tie-break, depth) {bounds:?}");
        assert!(failures.is_empty(), "{set}: (case, errors, bounds) {failures:?}");
        // Only the trained sets record PyTorch's own f32 error; the keypoints, the head the pose
        // comes from, are held to the tolerance in every set.
        assert!(set.starts_with("trained") || t1.f32_reference_err.is_none(), "{set}");
        assert_eq!(bounds[0], TIER1_TOLERANCE, "{set}: keypoint bound");
    }
}

/// The tie-break is held to its softmax probabilities and its choice: a constant added to all four
/// reference logits changes nothing, the smallest one lowered by 1e-3 fails the bound, and swapped logits
/// fail on the chosen symmetry.
#[test]
fn tier1_tie_break_is_compared_as_probabilities_and_choice() {
    let blob = blob("fusion");
    let model = CropModel::new_checked(blob.as_bytes()).unwrap();
    let t1 = tier1("fusion");
    let base = fixtures::crop_tier1_errors(&model, &t1).unwrap();
    let mut shifted = t1.clone();
    for c in &mut shifted.cases {
        c.tie_break = c.tie_break.map(|v| v + 0.5);
    }
    let e = fixtures::crop_tier1_errors(&model, &shifted).unwrap();
    for ((n, a), (_, b)) in base.iter().zip(&e) {
        assert!((a[1] - b[1]).abs() < 1e-12 && a[0] == b[0], "{n}: {a:?} vs {b:?}");
    }
    let mut moved = t1.clone();
    // The smallest logit, lowered: the choice stays, the probabilities move by ~p(1 − p)·1e-3.
    let tb = &mut moved.cases[3].tie_break;
    let low = (0..4).min_by(|&a, &b| tb[a].total_cmp(&tb[b])).unwrap();
    tb[low] -= 1e-3;
    let failures = fixtures::crop_tier1_failures(&model, &moved).unwrap();
    assert_eq!(failures.iter().map(|f| f.0.as_str()).collect::<Vec<_>>(), [t1.cases[3].name.as_str()]);
    let mut swapped = t1.clone();
    let tb = &mut swapped.cases[5].tie_break;
    let top = (0..4).max_by(|&a, &b| tb[a].total_cmp(&tb[b])).unwrap();
    tb.swap(top, (top + 1) % 4);
    let err = fixtures::crop_tier1_errors(&model, &swapped).unwrap_err().to_string();
    assert!(err.contains("chose symmetry"), "{err}");
}

#[test]
fn tier2_reproduces_frozen_bits() {
    for (set, _, _) in SETS {
        let blob = convert(set);
        let model = CropModel::new_checked(blob.as_bytes()).unwrap();
        let frozen = tier2(set);
        assert_eq!(frozen.provenance.blob_sha256, fixtures::sha256_hex(blob.as_bytes()), "{set}: tier 2 was frozen for another blob");
        let bad = fixtures::crop_tier2_mismatches(&model, &tier1(set), &frozen).unwrap();
        assert!(bad.is_empty(), "{set}: bits differ on {bad:?}");
    }
}

#[test]
fn the_shipped_crop_blobs_are_what_convert_makes_and_pair_with_their_locators() {
    for (stem, set) in [("tmf-net-s", "trained-crop-fusion"), ("visual-baseline", "trained-crop-visual")] {
        let shipped = AlignedBytes::read(&root().join(format!("weights/{stem}-crop.f32.postcard"))).unwrap();
        assert!(shipped.as_bytes() == convert(set).as_bytes(), "weights/{stem}-crop.f32.postcard is stale: reconvert it");
        let locator = AlignedBytes::read(&root().join(format!("weights/{stem}.f32.postcard"))).unwrap();
        assert!(tmf_nostd::pipeline::Pipeline::new_checked(locator.as_bytes(), shipped.as_bytes()).is_ok(), "{stem}");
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
    use tmf_nostd::lrf::boresight_entry;
    use tmf_nostd::pipeline_geometry::{CENTROID_BODY_M, LRF_CENTROID_OFFSET_M};
    let blob = blob("fusion");
    let model = CropModel::new_checked(blob.as_bytes()).unwrap();
    let mut state = Box::new(tmf_nostd::CropRunState::new());
    let t1 = tier1("fusion");
    let case = t1.cases.iter().find(|c| c.name == "scene-0").unwrap();
    let window = fixtures::crop_golden_window();
    let mut hull = 0;
    for r in [3.0f32, 8.5, 20.0] {
        let frame = tmf_nostd::Frame { visible: &case.visible, thermal: &case.thermal, range_m: Some(r) };
        let e = model.infer(&mut state, &frame, &window);
        assert!(e.flags.range_used && e.flags.translation_valid);
        // The boresight enters the body's hull at the range, at the estimated pose; where it misses
        // the hull there, the centroid's depth is the range plus the mean offset.
        match boresight_entry(&e.rotation, &e.translation_m) {
            Some((h, _)) if (h - r).abs() < 1e-3 * r => hull += 1,
            _ => assert!((e.centroid_m.z - (r + LRF_CENTROID_OFFSET_M)).abs() < 1e-5 * r, "{r}: {:?}", e.centroid_m),
        }
        let t = e.centroid_m - e.rotation * nalgebra::Vector3::from(CENTROID_BODY_M);
        assert!((t - e.translation_m).norm() < 1e-5 * r);
    }
    assert!(hull > 0, "no range was placed on the hull");
    // Without a range the depth is the PnP's own.
    let frame = tmf_nostd::Frame { visible: &case.visible, thermal: &case.thermal, range_m: None };
    let e = model.infer(&mut state, &frame, &window);
    assert!(!e.flags.range_used);
    let t = e.centroid_m - e.rotation * nalgebra::Vector3::from(CENTROID_BODY_M);
    assert!((t - e.translation_m).norm() < 1e-4 * e.centroid_m.norm().max(1.0));
}
