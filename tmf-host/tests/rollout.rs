//! The observer-based attention rollout of `tmf saliency` equals a PyTorch (float64)
//! rollout of the same model on the same frame (`fixtures/tier1/rollout-fusion.safetensors`,
//! written by `training/make_golden.py`).

use std::path::{Path, PathBuf};
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::Tier1;
use tmf_host::saliency::{shares, Rollout};
use tmf_nostd::{Frame, Model, RunState};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

#[test]
fn rollout_matches_pytorch() {
    let bytes = std::fs::read(root().join("fixtures/tier1/rollout-fusion.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let index: usize = meta.metadata().as_ref().unwrap()["case_index"].parse().unwrap();
    let expected: Vec<f64> = st.tensor("rollout").unwrap().data().chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap())).collect();

    let blob = AlignedBytes::read(&root().join("fixtures/blobs/fusion-random.f32.postcard")).unwrap();
    let model = Model::new_checked(blob.as_bytes()).unwrap();
    let tier1 = Tier1::read(&root().join("fixtures/tier1/fusion.safetensors")).unwrap();
    let case = &tier1.cases[index];
    let mut rollout = Rollout::new(130);
    let mut state = Box::new(RunState::new());
    model.infer_probed(&mut state, &Frame { visible: &case.visible, thermal: &case.thermal, range_m: case.range_m }, &mut rollout);
    let got = rollout.cls_row();

    assert_eq!(got.len(), expected.len());
    let max_err = got.iter().zip(&expected).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    // f32 attention weights (relative error ~1e-6) rolled through four layers in f64.
    assert!(max_err < 1e-6, "max |rollout - PyTorch| = {max_err}");
    assert!((got.iter().sum::<f64>() - 1.0).abs() < 1e-9);
    // Not a flat map: the rollout must discriminate between tokens.
    let (lo, hi) = got.iter().fold((f64::MAX, 0.0f64), |(a, b), &v| (a.min(v), b.max(v)));
    assert!(hi > 2.0 * lo, "rollout is flat: {lo} .. {hi}");
    let s = shares(&got);
    assert!((s.iter().sum::<f64>() - 1.0).abs() < 1e-9);
}
