//! `tmf eval` machinery: scoring against simulator truth, and the report files and keys.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::path::{Path, PathBuf};
use tmf_host::engines::{discover, discover_pipelines, Engine};
use tmf_host::eval::{evaluate, json, score, summarise, write, Options};
use tmf_nostd::{Estimate, Flags, HeadOutputs};
use tmf_sim::{CaseSel, Config, Simulator};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn perfect(f: &tmf_sim::Frame) -> Estimate {
    let l = &f.labels;
    let q = |v: [f32; 4]| UnitQuaternion::new_unchecked(Quaternion::new(v[0], v[1], v[2], v[3]));
    Estimate {
        translation_m: Vector3::new(l.t[0], l.t[1], l.t[2]),
        rotation: q(l.q),
        pointing: q(l.dq),
        pointing_error_rad: 0.0,
        raw: HeadOutputs { translation: [0.0; 3], rotation: [0.0; 4], pointing: [0.0; 4] },
        flags: Flags { translation_valid: true, rotation_valid: true, pointing_valid: true, ..Flags::default() },
    }
}

#[test]
fn a_perfect_estimate_scores_zero_and_locks() {
    let sim = Simulator::new(Config::new(CaseSel::A));
    let mut uncorrected_misses = 0;
    for i in 0..40 {
        let f = sim.frame(7, i);
        let r = score(&sim, &f, &perfect(&f));
        assert!(r.t_err_m < 1e-5 && r.rot_err_deg < 0.05 && r.rot_err_sym_deg < 0.05 && r.esa < 1e-3, "{r:?}");
        // The true Δq turns the beam onto the centroid, which lies inside the body.
        assert!(r.lock, "frame {i}: corrected beam missed");
        uncorrected_misses += usize::from(!r.lock_uncorrected);
        let mut wrong = perfect(&f);
        wrong.translation_m.z += 1.0;
        assert!((score(&sim, &f, &wrong).t_err_m - 1.0).abs() < 1e-5);
    }
    // The scenario's pointing errors make the uncorrected beam miss some of the time.
    assert!(uncorrected_misses > 0);
}

#[test]
fn eval_writes_table_json_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    for (src, dst) in [("fusion-random", "tmf-net-s"), ("visual-random", "visual-baseline")] {
        std::fs::copy(root().join(format!("fixtures/blobs/{src}.f32.postcard")), dir.path().join(format!("{dst}.f32.postcard"))).unwrap();
    }
    let engines: Vec<Engine> = discover(dir.path()).unwrap();
    assert_eq!(engines.iter().map(|e| (e.model, e.precision)).collect::<Vec<_>>(), [("fusion", "f32"), ("baseline", "f32")]);
    assert!(discover_pipelines(dir.path()).unwrap().is_empty(), "no crop pose network, no pipeline");
    let opt = Options { seed: 3, frames: 3, cycle_frames: 1 };
    let r = evaluate(&engines, &[], &opt).unwrap();
    let out = dir.path().join("out");
    let table = write(&r, &opt, &out).unwrap();
    assert!(table.contains("| A | fusion | f32 |") && table.contains("| C | baseline | f32 |"));
    assert!(!table.contains("Locate → crop → estimate"));
    for f in ["table1.md", "eval.json", "fig3_translation.png", "fig3_rotation.png"] {
        assert!(std::fs::metadata(out.join(f)).unwrap().len() > 100, "{f}");
    }
    let j = json(&r, &opt);
    for case in ["A", "B", "C"] {
        for model in ["fusion", "baseline"] {
            let e = &j["cases"][case][model]["f32"];
            for key in NETWORK_KEYS {
                assert!(e[key].is_number(), "{case}.{model}.f32.{key}");
            }
            assert!(e["locator_center_err"].is_null(), "a full-frame network places no crop");
            assert_eq!(e["frames"], 3);
        }
    }
    assert!(j["pipeline"].is_null());
    assert_eq!(j["seed"], 3);
    assert_eq!(j["frames_per_case"], 3);
    assert_eq!(j["weights_sha256"].as_object().unwrap().len(), 2);
    assert_eq!(j["cycle"].as_array().unwrap().len(), 10);
    // Same seed, same figures.
    let again = evaluate(&engines, &[], &opt).unwrap();
    assert_eq!(summarise(&again.cases[1].1[0]), summarise(&r.cases[1].1[0]));
}

/// The keys of every per-case entry.
const NETWORK_KEYS: [&str; 10] =
    ["t_err_m", "t_err_median_m", "rot_err_deg", "rot_err_median_deg", "rot_lt5", "rot_lt10", "rot_err_sym_deg", "esa_score", "lock_rate", "lock_rate_uncorrected"];

/// A weights directory holding both models' full-frame networks and crop pose networks (random init).
fn pipeline_weights() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for (src, dst) in [("fusion-random", "tmf-net-s"), ("visual-random", "visual-baseline")] {
        std::fs::copy(root().join(format!("fixtures/blobs/{src}.f32.postcard")), dir.path().join(format!("{dst}.f32.postcard"))).unwrap();
        let st = std::fs::read(root().join(format!("fixtures/models/crop-{src}.safetensors"))).unwrap();
        let blob = tmf_host::convert::safetensors_to_blob(&st).unwrap();
        std::fs::write(dir.path().join(format!("{dst}-crop.f32.postcard")), blob).unwrap();
    }
    dir
}

#[test]
fn eval_runs_the_pipelines_beside_the_networks() {
    let dir = pipeline_weights();
    let (engines, pipelines) = (discover(dir.path()).unwrap(), discover_pipelines(dir.path()).unwrap());
    assert_eq!(pipelines.iter().map(|p| (p.model, p.precision)).collect::<Vec<_>>(), [("fusion", "f32"), ("baseline", "f32")]);
    let opt = Options { seed: 3, frames: 2, cycle_frames: 1 };
    let r = evaluate(&engines, &pipelines, &opt).unwrap();
    assert_eq!(r.labels.iter().map(|l| l.name()).collect::<Vec<_>>(), ["fusion f32", "baseline f32", "fusion pipeline f32", "baseline pipeline f32"]);
    let table = write(&r, &opt, &dir.path().join("out")).unwrap();
    assert!(table.contains("Locate → crop → estimate on 512×512 sensor frames") && table.contains("The full-frame networks alone"), "{table}");
    let j = json(&r, &opt);
    let p = &j["pipeline"];
    assert_eq!((p["sensor_px"].as_u64(), p["crop_px"].as_u64()), (Some(512), Some(128)));
    assert!((p["crop_extent_m"].as_f64().unwrap() - 1.8).abs() < 1e-6);
    for case in ["A", "B", "C"] {
        for model in ["fusion", "baseline"] {
            let e = &p["cases"][case][model]["f32"];
            for key in NETWORK_KEYS.iter().chain(&["locator_center_err", "locator_scale_err", "range_sized"]) {
                assert!(e[key].is_number(), "pipeline.{case}.{model}.f32.{key}");
            }
            assert_eq!(e["frames"], 2);
            // The networks' entries are still the networks'.
            assert!(j["cases"][case][model]["f32"]["locator_center_err"].is_null());
        }
    }
    assert_eq!(p["fusion_minus_baseline"].as_array().unwrap().len(), 3);
    assert!(j["cycle"][0]["fusion_pipeline_f32"]["t_err_m"].is_number());
    assert_eq!(j["weights_sha256"].as_object().unwrap().len(), 4);
    // The fusion pipeline sizes its crops by the LRF when the guard admits the range; the visual one never.
    let sized = |m: &str| p["cases"]["A"][m]["f32"]["range_sized"].as_f64().unwrap();
    assert_eq!(sized("baseline"), 0.0);
    assert!(sized("fusion") > 0.0);
}

#[test]
fn int8_pipelines_run_when_their_blobs_are_present() {
    let dir = pipeline_weights();
    for (src, dst) in [("fusion-random", "tmf-net-s"), ("visual-random", "visual-baseline")] {
        std::fs::copy(root().join(format!("fixtures/blobs/{src}.int8.postcard")), dir.path().join(format!("{dst}.int8.postcard"))).unwrap();
        std::fs::copy(root().join(format!("fixtures/blobs/crop-{src}.int8.postcard")), dir.path().join(format!("{dst}-crop.int8.postcard"))).unwrap();
    }
    let pipelines = discover_pipelines(dir.path()).unwrap();
    let kinds: Vec<_> = pipelines.iter().map(|p| (p.model, p.precision)).collect();
    assert_eq!(kinds, [("fusion", "f32"), ("baseline", "f32"), ("fusion", "int8"), ("baseline", "int8")]);
    let opt = Options { seed: 3, frames: 1, cycle_frames: 1 };
    let r = evaluate(&discover(dir.path()).unwrap(), &pipelines, &opt).unwrap();
    let j = json(&r, &opt);
    for model in ["fusion", "baseline"] {
        assert!(j["pipeline"]["cases"]["A"][model]["int8"]["t_err_m"].is_number(), "pipeline.A.{model}.int8");
    }
    // An int8 crop pose network without its int8 locator is named.
    std::fs::remove_file(dir.path().join("tmf-net-s.int8.postcard")).unwrap();
    let err = discover_pipelines(dir.path()).err().unwrap().to_string();
    assert!(err.contains("tmf-net-s.int8.postcard"), "{err}");
}

#[test]
fn a_lone_crop_pose_network_is_named() {
    let dir = pipeline_weights();
    std::fs::remove_file(dir.path().join("visual-baseline-crop.f32.postcard")).unwrap();
    let err = discover_pipelines(dir.path()).err().unwrap().to_string();
    assert!(err.contains("visual-baseline-crop.f32.postcard") && err.contains("missing"), "{err}");
}

#[test]
fn missing_weights_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let err = discover(dir.path()).err().unwrap().to_string();
    assert!(err.contains("tmf-net-s.f32.postcard") && err.contains("missing"), "{err}");
}
