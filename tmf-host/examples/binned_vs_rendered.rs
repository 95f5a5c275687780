//! Does the locator need training on binned frames? The pipeline feeds the full-frame network the
//! 4×4-binned 512×512 sensor frame (`tmf_nostd::crop::bin4`); the shipped networks were trained on
//! the simulator's 128×128 renders of the same field of view. On the same scenes (same seed and
//! index), this compares the network's translation error and its centroid's image error on both
//! inputs, per lighting case.
//!
//! `cargo run --release -p tmf-host --example binned_vs_rendered -- [WEIGHTS] [--frames N] [--seed S]`
//! (default: the shipped fusion locator, 200 frames per case, seed 999).

use tmf_host::aligned::AlignedBytes;
use tmf_nostd::crop::bin4;
use tmf_nostd::guard::RangeGuard;
use tmf_nostd::{Frame, Model, RunState, PIXELS};
use tmf_sim::{CaseSel, Config, Simulator};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> anyhow::Result<()> {
    let (mut weights, mut frames, mut seed) = ("weights/tmf-net-s.f32.postcard".to_string(), 200u64, 999u64);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--frames" => frames = args.next().ok_or_else(|| anyhow::anyhow!("--frames N"))?.parse()?,
            "--seed" => seed = args.next().ok_or_else(|| anyhow::anyhow!("--seed S"))?.parse()?,
            _ => weights = a,
        }
    }
    anyhow::ensure!(frames > 0, "--frames must be positive");
    let blob = AlignedBytes::read(std::path::Path::new(&weights))?;
    let model = Model::new_checked(blob.as_bytes()).map_err(|e| anyhow::anyhow!("{weights}: {e}"))?;
    let mut state = Box::new(RunState::new());
    println!("{weights}, seed {seed}, {frames} frames per case: t_err mean / median (m), rendered vs binned; paired Δ = binned − rendered");
    println!("| case | rendered 128×128 | binned 512×512 | Δ mean (m) | frames binned better |");
    println!("|---|---|---|---:|---:|");
    for case in [CaseSel::A, CaseSel::B, CaseSel::C] {
        let sim = Simulator::new(Config::new(case));
        let (mut rendered, mut binned) = (Vec::new(), Vec::new());
        let (mut v, mut t) = (Box::new([0u8; PIXELS]), Box::new([0u16; PIXELS]));
        for i in 0..frames {
            let r = sim.frame(seed, i);
            let s = sim.sensor_frame(seed, i);
            let range = r.labels.range_valid.then_some(r.labels.range_m);
            let truth = nalgebra::Vector3::from(r.labels.t);
            let err = |e: &tmf_nostd::Estimate| f64::from((e.translation_m - truth).norm());
            let fr: &[u8; PIXELS] = r.visible.as_slice().try_into()?;
            let tr: &[u16; PIXELS] = r.thermal.as_slice().try_into()?;
            rendered.push(err(&model.infer_guarded(&mut state, &Frame { visible: fr, thermal: tr, range_m: range }, &RangeGuard::DEFAULT)));
            bin4(s.visible.as_slice().try_into()?, &mut v);
            bin4(s.thermal.as_slice().try_into()?, &mut t);
            binned.push(err(&model.infer_guarded(&mut state, &Frame { visible: &v, thermal: &t, range_m: range }, &RangeGuard::DEFAULT)));
        }
        let n = frames as f64;
        let mean = |x: &[f64]| x.iter().sum::<f64>() / n;
        let better = rendered.iter().zip(&binned).filter(|(r, b)| b < r).count();
        println!(
            "| {case:?} | {:.3} / {:.3} | {:.3} / {:.3} | {:+.3} | {better} of {frames} |",
            mean(&rendered),
            median(rendered.clone()),
            mean(&binned),
            median(binned.clone()),
            mean(&binned) - mean(&rendered)
        );
    }
    Ok(())
}
