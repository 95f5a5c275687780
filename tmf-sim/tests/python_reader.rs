//! The shards are readable from Python: runs `tests/read_shard.py` (numpy + safetensors, installed by
//! scripts/test.sh) on freshly generated datasets of each image kind.

use tmf_sim::cli::{run, ShardSpec, SimulateArgs};
use tmf_sim::shard::ImageKind;
use tmf_sim::CaseSel;

#[test]
fn python_reader_accepts_a_generated_dataset() {
    for image in [ImageKind::Sensor, ImageKind::Binned, ImageKind::Render] {
        read_back(image);
    }
}

fn read_back(image: ImageKind) {
    let out = std::env::temp_dir().join(format!("tmf-sim-py-{}-{image:?}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    // Two jobs into one directory: the reader must accept the union of partial manifests too.
    for index in 0..2 {
        let args = SimulateArgs {
            out: out.clone(),
            frames: 40,
            sequence: None,
            rate_hz: 1.0,
            seed: 8,
            case: CaseSel::Mixed,
            image,
            shard: Some(ShardSpec { index, count: 2 }),
            preview: 0,
            threads: Some(2),
            frames_per_shard: 10,
        };
        run(&args).unwrap();
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/read_shard.py");
    let res = std::process::Command::new("python3")
        .arg(script)
        .arg(&out)
        .output()
        .expect("python3 must be installed (scripts/test.sh installs numpy and safetensors)");
    let stdout = String::from_utf8_lossy(&res.stdout);
    assert!(
        res.status.success(),
        "read_shard.py failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&res.stderr)
    );
    assert!(stdout.contains("40 frames in 4 shard(s): OK"), "{image:?}: {stdout}");
    let _ = std::fs::remove_dir_all(&out);
}
