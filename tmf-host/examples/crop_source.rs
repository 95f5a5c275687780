//! Are the training crops what the pipeline feeds the pose network? The same scenes, windows and
//! network, two crop sources: the window rendered directly at 128×128 (`Simulator::frame_in`, what
//! `crop_pilot` writes for training) and the flight crate's integer crop of the 512×512 sensor frame
//! (what the pipeline computes). Scored by the flight crate: rotation modulo the body's symmetries,
//! tie-break, translation; by true distance, since the crate up-samples far targets' windows
//! (side < 128 px) and down-samples near ones.
//!
//! `cargo run --release -p tmf-host --example crop_source -- POSE_BLOB [--frames N] [--seed S]`
//! (default 600 frames of seed 2102, the crop pilot's validation seed; mixed cases, ±20 % jitter).

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use tmf_host::aligned::AlignedBytes;
use tmf_host::crop_eval::window_camera;
use tmf_host::eval::{median, rotation_error_modulo_symmetry};
use tmf_nostd::crop::{crop, CropWindow, SENSOR_PIXELS};
use tmf_nostd::{CropModel, CropRunState, Frame, PIXELS};
use tmf_sim::{CaseSel, Config, CropJitter, Simulator};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let blob = AlignedBytes::read(a.first().ok_or_else(|| anyhow::anyhow!("POSE_BLOB"))?.as_ref())?;
    let arg = |k: &str, d: u64| a.iter().position(|x| x == k).map_or(Ok(d), |i| a[i + 1].parse());
    let (frames, seed) = (arg("--frames", 600)?, arg("--seed", 2102)?);
    let net = CropModel::new_checked(blob.as_bytes()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let sim = Simulator::new(Config::new(CaseSel::Mixed));
    let jitter = CropJitter { extent_m: 1.8, centre_frac: 0.2, scale_frac: 0.2 };
    let mut st = Box::new(CropRunState::new());
    // [source][bin: far (side < 128) / near] -> (rotation mod sym, translation) errors
    let mut errs: [[Vec<(f64, f64)>; 2]; 2] = Default::default();
    for i in 0..frames {
        let (rendered, w) = sim.frame_in(seed, i, Some(&jitter));
        let w = w.ok_or_else(|| anyhow::anyhow!("no window"))?;
        let sensor = sim.sensor_frame(seed, i);
        let range_m = rendered.labels.range_valid.then_some(rendered.labels.range_m);
        let l = &rendered.labels;
        let q_true = UnitQuaternion::new_normalize(Quaternion::new(l.q[0], l.q[1], l.q[2], l.q[3]).cast::<f64>());
        let t_true = Vector3::new(l.t[0], l.t[1], l.t[2]).cast::<f64>();
        let score = |e: &tmf_nostd::CropEstimate| {
            (rotation_error_modulo_symmetry(&e.rotation.cast(), &q_true).to_degrees(), (e.translation_m.cast::<f64>() - t_true).norm())
        };
        let bin = usize::from(w.side >= 128.0);
        // Rendered at 128×128 in the window.
        let v: &[u8; PIXELS] = rendered.visible.as_slice().try_into()?;
        let t: &[u16; PIXELS] = rendered.thermal.as_slice().try_into()?;
        let cam = window_camera(w.u as f32, w.v as f32, w.side as f32);
        let e = net.infer_probed(&mut st, &Frame { visible: v, thermal: t, range_m }, &cam, &mut ());
        errs[0][bin].push(score(&e));
        // The flight crate's crop of the sensor frame, same window (rounded to integers).
        let win = CropWindow::from_centre(w.u as f32, w.v as f32, w.side as f32);
        let (mut cv, mut ct) = (Box::new([0u8; PIXELS]), Box::new([0u16; PIXELS]));
        let sv: &[u8; SENSOR_PIXELS] = sensor.visible.as_slice().try_into()?;
        let stt: &[u16; SENSOR_PIXELS] = sensor.thermal.as_slice().try_into()?;
        crop(sv, &win, &mut cv);
        crop(stt, &win, &mut ct);
        let e = net.infer(&mut st, &Frame { visible: &cv, thermal: &ct, range_m }, &win);
        errs[1][bin].push(score(&e));
    }
    println!("| crops | window side | frames | φ mod sym median (°) | φ mod sym < 10° | t median (m) |\n|---|---|---:|---:|---:|---:|");
    for (s, name) in ["rendered at 128×128 (training)", "crate crop of the sensor frame (pipeline)"].iter().enumerate() {
        for (b, side) in ["< 128 px (far)", "≥ 128 px (near)"].iter().enumerate() {
            let r = &errs[s][b];
            let n = r.len().max(1) as f64;
            println!(
                "| {name} | {side} | {} | {:.1} | {:.1} % | {:.3} |",
                r.len(),
                median(r.iter().map(|x| x.0).collect()),
                100.0 * r.iter().filter(|x| x.0 < 10.0).count() as f64 / n,
                median(r.iter().map(|x| x.1).collect())
            );
        }
    }
    Ok(())
}
