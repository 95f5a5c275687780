//! Does a second crop pass pay? On sensor frames of each lighting case (seed 999, not the
//! evaluation seed), the pipeline's estimate beside a second run of the crop pose network on the
//! window centred on the first pass's own centroid estimate (sized by the admitted LRF range, else
//! by that estimate's distance). A measurement for the pipeline's design, not a shipped path.
//!
//! `cargo run --release -p tmf-host --example refine_crop -- LOCATOR POSE [--frames N]`

use tmf_host::aligned::AlignedBytes;
use tmf_host::eval::{median, score_pose};
use tmf_nostd::crop::crop;
use tmf_nostd::pipeline::{Pipeline, PipelineState, SensorFrame};
use tmf_nostd::pipeline_geometry::crop_for;
use tmf_nostd::{CropModel, CropRunState, Frame, PIXELS};
use tmf_sim::{CaseSel, Config, Simulator};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let (loc, pose) = (AlignedBytes::read(a[0].as_ref())?, AlignedBytes::read(a[1].as_ref())?);
    let frames: u64 = a.iter().position(|x| x == "--frames").map_or(Ok(100), |i| a[i + 1].parse())?;
    let p = Pipeline::new_checked(loc.as_bytes(), pose.as_bytes()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let net = CropModel::new_checked(pose.as_bytes()).map_err(|e| anyhow::anyhow!("{e}"))?;
    println!("| case | pass | t mean / median (m) | φ mean / median (°) | φ mod sym median (°) | lock |");
    for (name, sel) in [("A", CaseSel::A), ("B", CaseSel::B), ("C", CaseSel::C)] {
        let sim = Simulator::new(Config::new(sel));
        let mut recs = [Vec::new(), Vec::new()];
        let (mut st, mut crs) = (Box::new(PipelineState::new()), Box::new(CropRunState::new()));
        for i in 0..frames {
            let f = sim.sensor_frame(999, i);
            let vis: &[u8; 512 * 512] = f.visible.as_slice().try_into()?;
            let tir: &[u16; 512 * 512] = f.thermal.as_slice().try_into()?;
            let range_m = f.labels.range_valid.then_some(f.labels.range_m);
            let e = p.infer(&mut st, &SensorFrame { visible: vis, thermal: tir, range_m });
            let valid = |q: &tmf_nostd::CropEstimate| q.flags.translation_valid && q.flags.rotation_valid;
            recs[0].push(score_pose(&sim, &f, &e.pose.translation_m, &e.pose.rotation, &e.pose.pointing, valid(&e.pose)));
            let admitted = if e.range_sized { range_m } else { None };
            let c = e.pose.centroid_m;
            let d = admitted.unwrap_or(c.norm());
            let w = crop_for(&c, d);
            let (mut cv, mut ct) = (Box::new([0u8; PIXELS]), Box::new([0u16; PIXELS]));
            crop(vis, &w, &mut cv);
            crop(tir, &w, &mut ct);
            let q = net.infer(&mut crs, &Frame { visible: &cv, thermal: &ct, range_m: admitted }, &w);
            recs[1].push(score_pose(&sim, &f, &q.translation_m, &q.rotation, &q.pointing, valid(&q)));
        }
        for (k, r) in recs.iter().enumerate() {
            let n = r.len() as f64;
            let mean = |f: fn(&tmf_host::eval::Record) -> f64| r.iter().map(f).sum::<f64>() / n;
            let med = |f: fn(&tmf_host::eval::Record) -> f64| median(r.iter().map(f).collect());
            println!(
                "| {name} | {} | {:.3} / {:.3} | {:.1} / {:.1} | {:.1} | {:.1} % |",
                k + 1,
                mean(|x| x.t_err_m),
                med(|x| x.t_err_m),
                mean(|x| x.rot_err_deg),
                med(|x| x.rot_err_deg),
                med(|x| x.rot_err_sym_deg),
                100.0 * r.iter().filter(|x| x.lock).count() as f64 / n
            );
        }
    }
    Ok(())
}
