//! The `tmf` binary end to end: `convert`, `infer`, and the one-line errors for bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn tmf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tmf")).args(args).output().unwrap()
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn blob(set: &str) -> String {
    root().join(format!("fixtures/blobs/{set}-random.f32.postcard")).display().to_string()
}

struct Images {
    _dir: tempfile::TempDir,
    visible: String,
    thermal: String,
    dir: PathBuf,
}

fn images() -> Images {
    let dir = tempfile::tempdir().unwrap();
    let v = image::GrayImage::from_fn(128, 128, |x, y| image::Luma([((x * 2 + y) % 256) as u8]));
    let t = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(128, 128, |x, y| image::Luma([(x * 64 + y) as u16]));
    let visible = dir.path().join("v.png");
    let thermal = dir.path().join("t.png");
    v.save(&visible).unwrap();
    t.save(&thermal).unwrap();
    Images { dir: dir.path().to_path_buf(), visible: visible.display().to_string(), thermal: thermal.display().to_string(), _dir: dir }
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", stderr(o));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn infer_prints_pose_json() {
    let im = images();
    let o = tmf(&["infer", "--weights", &blob("fusion"), "--visible", &im.visible, "--thermal", &im.thermal, "--range", "8.5"]);
    let j = json(&o);
    assert_eq!(j["modalities"], "fusion");
    let q: Vec<f64> = j["q_wxyz"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let norm: f64 = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!((norm - 1.0).abs() < 1e-5 && q[0] >= 0.0, "{q:?}");
    assert_eq!(j["t_m"].as_array().unwrap().len(), 3);
    assert_eq!(j["flags"]["range_used"], true);
    assert_eq!(j["flags"]["valid"], true);
    assert!(j["pointing_error_deg"].as_f64().unwrap() >= 0.0);
}

#[test]
fn infer_without_range_and_with_a_nan_range() {
    let im = images();
    let base = ["infer", "--weights", &blob("fusion"), "--visible", &im.visible, "--thermal", &im.thermal];
    let none = json(&tmf(&[&base[..], &["--no-range"]].concat()));
    assert_eq!(none["flags"]["range_used"], false);
    assert_eq!(none["flags"]["range_rejected"], false);
    let nan = json(&tmf(&[&base[..], &["--range", "NaN"]].concat()));
    assert_eq!(nan["flags"]["range_rejected"], true);
    // A rejected range is a null return: same estimate as no range.
    assert_eq!(nan["t_m"], none["t_m"]);
    let neg = json(&tmf(&[&base[..], &["--range", "-3"]].concat()));
    assert_eq!(neg["flags"]["range_rejected"], true);
}

#[test]
fn convert_reproduces_the_fixture_blob() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("b.postcard");
    let st = root().join("fixtures/models/fusion-random.safetensors");
    let o = tmf(&["convert", "--safetensors", st.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(blob("fusion")).unwrap());
}

fn fails_with(args: &[&str], needle: &str) {
    let o = tmf(args);
    assert!(!o.status.success(), "succeeded: {args:?}");
    let e = stderr(&o);
    assert_eq!(e.trim_end().lines().count(), 1, "not one line: {e}");
    assert!(e.contains(needle), "`{e}` lacks `{needle}`");
}

#[test]
fn bad_input_gives_one_line_errors() {
    let im = images();
    let w = blob("fusion");
    fails_with(&["infer", "--weights", "nope.postcard", "--visible", &im.visible, "--thermal", &im.thermal, "--no-range"], "cannot read nope.postcard");
    fails_with(&["infer", "--weights", &w, "--visible", "missing.png", "--thermal", &im.thermal, "--no-range"], "visible image missing.png: cannot open");
    // Wrong size.
    let small = im.dir.join("small.png");
    image::GrayImage::new(64, 64).save(&small).unwrap();
    fails_with(&["infer", "--weights", &w, "--visible", small.to_str().unwrap(), "--thermal", &im.thermal, "--no-range"], "expected 128x128 pixels, got 64x64");
    // Wrong bit depth: an 8-bit thermal image, a 16-bit visible image.
    fails_with(&["infer", "--weights", &w, "--visible", &im.visible, "--thermal", &im.visible, "--no-range"], "thermal image");
    fails_with(&["infer", "--weights", &w, "--visible", &im.thermal, "--thermal", &im.thermal, "--no-range"], "expected 8-bit greyscale");
    // Not an image.
    let junk = im.dir.join("junk.png");
    std::fs::write(&junk, b"not a png").unwrap();
    fails_with(&["infer", "--weights", &w, "--visible", junk.to_str().unwrap(), "--thermal", &im.thermal, "--no-range"], "visible image");
    // Corrupt blob.
    let mut bytes = std::fs::read(&w).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 1;
    let bad = im.dir.join("bad.postcard");
    std::fs::write(&bad, &bytes).unwrap();
    fails_with(&["infer", "--weights", bad.to_str().unwrap(), "--visible", &im.visible, "--thermal", &im.thermal, "--no-range"], "checksum mismatch");
    // A blob that is not one.
    fails_with(&["infer", "--weights", &im.visible, "--visible", &im.visible, "--thermal", &im.thermal, "--no-range"], "bad magic");
    // Convert from a missing or non-TMF file, without writing the output.
    let out = im.dir.join("never.postcard");
    fails_with(&["convert", "--safetensors", &im.visible, "--out", out.to_str().unwrap()], "not a safetensors file");
    assert!(!out.exists());
}

#[test]
fn convert_int8_reproduces_the_fixture_int8_blob_and_reports_the_methods() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("b.int8.postcard");
    let report = dir.path().join("r.json");
    let st = root().join("fixtures/models/visual-random.safetensors");
    let calib = root().join("fixtures/calib");
    let o = tmf(&["convert", "--safetensors", st.to_str().unwrap(), "--int8", "--calib", calib.to_str().unwrap(), "--out", out.to_str().unwrap(), "--report", report.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Calibration is deterministic: the documented command rebuilds the shipped fixture.
    let fixture = root().join("fixtures/blobs/visual-random.int8.postcard");
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(fixture).unwrap());
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let methods: Vec<&str> = r["methods"].as_array().unwrap().iter().map(|m| m["method"].as_str().unwrap()).collect();
    assert_eq!(methods, ["min-max", "percentile", "mse"]);
    assert!(methods.contains(&r["chosen"].as_str().unwrap()));
    assert_eq!(r["held_out_frames"], 8);
    // An int8 blob works in `tmf info` and `tmf infer`.
    let info = json(&tmf(&["info", "--weights", out.to_str().unwrap()]));
    assert_eq!(info["precision"], "int8");
    assert_eq!(info["run_state_bytes"], tmf_nostd::Int8RunState::BYTES);
    let im = images();
    let est = json(&tmf(&["infer", "--weights", out.to_str().unwrap(), "--visible", &im.visible, "--thermal", &im.thermal, "--no-range"]));
    assert_eq!(est["flags"]["valid"], true);
}

#[test]
fn convert_int8_needs_calibration_frames() {
    let st = root().join("fixtures/models/fusion-random.safetensors");
    let o = tmf(&["convert", "--safetensors", st.to_str().unwrap(), "--int8", "--out", "x.postcard"]);
    assert!(!o.status.success());
    let empty = tempfile::tempdir().unwrap();
    fails_with(&["convert", "--safetensors", st.to_str().unwrap(), "--int8", "--calib", empty.path().to_str().unwrap(), "--out", "x.postcard"], "no .safetensors files");
}

/// A simulator sensor frame as the two PNGs `tmf infer --pose` reads.
fn sensor_pngs(dir: &Path, f: &tmf_sim::Frame) -> (String, String) {
    let side = tmf_nostd::crop::SENSOR as u32;
    let v = image::GrayImage::from_raw(side, side, f.visible.clone()).unwrap();
    let t = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(side, side, f.thermal.clone()).unwrap();
    let (vp, tp) = (dir.join("sensor-v.png"), dir.join("sensor-t.png"));
    v.save(&vp).unwrap();
    t.save(&tp).unwrap();
    (vp.display().to_string(), tp.display().to_string())
}

#[test]
fn infer_runs_the_pipeline_on_sensor_frames() {
    use tmf_nostd::pipeline::{Pipeline, PipelineState, SensorFrame};
    use tmf_nostd::views::Views;
    let im = images();
    let sim = tmf_sim::Simulator::new(tmf_sim::Config::new(tmf_sim::CaseSel::A));
    let f = sim.sensor_frame(5, 1);
    let (v, t) = sensor_pngs(&im.dir, &f);
    let locator = root().join("weights/tmf-net-s.f32.postcard").display().to_string();
    let pose = root().join("fixtures/blobs/crop-fusion-random.f32.postcard").display().to_string();
    let j = json(&tmf(&["infer", "--weights", &locator, "--pose", &pose, "--visible", &v, "--thermal", &t, "--range", "9.25"]));
    // The same bits as the library on the same frame: the PNGs carry the frame unchanged.
    let (lb, pb) = (tmf_host::aligned::AlignedBytes::read(Path::new(&locator)).unwrap(), tmf_host::aligned::AlignedBytes::read(Path::new(&pose)).unwrap());
    // By default the pose network sees the crop's four quarter turns; `--views 1` is the crop alone.
    let p = Pipeline::new_checked(lb.as_bytes(), pb.as_bytes()).unwrap();
    let frame = SensorFrame { visible: f.visible.as_slice().try_into().unwrap(), thermal: f.thermal.as_slice().try_into().unwrap(), range_m: Some(9.25) };
    let t_of = |j: &serde_json::Value| -> Vec<f32> { j["t_m"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect() };
    let one = p.infer(&mut Box::new(PipelineState::new()), &frame);
    let j1 = json(&tmf(&["infer", "--weights", &locator, "--pose", &pose, "--visible", &v, "--thermal", &t, "--range", "9.25", "--views", "1"]));
    assert_eq!(t_of(&j1), [one.pose.translation_m.x, one.pose.translation_m.y, one.pose.translation_m.z]);
    let e = p.with_views(Views::Four).infer(&mut Box::new(PipelineState::new()), &frame);
    let t_m = t_of(&j);
    assert_eq!(t_m, [e.pose.translation_m.x, e.pose.translation_m.y, e.pose.translation_m.z]);
    assert_ne!(t_of(&j1), t_m, "four views are not the one");
    fails_with(&["infer", "--weights", &locator, "--pose", &pose, "--visible", &v, "--thermal", &t, "--range", "9.25", "--views", "3"], "--views 3: the views are 1, 2 or 4");
    assert_eq!(j["crop_window"][2].as_i64(), Some(i64::from(e.window.side())));
    assert_eq!(j["range_sized"].as_bool(), Some(e.range_sized));
    assert_eq!(j["keypoints_px"].as_array().unwrap().len(), 11);
    assert_eq!(j["locator"]["modalities"], "fusion");
    // Full-frame images are not sensor frames; a visual locator does not pair with a fusion pose network.
    fails_with(&["infer", "--weights", &locator, "--pose", &pose, "--visible", &im.visible, "--thermal", &im.thermal, "--no-range"], "expected 512x512 pixels, got 128x128");
    let visual = root().join("weights/visual-baseline.f32.postcard").display().to_string();
    fails_with(&["infer", "--weights", &visual, "--pose", &pose, "--visible", &v, "--thermal", &t, "--no-range"], "different modality sets");
    // An int8 locator runs the int8 pipeline, with the same bits as the library; an f32 pose
    // network beside it is refused.
    use tmf_nostd::pipeline::{Int8Pipeline, Int8PipelineState};
    let locator8 = root().join("weights/tmf-net-s.int8.postcard").display().to_string();
    let pose8 = root().join("fixtures/blobs/crop-fusion-random.int8.postcard").display().to_string();
    let j = json(&tmf(&["infer", "--weights", &locator8, "--pose", &pose8, "--visible", &v, "--thermal", &t, "--range", "9.25"]));
    let (lb, pb) = (tmf_host::aligned::AlignedBytes::read(Path::new(&locator8)).unwrap(), tmf_host::aligned::AlignedBytes::read(Path::new(&pose8)).unwrap());
    let e = Int8Pipeline::new_checked(lb.as_bytes(), pb.as_bytes()).unwrap().with_views(Views::Four).infer(&mut Box::new(Int8PipelineState::new()), &frame);
    let t_m: Vec<f32> = j["t_m"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
    assert_eq!(t_m, [e.pose.translation_m.x, e.pose.translation_m.y, e.pose.translation_m.z]);
    fails_with(&["infer", "--weights", &locator8, "--pose", &pose, "--visible", &v, "--thermal", &t, "--no-range"], "precision");
}

#[test]
fn info_describes_a_pipeline_pair() {
    let locator = root().join("weights/tmf-net-s.f32.postcard").display().to_string();
    let pose = root().join("fixtures/blobs/crop-fusion-random.f32.postcard").display().to_string();
    let j = json(&tmf(&["info", "--weights", &locator, "--pose", &pose]));
    assert_eq!((j["locator"]["stage"].as_str(), j["pose"]["stage"].as_str()), (Some("full-frame"), Some("crop")));
    let (l, p) = (j["locator"]["macs"].as_u64().unwrap(), j["pose"]["macs"].as_u64().unwrap());
    // A fusion locator runs twice when the guard admits a range.
    assert_eq!(j["pipeline"]["macs_per_frame"].as_u64(), Some(2 * l + p));
    assert_eq!(j["pipeline"]["macs_per_frame_without_range"].as_u64(), Some(l + p));
    assert_eq!(j["pipeline"]["run_state_bytes"].as_u64(), Some(tmf_nostd::pipeline::PipelineState::BYTES as u64));
    let visual = root().join("weights/visual-baseline.f32.postcard").display().to_string();
    fails_with(&["info", "--weights", &visual, "--pose", &pose], "different modality sets");
    // An int8 pair is described as the int8 pipeline; a pair of mixed precisions is refused.
    let locator8 = root().join("weights/tmf-net-s.int8.postcard").display().to_string();
    let pose8 = root().join("weights/tmf-net-s-crop.int8.postcard").display().to_string();
    let j = json(&tmf(&["info", "--weights", &locator8, "--pose", &pose8]));
    assert_eq!((j["locator"]["precision"].as_str(), j["pose"]["precision"].as_str()), (Some("int8"), Some("int8")));
    assert_eq!(j["pipeline"]["run_state_bytes"].as_u64(), Some(tmf_nostd::pipeline::Int8PipelineState::BYTES as u64));
    fails_with(&["info", "--weights", &locator8, "--pose", &pose], "precision");
}

/// A reader that closes its end before `tmf` writes (`tmf info … | head -0`) ends the command
/// quietly with success: no panic on the broken pipe, no error message.
#[test]
fn a_closed_stdout_ends_the_command_quietly() {
    use std::process::Stdio;
    let mut child = Command::new(env!("CARGO_BIN_EXE_tmf"))
        .args(["info", "--weights", &blob("fusion")])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Close the read end at once: the blob is read and checked before anything is written.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "exit {:?}, stderr: {}", out.status, stderr(&out));
    assert!(stderr(&out).is_empty(), "stderr: {}", stderr(&out));
}
