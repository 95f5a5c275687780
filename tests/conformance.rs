//! Tiers 1 and 2 of the golden vectors (docs/architecture.md, golden tiers) for both modality sets.
//!
//! Tier 1: the crate agrees with the float64 PyTorch reference within
//! `tmf_host::fixtures::TIER1_TOLERANCE` on every output. Tier 2: the crate reproduces the
//! frozen f32 bits exactly (run this test in debug, release and `-C target-cpu=native`).
//!
//! Sets: the fixed-seed random-init models (`fusion`, `visual`; also the basis of the
//! firmware, C ABI and int8 suites) and the shipped trained weights (`trained-fusion`,
//! `trained-visual`: trained activation ranges, real simulator frames among the cases).

use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::{self, Tier1, Tier2, TIER1_TOLERANCE};
use tmf_nostd::{ModalitySet, Model};

/// (set, blob, modalities).
const SETS: [(&str, &str, ModalitySet); 4] = [
    ("fusion", "fixtures/blobs/fusion-random.f32.postcard", ModalitySet::Fusion),
    ("visual", "fixtures/blobs/visual-random.f32.postcard", ModalitySet::Visual),
    ("trained-fusion", "weights/tmf-net-s.f32.postcard", ModalitySet::Fusion),
    ("trained-visual", "weights/visual-baseline.f32.postcard", ModalitySet::Visual),
];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn load(set: &str) -> (AlignedBytes, Tier1) {
    let (_, path, _) = SETS.iter().find(|s| s.0 == set).unwrap();
    let blob = AlignedBytes::read(&root().join(path)).unwrap();
    let tier1 = Tier1::read(&root().join(format!("fixtures/tier1/{set}.safetensors"))).unwrap();
    (blob, tier1)
}

#[test]
fn tier1_matches_pytorch_within_tolerance() {
    for (set, _, modalities) in SETS {
        let (blob, tier1) = load(set);
        let model = Model::new_checked(blob.as_bytes()).unwrap();
        assert_eq!(model.modalities(), modalities);
        assert_eq!(tier1.modalities, set.trim_start_matches("trained-"));
        assert!(tier1.cases.len() >= 16, "{set}: only {} cases", tier1.cases.len());
        let e = fixtures::tier1_errors(&model, &tier1).unwrap();
        println!("{set}: {e:?}");
        assert!(e.max() <= TIER1_TOLERANCE, "{set}: {e:?} exceeds {TIER1_TOLERANCE}");
    }
}

#[test]
fn tier1_covers_the_edge_cases() {
    let (_, tier1) = load("fusion");
    let names: Vec<&str> = tier1.cases.iter().map(|c| c.name.as_str()).collect();
    for needed in ["zero-image", "saturated-image", "lrf-null", "min-range-3m", "max-range-20m", "range-nan"] {
        assert!(names.contains(&needed), "missing case {needed}");
    }
    let null = tier1.cases.iter().find(|c| c.name == "lrf-null").unwrap();
    assert_eq!(null.range_m, None);
    assert!(!null.expected.range_used);
}

#[test]
fn tier2_reproduces_frozen_bits() {
    for (set, _, _) in SETS {
        let (blob, tier1) = load(set);
        let model = Model::new_checked(blob.as_bytes()).unwrap();
        let text = std::fs::read_to_string(root().join(format!("fixtures/tier2/{set}.json"))).unwrap();
        let frozen: Tier2 = serde_json::from_str(&text).unwrap();
        assert_eq!(frozen.provenance.blob_sha256, fixtures::sha256_hex(blob.as_bytes()), "{set}: tier 2 was frozen for another blob");
        let bad = fixtures::tier2_mismatches(&model, &tier1, &frozen).unwrap();
        assert!(bad.is_empty(), "{set}: bits differ on {bad:?}");
    }
}

#[test]
fn tier2_detects_a_one_ulp_change() {
    let (blob, tier1) = load("fusion");
    let model = Model::new_checked(blob.as_bytes()).unwrap();
    let text = std::fs::read_to_string(root().join("fixtures/tier2/fusion.json")).unwrap();
    let mut frozen: Tier2 = serde_json::from_str(&text).unwrap();
    let word = &mut frozen.cases[3].bits[0];
    let v = u32::from_str_radix(word.trim_start_matches("0x"), 16).unwrap() ^ 1;
    *word = format!("{v:#010x}");
    let bad = fixtures::tier2_mismatches(&model, &tier1, &frozen).unwrap();
    assert_eq!(bad, vec![tier1.cases[3].name.clone()]);
}

#[test]
fn parameter_count_matches_the_blob() {
    for (set, _, modalities) in SETS {
        let (blob, _) = load(set);
        let parsed = tmf_nostd::blob::Blob::parse(blob.as_bytes()).unwrap();
        let stored: usize = parsed.entries().filter(|t| t.name != "fourier.b").map(|t| t.elements().unwrap()).sum();
        assert_eq!(stored, modalities.parameters(), "{set}");
    }
    assert_eq!(ModalitySet::Fusion.parameters(), 261_131);
    assert!(ModalitySet::Fusion.macs() <= 50_000_000);
}

#[test]
fn the_probe_sees_every_attention_row_and_changes_nothing() {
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
    let (blob, tier1) = load("fusion");
    let model = Model::new_checked(blob.as_bytes()).unwrap();
    let case = &tier1.cases[10];
    let frame = tmf_nostd::Frame { visible: &case.visible, thermal: &case.thermal, range_m: case.range_m };
    let mut state = Box::new(tmf_nostd::RunState::new());
    let plain = model.infer(&mut state, &frame);
    let mut obs = Rows { calls: 0, max_sum_err: 0.0 };
    let observed = model.infer_probed(&mut state, &frame, &mut obs);
    assert_eq!(plain, observed);
    assert_eq!(obs.calls, 4 * (3 * 130 + 1));
    assert!(obs.max_sum_err < 1e-5);
}

/// The kernel tier of this run is the one asked for: `scripts/test.sh` runs the golden tiers
/// once per tier this CPU has (`TMF_KERNELS`), and this proves each run used the tier it names.
#[cfg(target_arch = "x86_64")]
#[test]
fn the_golden_tiers_run_in_the_requested_kernel_tier() {
    use tmf_nostd::dispatch::{kernel_tier, KernelTier};
    let tier = kernel_tier();
    eprintln!("kernel tier: {} (this CPU's highest: {})", tier.name(), KernelTier::detected().name());
    if let Ok(name) = std::env::var("TMF_KERNELS") {
        assert_eq!(Some(tier), KernelTier::from_name(&name), "TMF_KERNELS={name}: not a tier this CPU and build run");
    }
}
