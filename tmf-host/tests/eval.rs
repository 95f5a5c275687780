//! `tmf eval` machinery: scoring against simulator truth, and the report files and keys.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::path::{Path, PathBuf};
use tmf_host::engines::{discover, Engine};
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
    let opt = Options { seed: 3, frames: 3, cycle_frames: 1 };
    let r = evaluate(&engines, &opt).unwrap();
    let out = dir.path().join("out");
    let table = write(&engines, &r, &opt, &out).unwrap();
    assert!(table.contains("| A | fusion | f32 |") && table.contains("| C | baseline | f32 |"));
    for f in ["table1.md", "eval.json", "fig3_translation.png", "fig3_rotation.png"] {
        assert!(std::fs::metadata(out.join(f)).unwrap().len() > 100, "{f}");
    }
    let j = json(&engines, &r, &opt);
    for case in ["A", "B", "C"] {
        for model in ["fusion", "baseline"] {
            let e = &j["cases"][case][model]["f32"];
            for key in ["t_err_m", "rot_err_deg", "rot_err_sym_deg", "esa_score", "lock_rate", "lock_rate_uncorrected"] {
                assert!(e[key].is_number(), "{case}.{model}.f32.{key}");
            }
            assert_eq!(e["frames"], 3);
        }
    }
    assert_eq!(j["seed"], 3);
    assert_eq!(j["frames_per_case"], 3);
    assert_eq!(j["weights_sha256"].as_object().unwrap().len(), 2);
    assert_eq!(j["cycle"].as_array().unwrap().len(), 10);
    // Same seed, same figures.
    let again = evaluate(&engines, &opt).unwrap();
    assert_eq!(summarise(&again.cases[1].1[0]), summarise(&r.cases[1].1[0]));
}

#[test]
fn missing_weights_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let err = discover(dir.path()).err().unwrap().to_string();
    assert!(err.contains("tmf-net-s.f32.postcard") && err.contains("missing"), "{err}");
}
