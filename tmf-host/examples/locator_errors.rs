//! How well a full-frame network places the pipeline's crop when it serves as the locator: on
//! simulator frames of each lighting case, the centroid estimate's projection error as a fraction
//! of the crop side it sizes, and the crop's scale error (`d / |c_C| − 1`, `d` the admitted LRF range
//! else the estimate's own distance), against the crop pose network's training jitter (±10 % centre,
//! ±15 % side).
//!
//! `cargo run --release -p tmf-host --example locator_errors -- [WEIGHTS...] [--frames N] [--seed S]`
//! (default: the shipped fusion and visual weights, 300 frames per case, seed 999).

use tmf_host::aligned::AlignedBytes;
use tmf_nostd::guard::RangeGuard;
use tmf_nostd::pipeline_geometry::{CROP_EXTENT_M, SENSOR_FOCAL_PX};
use tmf_nostd::{Frame, Model, RunState};
use tmf_sim::{CaseSel, Config, Simulator};

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn main() -> anyhow::Result<()> {
    let mut weights = Vec::new();
    let (mut frames, mut seed) = (300u64, 999u64);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--frames" => frames = args.next().ok_or_else(|| anyhow::anyhow!("--frames N"))?.parse()?,
            "--seed" => seed = args.next().ok_or_else(|| anyhow::anyhow!("--seed S"))?.parse()?,
            _ => weights.push(a),
        }
    }
    anyhow::ensure!(frames > 0, "--frames must be positive");
    if weights.is_empty() {
        weights = vec!["weights/tmf-net-s.f32.postcard".into(), "weights/visual-baseline.f32.postcard".into()];
    }
    for path in &weights {
        let blob = AlignedBytes::read(std::path::Path::new(path))?;
        let model = Model::new_checked(blob.as_bytes()).map_err(|e| anyhow::anyhow!("{path}: {e}"))?;
        let mut state = Box::new(RunState::new());
        for case in [CaseSel::A, CaseSel::B, CaseSel::C] {
            let sim = Simulator::new(Config::new(case));
            let (mut centre, mut scale) = (Vec::new(), Vec::new());
            for i in 0..frames {
                let f = sim.frame(seed, i);
                let range = f.labels.range_valid.then_some(f.labels.range_m);
                let frame = Frame { visible: f.visible.as_slice().try_into()?, thermal: f.thermal.as_slice().try_into()?, range_m: range };
                let e = model.infer_guarded(&mut state, &frame, &RangeGuard::DEFAULT);
                let c = nalgebra::Vector3::from(f.labels.centroid_c).cast::<f64>();
                let ch = e.translation_m.cast::<f64>();
                let d = match (e.flags.range_used, range) {
                    (true, Some(r)) => f64::from(r),
                    _ => ch.norm(),
                };
                let side = f64::from(SENSOR_FOCAL_PX * CROP_EXTENT_M) / d;
                let proj = |v: &nalgebra::Vector3<f64>| nalgebra::Vector2::new(v.x / v.z, v.y / v.z) * f64::from(SENSOR_FOCAL_PX);
                centre.push((proj(&ch) - proj(&c)).norm() / side);
                scale.push((d / c.norm() - 1.0).abs());
            }
            let n = centre.len() as f64;
            let within = centre.iter().filter(|&&x| x <= 0.10).count() as f64 / n;
            let scale_within = scale.iter().filter(|&&x| x <= 0.15).count() as f64 / n;
            println!(
                "{{\"weights\": \"{path}\", \"case\": \"{case:?}\", \"frames\": {frames}, \"centre_err_side_median\": {:.3}, \"centre_err_side_p90\": {:.3}, \"centre_within_0_10\": {within:.3}, \"scale_err_median\": {:.3}, \"scale_err_p90\": {:.3}, \"scale_within_0_15\": {scale_within:.3}}}",
                percentile(&mut centre, 0.5), percentile(&mut centre, 0.9), percentile(&mut scale, 0.5), percentile(&mut scale, 0.9)
            );
        }
    }
    Ok(())
}
