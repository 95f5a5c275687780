//! Tier 3 of the golden vectors for the int8 crop pose network (`docs/int8-spec.md` §11): the
//! crate's `Int8CropModel` reproduces, bit for bit, the 26 Q16 head outputs of the numpy
//! reference (`training/int8_ref.py`) on every case of both modality sets, the fixture networks and
//! the shipped ones (with the fusion network's depth head, 27 outputs); a blob's precision and
//! stage are checked at load; out-of-range stem parameters are refused.

use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::{crop_golden_window, sha256_hex, Tier3, Tier3Case};
use tmf_nostd::int8::crop::{Int8CropModel, Int8CropRunState};
use tmf_nostd::{CropModel, Error, Frame, Int8Model, ModalitySet};

const SETS: [(&str, ModalitySet); 2] = [("fusion", ModalitySet::Fusion), ("visual", ModalitySet::Visual)];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn blob(name: &str) -> AlignedBytes {
    AlignedBytes::read(&root().join(format!("fixtures/blobs/{name}"))).unwrap()
}

fn frame(c: &Tier3Case) -> Frame<'_> {
    Frame { visible: &c.visible, thermal: &c.thermal, range_m: c.range_m }
}

#[test]
fn tier3_int8_crop_bit_exact_against_numpy() {
    for (set, modalities) in SETS {
        let b = blob(&format!("crop-{set}-random.int8.postcard"));
        let t = Tier3::read(&root().join(format!("fixtures/tier3/crop-{set}.safetensors"))).unwrap();
        assert_eq!(t.blob_sha256, sha256_hex(b.as_bytes()), "{set}: tier 3 was made for another blob");
        assert!(t.cases.len() >= 20, "{set}: {} cases", t.cases.len());
        let model = Int8CropModel::new_checked(b.as_bytes()).unwrap();
        assert_eq!(model.modalities(), modalities);
        let mut state = Box::new(Int8CropRunState::new());
        let mut bad = Vec::new();
        for c in &t.cases {
            let est = model.infer(&mut state, &frame(c), &crop_golden_window());
            let raw: Vec<u32> = est.raw.keypoints.iter().chain(&est.raw.tie_break).map(|v| v.to_bits()).collect();
            if state.head_q16().as_slice() != c.q16.as_slice() || raw != c.raw_bits || est.flags.range_used != c.range_used {
                bad.push(c.name.clone());
            }
        }
        assert!(bad.is_empty(), "{set}: int8 crop bits differ on {bad:?}");
        // Not degenerate: the outputs differ between cases (the visual network's exactly when the
        // visible images do; it reads nothing else), and a one-LSB change is a difference.
        let distinct: std::collections::BTreeSet<&[i32]> = t.cases.iter().map(|c| c.q16.as_slice()).collect();
        if modalities == ModalitySet::Fusion {
            assert!(distinct.len() >= t.cases.len() - 6, "{set}: only {} distinct outputs", distinct.len());
        } else {
            let images: std::collections::BTreeSet<&[u8]> = t.cases.iter().map(|c| c.visible.as_slice()).collect();
            assert_eq!(distinct.len(), images.len(), "{set}: outputs vs distinct images");
        }
        let mut flipped = t.cases[3].q16.clone();
        flipped[0] ^= 1;
        model.infer(&mut state, &frame(&t.cases[3]), &crop_golden_window());
        assert_ne!(state.head_q16().as_slice(), flipped.as_slice());
    }
}

/// The shipped int8 crop pose networks (trained weights: activations of the trained ranges, and the
/// fusion network's depth head) against the numpy reference on their tier-1 inputs
/// (`fixtures/tier3/trained-crop-*.safetensors`, written by `training/ship.sh --crop`).
#[test]
fn tier3_shipped_int8_crop_networks_bit_exact_against_numpy() {
    for (stem, set, depth_head) in [("tmf-net-s", "fusion", true), ("visual-baseline", "visual", false)] {
        let b = AlignedBytes::read(&root().join(format!("weights/{stem}-crop.int8.postcard"))).unwrap();
        let t = Tier3::read(&root().join(format!("fixtures/tier3/trained-crop-{set}.safetensors"))).unwrap();
        assert_eq!(t.blob_sha256, sha256_hex(b.as_bytes()), "{set}: tier 3 was made for another blob");
        assert!(t.cases.len() >= 24, "{set}: {} cases", t.cases.len());
        let model = Int8CropModel::new_checked(b.as_bytes()).unwrap();
        let mut state = Box::new(Int8CropRunState::new());
        let mut bad = Vec::new();
        for c in &t.cases {
            let est = model.infer(&mut state, &frame(c), &crop_golden_window());
            assert_eq!(est.raw.depth.is_some(), depth_head, "{set}: depth head");
            let mut q16 = state.head_q16().to_vec();
            q16.extend(est.raw.depth.map(|_| state.depth_q16()));
            let raw: Vec<u32> = est.raw.keypoints.iter().chain(&est.raw.tie_break).chain(&est.raw.depth).map(|v| v.to_bits()).collect();
            if q16 != c.q16 || raw != c.raw_bits || est.flags.range_used != c.range_used {
                bad.push(c.name.clone());
            }
        }
        assert!(bad.is_empty(), "{set}: int8 crop bits differ on {bad:?}");
    }
}

#[test]
fn precision_and_stage_are_checked_at_load() {
    let crop8 = blob("crop-fusion-random.int8.postcard");
    let crop32 = blob("crop-fusion-random.f32.postcard");
    let full8 = blob("fusion-random.int8.postcard");
    assert!(Int8CropModel::new_checked(crop8.as_bytes()).is_ok());
    assert_eq!(Int8CropModel::new_checked(crop32.as_bytes()).err(), Some(Error::WrongPrecision));
    assert_eq!(Int8CropModel::new_checked(full8.as_bytes()).err(), Some(Error::WrongStage));
    assert_eq!(Int8Model::new_checked(crop8.as_bytes()).err(), Some(Error::WrongStage));
    assert_eq!(CropModel::new_checked(crop8.as_bytes()).err(), Some(Error::WrongPrecision));
}

#[test]
fn the_int8_crop_state_is_small() {
    // The integer encoder's state plus the stem's rings (3 × (128 + 64·16 + 32·32 + 16·64) codes),
    // one gathered tap vector (576) and the 27 Q16 outputs (26, and the optional depth head's).
    let stem = 3 * (128 + 64 * 16 + 32 * 32 + 16 * 64) + 576;
    assert!(Int8CropRunState::BYTES >= tmf_nostd::Int8RunState::BYTES + stem + 27 * 4);
    assert!(Int8CropRunState::BYTES <= tmf_nostd::Int8RunState::BYTES + stem + 27 * 4 + 16, "{}", Int8CropRunState::BYTES);
}

/// Rewrite one i32 of tensor `name` at element `at`, fixing both CRCs, and load the result.
fn load_with_edit(name: &str, at: usize, value: i32) -> Result<(), Error> {
    let edited = tmf_host::blob_writer::edit_i32(blob("crop-fusion-random.int8.postcard").as_bytes(), name, at, value).unwrap();
    Int8CropModel::new_checked(AlignedBytes::from_bytes(&edited).as_bytes()).map(|_| ())
}

#[test]
fn out_of_range_stem_parameters_are_rejected() {
    let bad = |n: &str| Err(Error::BadQuantisation { name: n.try_into().unwrap() });
    let rq = "visible.stem.2.rq";
    let b = blob("crop-fusion-random.int8.postcard");
    let parsed = tmf_nostd::blob::Blob::parse(b.as_bytes()).unwrap();
    let entry = parsed.entries().find(|t| t.name == rq).unwrap();
    let shift0 = parsed.tensor_as::<i32>(&entry, tmf_nostd::blob::DType::I32).unwrap()[2 * 64];
    // The unedited round trip loads, so the edits below are what fails.
    assert_eq!(load_with_edit(rq, 2 * 64, shift0), Ok(()));
    assert_eq!(load_with_edit(rq, 2 * 64, 0), bad(rq), "shift < 1");
    assert_eq!(load_with_edit(rq, 64 + 3, -1), bad(rq), "negative multiplier");
    assert_eq!(load_with_edit("visible.stem.0.rq", 5, (1 << 29) + 1), bad("visible.stem.0.rq"), "bias beyond 2^29");
}
