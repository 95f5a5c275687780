//! `tmf track-eval`: the shipped pipelines on a short sequence, frame by frame and tracked; the
//! report's keys; filter overrides and bad arguments as named errors.

use std::path::{Path, PathBuf};
use tmf_host::engines::discover_pipelines;
use tmf_host::track_eval::{evaluate, override_config, table, write, TrackOptions};
use tmf_nostd::track::TrackConfig;
use tmf_sim::SequenceConfig;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

#[test]
fn a_short_sequence_is_flown_both_ways_and_reported() {
    let pipelines = discover_pipelines(&root().join("weights")).unwrap();
    assert_eq!(pipelines.len(), 4, "the shipped weights hold both crop pose networks in f32 and int8");
    let opt = TrackOptions { seed: 3, sequences: 1, sequence: SequenceConfig { frames: 40, ..SequenceConfig::default() }, config: TrackConfig::DEFAULT };
    let (results, views) = evaluate(&pipelines, &opt).unwrap();
    let out = std::env::temp_dir().join(format!("tmf-track-eval-{}", std::process::id()));
    write(&results, &views, 1.0, &out).unwrap();
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("track.json")).unwrap()).unwrap();
    for name in ["fusion_pipeline_f32", "baseline_pipeline_f32", "fusion_pipeline_int8", "baseline_pipeline_int8"] {
        let p = &json["pipelines"][name];
        for key in ["t_err_m", "rot_err_deg", "t_err_null_m", "lock_rate"] {
            assert!(p["frame_by_frame"].get(key).is_some() && p["tracked"].get(key).is_some(), "{name}.{key}");
        }
        for key in ["divergences", "losses", "nees_mean"] {
            assert!(p["tracked"][key].is_number(), "{name}.tracked.{key}");
        }
        assert_eq!(p["frame_by_frame"]["frames"], 40);
        let lock = p["tracked"]["lock_rate"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&lock));
    }
    assert!(json["lock_rate_open_loop"].is_number());
    assert_eq!(json["filter"]["correlation_frames"], 30.0);
    // The fusion pipeline with the filter on a 40 s hold: the filter has a state on nearly every frame.
    let fusion = &results.pipelines["fusion_pipeline_f32"];
    assert!(fusion.tracked.healthy_rate.unwrap() > 0.9);
    assert!(fusion.tracked.t_err_m.is_finite() && fusion.frame_by_frame.t_err_m.is_finite());
    assert!(table(&results).contains("| fusion_pipeline_f32 | tracked |"));
    let png = std::fs::read(out.join("track.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn filter_overrides_are_checked() {
    let mut c = TrackConfig::DEFAULT;
    override_config(&mut c, &["correlation_frames=10".into(), "max_rejections=3".into()]).unwrap();
    assert_eq!((c.correlation_frames, c.max_rejections), (10.0, 3));
    for bad in ["correlation_frames", "no_such=1", "pose_gate=abc", "attitude_sigma_rad=-1", "correlation_frames=0.5"] {
        let mut c = TrackConfig::DEFAULT;
        assert!(override_config(&mut c, &[bad.into()]).is_err(), "{bad} accepted");
    }
}

#[test]
fn bad_arguments_are_named_errors() {
    let tmf = env!("CARGO_BIN_EXE_tmf");
    for (args, says) in [
        (vec!["--sequences", "0"], "--sequences and --frames must be at least 1"),
        (vec!["--rate-hz", "0"], "--rate-hz must be positive"),
        (vec!["--set", "bogus=1"], "no filter constant"),
        (vec!["--weights-dir", "/nonexistent-tmf"], "no pipelines"),
    ] {
        let out = std::process::Command::new(tmf).arg("track-eval").args(&args).current_dir(root()).output().unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{args:?}: {err}");
    }
}
