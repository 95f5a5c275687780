//! Locate → crop → estimate against an independent reference of the whole pipeline (tier 1):
//! `training/pipeline_ref.py` (the numpy binning and crop of `docs/crop-spec.md`, both networks in
//! float64 PyTorch, the guard and the window written again in Python) on simulator sensor frames,
//! with the edge cases a flight pipeline meets: a null return, a contended short return, a far
//! return that clamps the crop side, the target moved towards the frame's corner.
//!
//! The fixture records, not the 512×512 frames, but their (seed, index) and SHA-256: the frames are
//! rendered again here, so a simulator change is a named failure, not a silent drift. Compared: the
//! locator's raw heads and the pose network's raw heads within the tier-1 tolerance; the range
//! decision and the window exactly, except where the reference lies within `MARGIN` of a rounding
//! boundary (its f64 locator output and the crate's f32 one differ by ~1e-6); the crop bytes through
//! their SHA-256. Regenerate: the commands in `training/pipeline_ref.py`.
//!
//! The int8 pipeline has the same fixture in tier 3 (`fixtures/tier3/pipeline-*.safetensors`,
//! `pipeline_ref.py --int8`: both stages by the numpy integer reference `int8_ref.py`): there the
//! head outputs must match bit for bit.

use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::{sha256_hex, TIER1_TOLERANCE};
use tmf_nostd::crop::{SENSOR, SENSOR_PIXELS};
use tmf_nostd::pipeline::{Int8Pipeline, Int8PipelineState, Pipeline, PipelineEstimate, PipelineState, SensorFrame};
use tmf_sim::{CaseSel, Config, Simulator};

/// Rounding margin (px, m) under which the window or the guard decision may legitimately differ.
const MARGIN: f64 = 1e-3;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn f64s(st: &safetensors::SafeTensors<'_>, name: &str) -> Vec<f64> {
    st.tensor(name).unwrap().data().chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap())).collect()
}

/// The frame content moved down and right by `d` pixels, zero fill (as `pipeline_ref.shift`).
fn shift<T: Copy + Default>(img: &[T], d: usize) -> Vec<T> {
    let mut out = vec![T::default(); img.len()];
    for r in d..SENSOR {
        for c in d..SENSOR {
            out[r * SENSOR + c] = img[(r - d) * SENSOR + c - d];
        }
    }
    out
}

fn max_err(a: &[f32], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| (f64::from(x) - y).abs()).fold(0.0, f64::max)
}

/// One pipeline pass on a sensor frame: the estimate and the crop bytes it read.
type Pass<'b> = Box<dyn FnMut(&SensorFrame<'_>) -> (PipelineEstimate, Vec<u8>) + 'b>;

/// Which pipeline a fixture is for: f32 (tier 1, within [`TIER1_TOLERANCE`]) or int8 (tier 3, exact).
#[derive(Clone, Copy, PartialEq)]
enum Precision {
    F32,
    Int8,
}

fn check(modalities: &str, locator: &str, pose: &str, precision: Precision) {
    let (tier, tolerance) = match precision {
        Precision::F32 => ("tier1", TIER1_TOLERANCE),
        Precision::Int8 => ("tier3", 0.0),
    };
    let bytes = std::fs::read(root().join(format!("fixtures/{tier}/pipeline-{modalities}.safetensors"))).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap();
    assert_eq!(meta["case_selection"], "mixed");
    let seed: u64 = meta["seed"].parse().unwrap();
    let cases: Vec<serde_json::Value> = serde_json::from_str(&meta["cases"]).unwrap();
    let (t, q, dq) = (f64s(&st, "locator.raw.translation"), f64s(&st, "locator.raw.rotation"), f64s(&st, "locator.raw.pointing"));
    let (kp, tie) = (f64s(&st, "pose.raw.keypoints"), f64s(&st, "pose.raw.tie_break"));
    let (wm, gm) = (f64s(&st, "window_margin_px"), f64s(&st, "guard_margin_m"));
    let used = st.tensor("range_used").unwrap().data().to_vec();
    let windows: Vec<i32> = st.tensor("window").unwrap().data().chunks_exact(4).map(|b| i32::from_le_bytes(b.try_into().unwrap())).collect();
    let (lb, pb) = (AlignedBytes::read(&root().join(locator)).unwrap(), AlignedBytes::read(&root().join(pose)).unwrap());
    if precision == Precision::Int8 {
        assert_eq!(meta["locator_sha256"], sha256_hex(lb.as_bytes()), "tier 3 was made for another locator blob");
        assert_eq!(meta["pose_sha256"], sha256_hex(pb.as_bytes()), "tier 3 was made for another pose blob");
    }
    // One pass and the crops it read.
    let mut run: Pass<'_> = match precision {
        Precision::F32 => {
            let p = Pipeline::new_checked(lb.as_bytes(), pb.as_bytes()).unwrap();
            let mut state = Box::new(PipelineState::new());
            Box::new(move |f| {
                let e = p.infer(&mut state, f);
                (e, crop_bytes(state.crops()))
            })
        }
        Precision::Int8 => {
            let p = Int8Pipeline::new_checked(lb.as_bytes(), pb.as_bytes()).unwrap();
            let mut state = Box::new(Int8PipelineState::new());
            Box::new(move |f| {
                let e = p.infer(&mut state, f);
                (e, crop_bytes(state.crops()))
            })
        }
    };
    let sim = Simulator::new(Config::new(CaseSel::Mixed));
    let (mut worst_loc, mut worst_pose, mut compared) = (0.0f64, 0.0f64, 0);
    for (i, c) in cases.iter().enumerate() {
        let name = c["name"].as_str().unwrap();
        let f = sim.sensor_frame(seed, c["frame_index"].as_u64().unwrap());
        let mut both = f.visible.clone();
        both.extend(f.thermal.iter().flat_map(|v| v.to_le_bytes()));
        assert_eq!(sha256_hex(&both), c["frame_sha256"].as_str().unwrap(), "{name}: the simulator renders another frame than the reference read");
        let d = c["shift"].as_u64().unwrap() as usize;
        let (vis, tir) = if d > 0 { (shift(&f.visible, d), shift(&f.thermal, d)) } else { (f.visible.clone(), f.thermal.clone()) };
        let range_m = c["range_present"].as_bool().unwrap().then(|| c["range_m"].as_f64().unwrap() as f32);
        let frame = SensorFrame {
            visible: <&[u8; SENSOR_PIXELS]>::try_from(vis.as_slice()).unwrap(),
            thermal: <&[u16; SENSOR_PIXELS]>::try_from(tir.as_slice()).unwrap(),
            range_m,
        };
        let (e, crops) = run(&frame);
        // Stage 1: the guarded locator.
        if gm[i] > MARGIN {
            assert_eq!(e.locator.flags.range_used, used[i] != 0, "{name}: range decision");
        }
        if e.locator.flags.range_used != (used[i] != 0) {
            continue; // the guard sat on its boundary: the two pipelines ran on different inputs
        }
        let r = &e.locator.raw;
        worst_loc = worst_loc
            .max(max_err(&r.translation, &t[3 * i..3 * i + 3]))
            .max(max_err(&r.rotation, &q[4 * i..4 * i + 4]))
            .max(max_err(&r.pointing, &dq[4 * i..4 * i + 4]));
        // The window, the crop and the pose network.
        let want = &windows[3 * i..3 * i + 3];
        let got = [e.window.x0(), e.window.y0(), e.window.side() as i32];
        if wm[i] > MARGIN {
            assert_eq!(got, want, "{name}: window");
        }
        if got != want {
            continue;
        }
        assert_eq!(sha256_hex(&crops), c["crop_sha256"].as_str().unwrap(), "{name}: crop bytes");
        worst_pose = worst_pose.max(max_err(&e.pose.raw.keypoints, &kp[22 * i..22 * i + 22])).max(max_err(&e.pose.raw.tie_break, &tie[4 * i..4 * i + 4]));
        compared += 1;
    }
    eprintln!("{tier} pipeline-{modalities}: {compared}/{} cases compared end to end; max |crate − reference| locator {worst_loc:.2e}, pose {worst_pose:.2e}", cases.len());
    assert!(worst_loc <= tolerance && worst_pose <= tolerance, "{tier} {modalities}: {worst_loc} / {worst_pose}");
    assert!(compared + 1 >= cases.len(), "{modalities}: only {compared} of {} cases compared", cases.len());
}

/// The crop the pose network read, visible then thermal (little-endian), as the fixture hashes it.
fn crop_bytes((cv, ct): (&[u8; tmf_nostd::PIXELS], &[u16; tmf_nostd::PIXELS])) -> Vec<u8> {
    let mut b = cv.to_vec();
    b.extend(ct.iter().flat_map(|v| v.to_le_bytes()));
    b
}

#[test]
fn the_fusion_pipeline_matches_its_reference() {
    check("fusion", "weights/tmf-net-s.f32.postcard", "fixtures/blobs/crop-fusion-random.f32.postcard", Precision::F32);
}

#[test]
fn the_int8_pipelines_match_their_reference_bit_for_bit() {
    check("fusion", "weights/tmf-net-s.int8.postcard", "fixtures/blobs/crop-fusion-random.int8.postcard", Precision::Int8);
    check("visual", "weights/visual-baseline.int8.postcard", "fixtures/blobs/crop-visual-random.int8.postcard", Precision::Int8);
}

#[test]
fn the_visual_pipeline_matches_its_reference() {
    let dir = std::env::temp_dir().join(format!("tmf-pipeline-ref-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let st = std::fs::read(root().join("fixtures/models/crop-visual-random.safetensors")).unwrap();
    let blob = dir.join("crop-visual-random.f32.postcard");
    std::fs::write(&blob, tmf_host::convert::safetensors_to_blob(&st).unwrap()).unwrap();
    check("visual", "weights/visual-baseline.f32.postcard", blob.to_str().unwrap(), Precision::F32);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn the_fixture_covers_the_edge_cases() {
    let bytes = std::fs::read(root().join("fixtures/tier1/pipeline-fusion.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let cases: Vec<serde_json::Value> = serde_json::from_str(&meta.metadata().clone().unwrap()["cases"]).unwrap();
    let used = st.tensor("range_used").unwrap().data().to_vec();
    let windows: Vec<i32> = st.tensor("window").unwrap().data().chunks_exact(4).map(|b| i32::from_le_bytes(b.try_into().unwrap())).collect();
    let by = |suffix: &'static str| cases.iter().enumerate().filter(move |(_, c)| c["name"].as_str().unwrap().ends_with(suffix)).map(|(i, _)| i);
    assert!(by("-null").all(|i| used[i] == 0), "a null return sizes no crop");
    assert!(by("-contended").all(|i| used[i] == 0), "a contended return sizes no crop");
    assert!(by("-far-return").all(|i| used[i] == 1 && windows[3 * i + 2] == 32), "the far return clamps the side to its minimum");
    assert!(by("-corner").all(|i| windows[3 * i] + windows[3 * i + 2] > 512 || windows[3 * i + 1] + windows[3 * i + 2] > 512), "the corner case's window leaves the frame");
    assert!(by("-measured").any(|i| used[i] == 1), "some measured returns size the crop");
}
