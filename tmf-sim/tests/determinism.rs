//! Byte identity across thread counts and across `--shard i/n` splits, and CLI input errors.

use clap::Parser;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tmf_sim::cli::{parse_shard, run, SimulateArgs};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tmf-sim-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect()
}

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: SimulateArgs,
}

fn args(v: &[&str]) -> SimulateArgs {
    Cli::try_parse_from(std::iter::once("simulate").chain(v.iter().copied()))
        .unwrap()
        .args
}

#[test]
fn one_and_two_threads_and_shards_are_byte_identical() {
    let (d1, d2, s0, s1) = (tmp("t1"), tmp("t2"), tmp("s0"), tmp("s1"));
    let common = [
        "--frames",
        "50",
        "--seed",
        "99",
        "--case",
        "mixed",
        "--frames-per-shard",
        "12",
        "--image",
        "render",
    ];
    let with = |out: &Path, extra: &[&str]| {
        let mut v: Vec<&str> = vec!["--out", out.to_str().unwrap()];
        v.extend(common);
        v.extend(extra);
        run(&args(&v)).unwrap();
    };
    with(&d1, &["--threads", "1"]);
    with(&d2, &["--threads", "2"]);
    with(&s0, &["--threads", "2", "--shard", "0/2"]);
    with(&s1, &["--threads", "1", "--shard", "1/2"]);
    let (f1, f2) = (files(&d1), files(&d2));
    assert_eq!(f1.len(), 5 + 1, "5 shards (50 frames / 12) + manifest");
    assert_eq!(f1, f2, "1 vs 2 threads differ");
    // Union of the two jobs' shard files = the unsharded shard files, byte for byte.
    let mut union = BTreeMap::new();
    let (a, b) = (files(&s0), files(&s1));
    for (k, v) in a
        .iter()
        .chain(b.iter())
        .filter(|(k, _)| k.starts_with("shard-"))
    {
        assert!(
            union.insert(k.clone(), v.clone()).is_none(),
            "{k} written by both jobs"
        );
    }
    let whole: BTreeMap<_, _> = f1
        .into_iter()
        .filter(|(k, _)| k.starts_with("shard-"))
        .collect();
    assert_eq!(union, whole);
    // Partial manifests list exactly the full manifest's shard entries between them.
    let shards = |bytes: &[u8]| -> Vec<serde_json::Value> {
        let v: serde_json::Value = serde_json::from_slice(bytes).unwrap();
        v["shards"].as_array().unwrap().clone()
    };
    let mut parts = shards(&a["manifest-0-of-2.json"]);
    parts.extend(shards(&b["manifest-1-of-2.json"]));
    assert_eq!(parts, shards(&f2["manifest.json"]));
    for d in [d1, d2, s0, s1] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn frames_are_independent_of_generation_order() {
    let sim = tmf_sim::Simulator::new(tmf_sim::Config::new(tmf_sim::CaseSel::Mixed));
    let a = sim.frame(5, 17);
    let _ = sim.frame(5, 3);
    let b = sim.frame(5, 17);
    assert_eq!(a.visible, b.visible);
    assert_eq!(a.thermal, b.thermal);
    // The one-shot helper gives the same frame as a long-lived simulator.
    let d = tmf_sim::generate_frame(&sim.config, 5, 17);
    assert_eq!(a.visible, d.visible);
    assert_eq!(a.thermal, d.thermal);
    assert_eq!(a.labels.q, d.labels.q);
    let c = sim.frame(6, 17);
    assert_ne!(a.visible, c.visible, "seed must matter");
}

#[test]
fn bad_input_is_a_clear_error() {
    assert!(parse_shard("2/2").unwrap_err().contains("0 <= I < N"));
    assert!(parse_shard("x").unwrap_err().contains("I/N"));
    assert!(parse_shard("1/0").is_err());
    assert!(Cli::try_parse_from([
        "simulate", "--out", "x", "--frames", "1", "--seed", "1", "--case", "D"
    ])
    .is_err());
    assert!(
        Cli::try_parse_from(["simulate", "--out", "x", "--frames", "-3", "--seed", "1"]).is_err()
    );
    let out = tmp("bad");
    let o = out.to_str().unwrap();
    let e = run(&args(&["--out", o, "--frames", "0", "--seed", "1"]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("--frames") && !e.contains('\n'), "{e}");
    let e = run(&args(&[
        "--out",
        o,
        "--frames",
        "5",
        "--seed",
        "1",
        "--threads",
        "0",
    ]))
    .unwrap_err()
    .to_string();
    assert!(e.contains("--threads"), "{e}");
    let e = run(&args(&[
        "--out", o, "--frames", "5", "--seed", "1", "--shard", "0/2",
    ]))
    .unwrap_err()
    .to_string();
    assert!(e.contains("empty"), "{e}");
    // An output path that is a file cannot become a directory.
    let f = tmp("file");
    std::fs::write(&f, b"x").unwrap();
    let e = run(&args(&[
        "--out",
        f.to_str().unwrap(),
        "--frames",
        "2",
        "--seed",
        "1",
    ]))
    .unwrap_err();
    assert!(
        format!("{e:#}").contains("cannot create output directory"),
        "{e:#}"
    );
    let _ = std::fs::remove_file(f);
}

#[test]
fn shard_reads_back_with_the_documented_tensors() {
    use safetensors::SafeTensors;
    let sim = tmf_sim::Simulator::new(tmf_sim::Config::new(tmf_sim::CaseSel::Mixed));
    let frames: Vec<_> = (40..46).map(|i| sim.frame(3, i)).collect();
    let bytes = tmf_sim::shard::encode_shard(&frames).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut names: Vec<String> = st.names().into_iter().map(|s| s.to_string()).collect();
    names.sort();
    let mut want: Vec<String> = tmf_sim::shard::TENSORS
        .iter()
        .map(|t| t.0.to_string())
        .collect();
    want.sort();
    assert_eq!(names, want);
    for ((name, dtype, _), (_, _, shape)) in tmf_sim::shard::TENSORS.iter().zip(tmf_sim::shard::tensor_shapes(128)) {
        let t = st.tensor(name).unwrap();
        assert_eq!(format!("{:?}", t.dtype()), *dtype, "{name}");
        let mut s = vec![6];
        s.extend_from_slice(&shape);
        assert_eq!(t.shape(), &s[..], "{name}");
    }
    let vis = st.tensor("visible").unwrap();
    assert_eq!(
        &vis.data()[128 * 128..2 * 128 * 128],
        &frames[1].visible[..]
    );
    let idx = st.tensor("frame_index").unwrap();
    let got: Vec<i64> = idx
        .data()
        .chunks(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert_eq!(got, (40..46).collect::<Vec<i64>>());
    let rv = st.tensor("range_valid").unwrap().data().to_vec();
    let rm = st.tensor("range_m").unwrap();
    for (k, c) in rm.data().chunks(4).enumerate() {
        let r = f32::from_le_bytes(c.try_into().unwrap());
        assert_eq!(r.is_nan(), rv[k] == 0);
    }
    // The label range truth agrees with ray casting the stored pose along the stored beam.
    for f in &frames {
        let r = sim
            .tango
            .ray_hit(&nalgebra::Vector3::zeros(), &f.beam_c, &f.pose);
        assert_eq!(r.is_some(), f.labels.range_valid);
        if let Some(r) = r {
            assert!((r as f32 - f.labels.range_true_m).abs() < 1e-5);
        }
    }
}

#[test]
fn the_default_dataset_is_sensor_frames() {
    use safetensors::SafeTensors;
    let out = tmp("sensor");
    run(&args(&["--out", out.to_str().unwrap(), "--frames", "4", "--seed", "5"])).unwrap();
    let bytes = std::fs::read(out.join("shard-00000.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.tensor("visible").unwrap().shape(), &[4, 512, 512]);
    assert_eq!(st.tensor("thermal").unwrap().shape(), &[4, 512, 512]);
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["image"], "sensor");
    assert_eq!(m["tensors"][0][2], serde_json::json!([512, 512]));
    // The same frames as the library's sensor frames, and `--image binned` is their crate binning.
    let sim = tmf_sim::Simulator::new(tmf_sim::Config::new(tmf_sim::CaseSel::Mixed));
    let f = sim.sensor_frame(5, 2);
    assert_eq!(&st.tensor("visible").unwrap().data()[2 * 512 * 512..3 * 512 * 512], &f.visible[..]);
    let binned = tmp("binned");
    run(&args(&["--out", binned.to_str().unwrap(), "--frames", "4", "--seed", "5", "--image", "binned"])).unwrap();
    let bytes = std::fs::read(binned.join("shard-00000.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut want = [0u8; 128 * 128];
    tmf_nostd::crop::bin4(f.visible.as_slice().try_into().unwrap(), &mut want);
    assert_eq!(&st.tensor("visible").unwrap().data()[2 * 128 * 128..3 * 128 * 128], &want[..]);
    let _ = std::fs::remove_dir_all(out);
    let _ = std::fs::remove_dir_all(binned);
}

#[test]
fn sequences_are_byte_identical_across_threads_and_shards_and_carry_their_time_labels() {
    let (d1, d2, s1) = (tmp("q1"), tmp("q2"), tmp("qs1"));
    let with = |out: &Path, extra: &[&str]| {
        let mut v: Vec<&str> = vec!["--out", out.to_str().unwrap(), "--sequence", "3", "--frames", "4", "--seed", "17", "--image", "binned"];
        v.extend(extra);
        run(&args(&v)).unwrap();
    };
    with(&d1, &["--threads", "1"]);
    with(&d2, &["--threads", "2"]);
    with(&s1, &["--threads", "2", "--shard", "1/3"]);
    let (f1, f2, fs) = (files(&d1), files(&d2), files(&s1));
    assert_eq!(f1.len(), 3 + 1, "one shard per sequence + manifest");
    assert_eq!(f1, f2, "1 vs 2 threads differ");
    assert_eq!(fs["shard-00001.safetensors"], f1["shard-00001.safetensors"], "job 1/3 is sequence 1");
    let bytes = &f1["shard-00002.safetensors"];
    let st = safetensors::SafeTensors::deserialize(bytes).unwrap();
    let f32s = |n: &str| -> Vec<f32> { st.tensor(n).unwrap().data().chunks(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect() };
    let i64s = |n: &str| -> Vec<i64> { st.tensor(n).unwrap().data().chunks(8).map(|c| i64::from_le_bytes(c.try_into().unwrap())).collect() };
    assert_eq!(f32s("time_s"), vec![0.0, 1.0, 2.0, 3.0]);
    assert_eq!((i64s("sequence"), i64s("step")), (vec![2; 4], vec![0, 1, 2, 3]));
    // The centroid moves by its labelled velocity from one second to the next.
    let (c, v) = (f32s("centroid_c"), f32s("velocity_c"));
    for k in 0..3 {
        for a in 0..3 {
            let moved = c[3 * (k + 1) + a] - c[3 * k + a];
            assert!((moved - v[3 * k + a]).abs() < 1e-3, "step {k} axis {a}: {moved} vs {}", v[3 * k + a]);
        }
    }
    assert_eq!(st.tensor("visible").unwrap().shape(), &[4, 128, 128]);
    let m: serde_json::Value = serde_json::from_slice(&f1["manifest.json"]).unwrap();
    assert_eq!(m["sequence"]["frames"], 4);
    assert!(m["tensors"].as_array().unwrap().iter().any(|t| t[0] == "omega_c"));
    // Independent frames keep their manifest without a sequence key.
    for d in [d1, d2, s1] {
        let _ = std::fs::remove_dir_all(d);
    }
}
