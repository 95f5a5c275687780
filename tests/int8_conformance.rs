//! Tier 3 of the golden vectors (docs/architecture.md, golden tiers): the crate's integer-only int8 forward pass
//! reproduces, bit for bit, the Q16 head outputs of the independent numpy reference
//! (`training/int8_ref.py`, written from `docs/int8-spec.md`) on every fixture case of both
//! modality sets; and the int8 path keeps the f32 path's API semantics.

use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::sha256_hex;
use tmf_nostd::{Error, Frame, Int8Model, Int8RunState, ModalitySet, Model};

const SETS: [(&str, ModalitySet); 2] = [("fusion", ModalitySet::Fusion), ("visual", ModalitySet::Visual)];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

type Case = tmf_host::fixtures::Tier3Case;

fn blob(set: &str) -> AlignedBytes {
    AlignedBytes::read(&root().join(format!("fixtures/blobs/{set}-random.int8.postcard"))).unwrap()
}

fn tier3(set: &str) -> (Vec<Case>, String) {
    let t = tmf_host::fixtures::Tier3::read(&root().join(format!("fixtures/tier3/{set}.safetensors"))).unwrap();
    (t.cases, t.blob_sha256)
}

fn frame(c: &Case) -> Frame<'_> {
    Frame { visible: &c.visible, thermal: &c.thermal, range_m: c.range_m }
}

fn raw_bits(e: &tmf_nostd::Estimate) -> Vec<u32> {
    e.raw.translation.iter().chain(&e.raw.rotation).chain(&e.raw.pointing).map(|v| v.to_bits()).collect()
}

#[test]
fn tier3_int8_bit_exact_against_numpy() {
    for (set, modalities) in SETS {
        let b = blob(set);
        let (cases, sha) = tier3(set);
        assert_eq!(sha, sha256_hex(b.as_bytes()), "{set}: tier 3 was made for another blob");
        assert!(cases.len() >= 20, "{set}: {} cases", cases.len());
        let model = Int8Model::new_checked(b.as_bytes()).unwrap();
        assert_eq!(model.modalities(), modalities);
        let mut state = Box::new(Int8RunState::new());
        let mut bad = Vec::new();
        for c in &cases {
            let est = model.infer(&mut state, &frame(c));
            if state.head_q16().as_slice() != c.q16.as_slice() || raw_bits(&est) != c.raw_bits || est.flags.range_used != c.range_used {
                bad.push(c.name.clone());
            }
        }
        assert!(bad.is_empty(), "{set}: int8 bits differ on {bad:?}");
    }
}

#[test]
fn tier3_covers_the_edge_cases() {
    let (cases, _) = tier3("fusion");
    let names: Vec<&str> = cases.iter().map(|c| c.name.as_str()).collect();
    for needed in ["zero-image", "saturated-image", "lrf-null", "min-range-3m", "max-range-20m", "range-nan", "thermal-above-14bit", "range-huge-1e30m"] {
        assert!(names.contains(&needed), "missing case {needed}");
    }
    // The cases are not degenerate: outputs differ between cases, and range matters.
    let distinct: std::collections::BTreeSet<&[i32]> = cases.iter().map(|c| c.q16.as_slice()).collect();
    assert!(distinct.len() >= cases.len() - 6, "only {} distinct outputs", distinct.len());
    let q = |n: &str| cases.iter().find(|c| c.name == n).unwrap().q16.clone();
    assert_ne!(q("min-range-3m"), q("max-range-20m"));
    assert_eq!(q("lrf-null"), q("range-nan"), "a NaN range acts as a null return");
}

#[test]
fn tier3_detects_a_one_lsb_change() {
    let b = blob("fusion");
    let (cases, _) = tier3("fusion");
    let model = Int8Model::new_checked(b.as_bytes()).unwrap();
    let mut state = Box::new(Int8RunState::new());
    let c = &cases[3];
    model.infer(&mut state, &frame(c));
    let mut expected = c.q16.clone();
    expected[0] ^= 1;
    assert_ne!(state.head_q16().as_slice(), expected.as_slice());
}

#[test]
fn precision_is_checked_at_load() {
    let b8 = blob("fusion");
    assert_eq!(Model::new_checked(b8.as_bytes()).err(), Some(Error::WrongPrecision));
    let b32 = AlignedBytes::read(&root().join("fixtures/blobs/fusion-random.f32.postcard")).unwrap();
    assert_eq!(Int8Model::new_checked(b32.as_bytes()).err(), Some(Error::WrongPrecision));
}

#[test]
fn a_blob_of_the_first_int8_layout_is_refused() {
    // Rewrite the fixture into the first int8 layout: every `<layer>.wt` `[out, in]` matrix
    // stored as `<layer>.w` `[in, out]` (data transposed, CRCs fixed), as `tmf convert --int8`
    // wrote before the transposed layout (docs/int8-spec.md §3).
    use tmf_host::blob_writer::{assemble, data_section, decode_header};
    use tmf_nostd::blob::CRC32;
    let b = blob("fusion");
    let mut header = decode_header(b.as_bytes()).unwrap();
    let mut data = data_section(b.as_bytes(), &header).unwrap().to_vec();
    let mut renamed = 0;
    for e in header.tensors.iter_mut().filter(|e| e.name.ends_with(".wt")) {
        let (o, i) = (e.shape[0] as usize, e.shape[1] as usize);
        let span = e.offset as usize..(e.offset + e.len) as usize;
        let wt = data[span.clone()].to_vec();
        for (k, d) in data[span.clone()].iter_mut().enumerate() {
            *d = wt[(k % o) * i + k / o];
        }
        e.crc32 = CRC32.checksum(&data[span]);
        e.shape = [i as u32, o as u32].as_slice().try_into().unwrap();
        e.name = e.name.trim_end_matches('t').try_into().unwrap();
        renamed += 1;
    }
    assert_eq!(renamed, 34);
    let old = AlignedBytes::from_bytes(&assemble(header, &data).unwrap());
    assert_eq!(Int8Model::new_checked(old.as_bytes()).err(), Some(Error::MissingTensor { name: "visible.proj.wt".try_into().unwrap() }));
    assert_eq!(Model::new_checked(old.as_bytes()).err(), Some(Error::WrongPrecision));
}

#[test]
fn int8_flags_and_observer_match_the_f32_semantics() {
    struct Rows {
        calls: usize,
        max_sum_err: f32,
    }
    impl tmf_nostd::probe::Probe for Rows {
        fn attention(&mut self, layer: usize, _head: usize, query: usize, w: &[f32]) {
            assert!(layer < 4 && (layer < 3 || query == 0));
            assert_eq!(w.len(), 130);
            self.calls += 1;
            self.max_sum_err = self.max_sum_err.max((w.iter().sum::<f32>() - 1.0).abs());
        }
    }
    let b = blob("fusion");
    let model = Int8Model::new_checked(b.as_bytes()).unwrap();
    let (cases, _) = tier3("fusion");
    let mut state = Box::new(Int8RunState::new());
    for c in &cases {
        let est = model.infer(&mut state, &frame(c));
        let rejected = c.range_m.is_some_and(|r| !(r.is_finite() && r > 0.0));
        assert_eq!(est.flags.range_rejected, rejected, "{}", c.name);
        assert_eq!(est.flags.range_used, c.range_m.is_some() && !rejected, "{}", c.name);
        assert!(est.flags.valid(), "{}", c.name);
    }
    let c = &cases[10];
    let plain = model.infer(&mut state, &frame(c));
    let mut obs = Rows { calls: 0, max_sum_err: 0.0 };
    let observed = model.infer_probed(&mut state, &frame(c), &mut obs);
    assert_eq!(plain, observed);
    assert_eq!(obs.calls, 4 * (3 * 130 + 1));
    // Q15 probabilities: each rounded to 2^-16, so a row sums to 1 within 130 · 2^-16.
    assert!(obs.max_sum_err < 130.0 / 65536.0, "{}", obs.max_sum_err);
}

#[test]
fn int8_run_state_fits_the_budget() {
    // the budgets in docs/architecture.md: int8 RAM ≤ 64 KiB (aim 48 KiB) including stack; the run state is most of it.
    assert_eq!(Int8RunState::BYTES, 37_548);
    // Much smaller than the f32 run state (114 592 bytes): under 40 % of it.
    const { assert!(Int8RunState::BYTES * 5 < tmf_nostd::RunState::BYTES * 2) };
    // What a caller holds besides: the model (weight views) is small too.
    let model_bytes = core::mem::size_of::<Int8Model<'static>>();
    println!("Int8RunState {} bytes, Int8Model {model_bytes} bytes", Int8RunState::BYTES);
    assert!(model_bytes < 4096, "{model_bytes}");
}

/// Rewrite one i32 of tensor `name` at element `at`, fixing both CRCs, and load the result.
fn load_with_edit(name: &str, at: usize, value: i32) -> Result<(), Error> {
    let edited = tmf_host::blob_writer::edit_i32(blob("fusion").as_bytes(), name, at, value).unwrap();
    Int8Model::new_checked(AlignedBytes::from_bytes(&edited).as_bytes()).map(|_| ())
}

#[test]
fn out_of_range_quantisation_parameters_are_rejected() {
    let bad = |n: &str| Err(Error::BadQuantisation { name: n.try_into().unwrap() });
    // The unedited round trip loads (so the edits below are what fails).
    let q = "layers.1.attn.q.rq";
    let shift0 = {
        let b = blob("fusion");
        let blob = tmf_nostd::blob::Blob::parse(b.as_bytes()).unwrap();
        let entry = blob.entries().find(|t| t.name == q).unwrap();
        blob.tensor_as::<i32>(&entry, tmf_nostd::blob::DType::I32).unwrap()[2 * 64]
    };
    assert_eq!(load_with_edit(q, 2 * 64, shift0), Ok(()));
    assert_eq!(load_with_edit(q, 2 * 64, 63), bad(q), "shift > 62");
    assert_eq!(load_with_edit(q, 2 * 64, 0), bad(q), "shift < 1");
    assert_eq!(load_with_edit(q, 64 + 5, -1), bad(q), "negative multiplier");
    assert_eq!(load_with_edit(q, 7, (1 << 29) + 1), bad(q), "bias beyond 2^29");
    assert_eq!(load_with_edit("layers.0.ln2", 128, 0), bad("layers.0.ln2"), "LayerNorm E = 0");
    assert_eq!(load_with_edit("norm", 129, 63), bad("norm"), "LayerNorm Q > 62");
    assert_eq!(load_with_edit("softmax.exp2", 0, 0), bad("softmax.exp2"), "exp2 entry 0");
    assert_eq!(load_with_edit("layers.3.attn.rq", 1, 0), bad("layers.3.attn.rq"), "softmax shift 0");
}

#[test]
fn a_flipped_weight_bit_is_detected() {
    let b = blob("fusion");
    let mut bytes = b.as_bytes().to_vec();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x10;
    assert!(matches!(Int8Model::new_checked(AlignedBytes::from_bytes(&bytes).as_bytes()), Err(Error::ChecksumMismatch { .. })));
}
