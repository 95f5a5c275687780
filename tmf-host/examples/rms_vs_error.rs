//! Does the pose solve's reprojection RMS predict the attitude error? Fusion pipeline on
//! calibration sequences (seed 777), frame by frame with the true range.
use tmf_nostd::pipeline::SensorFrame;
use tmf_sim::{CaseSel, Config, SequenceConfig, Simulator};
fn main() -> anyhow::Result<()> {
    let pipes = tmf_host::engines::discover_pipelines(std::path::Path::new("weights"))?;
    let p = &pipes.iter().find(|p| p.model == "fusion").unwrap();
    let sim = Simulator::new(Config::new(CaseSel::A));
    let sc = SequenceConfig::default();
    let mut rows = Vec::new();
    for s in 0..4 {
        let seq = sim.sequence(&sc, 777, s);
        for k in (0..600).step_by(6) {
            let f = sim.sequence_frame(&sc, 777, &seq, k).frame;
            let r = f.labels.range_valid.then_some(f.labels.range_m);
            let e = p.estimate(&SensorFrame { visible: f.visible.as_slice().try_into()?, thermal: f.thermal.as_slice().try_into()?, range_m: r });
            let q = e.pose.rotation.cast::<f64>();
            let err = tmf_host::eval::rotation_error_modulo_symmetry(&q, &f.pose.0).to_degrees();
            let t_err = (e.pose.translation_m.cast::<f64>() - f.pose.1).norm();
            let lp: Vec<f32> = { let m = e.pose.raw.tie_break.iter().cloned().fold(f32::MIN, f32::max); let z: f32 = e.pose.raw.tie_break.iter().map(|v| (v - m).exp()).sum(); e.pose.raw.tie_break.iter().map(|v| (v - m).exp() / z).collect() };
            let conf = lp.iter().cloned().fold(0.0, f32::max);
            rows.push((e.pose.rms_px as f64, err, t_err, conf as f64));
        }
    }
    rows.sort_by(|a, b| a.0.total_cmp(&b.0));
    let n = rows.len();
    for q in 0..4 {
        let part = &rows[q * n / 4..(q + 1) * n / 4];
        let mut e: Vec<f64> = part.iter().map(|r| r.1).collect();
        e.sort_by(f64::total_cmp);
        let mut t: Vec<f64> = part.iter().map(|r| r.2).collect();
        t.sort_by(f64::total_cmp);
        println!("rms quartile {q}: rms {:.2}–{:.2} px, φ mod sym median {:.1}° mean {:.1}°, t median {:.3} m", part[0].0, part[part.len() - 1].0, e[e.len() / 2], e.iter().sum::<f64>() / e.len() as f64, t[t.len() / 2]);
    }
    Ok(())
}
