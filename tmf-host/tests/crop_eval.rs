//! `tmf crop-eval` on a few simulator crop windows (as `tmf-sim`'s `crop_pilot` example writes them)
//! with the fixture crop pose network: it reads shards and windows, scores every frame, and rejects
//! a directory without shards and a blob of the wrong network.

use safetensors::{tensor::TensorView, Dtype};
use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_sim::shard::encode_shard;
use tmf_sim::{CaseSel, Config, CropJitter, Simulator};
use tmf_nostd::views::Views;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn crop_eval_scores_every_window() {
    let dir = std::env::temp_dir().join(format!("tmf-crop-eval-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let sim = Simulator::new(Config::new(CaseSel::A));
    let jitter = CropJitter { extent_m: 1.8, centre_frac: 0.1, scale_frac: 0.15 };
    let (frames, windows): (Vec<_>, Vec<_>) = (0..3).map(|i| sim.frame_in(77, i, Some(&jitter))).unzip();
    std::fs::write(dir.join("shard-00000.safetensors"), encode_shard(&frames).unwrap()).unwrap();
    let crop: Vec<u8> = windows.iter().flat_map(|w| { let w = w.unwrap(); [w.u as f32, w.v as f32, w.side as f32] }).flat_map(f32::to_le_bytes).collect();
    let view = TensorView::new(Dtype::F32, vec![3, 3], &crop).unwrap();
    std::fs::write(dir.join("crop-00000.safetensors"), safetensors::serialize([("crop", &view)], None).unwrap()).unwrap();

    let blob = AlignedBytes::read(&root().join("fixtures/blobs/crop-fusion-random.f32.postcard")).unwrap();
    let r = tmf_host::crop_eval::crop_eval(&blob, &dir, 0, Views::One).unwrap();
    assert_eq!(r.frames, 3);
    assert!((0.0..=180.0).contains(&r.phi_mean_deg) && r.sym_mean_deg <= r.phi_mean_deg + 1e-9);
    assert!((0.0..=1.0).contains(&r.tie_break_accuracy) && (0.0..=1.0).contains(&r.valid));
    assert_eq!(tmf_host::crop_eval::crop_eval(&blob, &dir, 2, Views::One).unwrap().frames, 2);

    let full = AlignedBytes::read(&root().join("fixtures/blobs/fusion-random.f32.postcard")).unwrap();
    assert!(tmf_host::crop_eval::crop_eval(&full, &dir, 0, Views::One).is_err());
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    assert!(tmf_host::crop_eval::crop_eval(&blob, &empty, 0, Views::One).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}
