//! Measure the case-defining properties over many frames (`--example case_stats -- [FRAMES] [SEED]`); the
//! README's measured values come from this.

use rayon::prelude::*;
use tmf_sim::render::tir_gain_sigma;
use tmf_sim::{CaseSel, Config, Simulator};

fn main() {
    let mut a = std::env::args().skip(1);
    let n: u64 = a.next().and_then(|s| s.parse().ok()).unwrap_or(1000);
    let seed: u64 = a.next().and_then(|s| s.parse().ok()).unwrap_or(1);
    for case in [CaseSel::A, CaseSel::B, CaseSel::C, CaseSel::Cycle, CaseSel::Mixed] {
        let sim = Simulator::new(Config::new(case));
        let floor = sim.config.visible.noise_floor_dn();
        let (g, sigma) = tir_gain_sigma(&sim.config.tir, &sim.planck);
        let rows: Vec<(f64, f64, f64, bool, bool, bool, f64)> = (0..n)
            .into_par_iter()
            .map(|i| {
                let f = sim.frame(seed, i);
                let nt = f.mask.iter().filter(|&&m| m).count().max(1) as f64;
                let vis: f64 = f.visible.iter().zip(&f.mask).filter(|(_, &m)| m).map(|(&v, _)| v as f64).sum();
                let tir: f64 = f.thermal.iter().zip(&f.mask).filter(|(_, &m)| m).map(|(&v, _)| v as f64).sum();
                let sig = (vis / nt - sim.config.visible.black_dn) / floor;
                let snr = (tir / nt - sim.config.tir.offset_counts) / (g * sigma);
                (
                    f.labels.sat_frac as f64,
                    sig,
                    snr,
                    f.labels.range_valid,
                    f.labels.outlier,
                    f.earth_frac > 0.05,
                    f.labels.cycle_deg as f64,
                )
            })
            .collect();
        let min = |k: fn(&(f64, f64, f64, bool, bool, bool, f64)) -> f64| rows.iter().map(k).fold(f64::INFINITY, f64::min);
        let max = |k: fn(&(f64, f64, f64, bool, bool, bool, f64)) -> f64| rows.iter().map(k).fold(f64::NEG_INFINITY, f64::max);
        let frac = |k: fn(&(f64, f64, f64, bool, bool, bool, f64)) -> bool| rows.iter().filter(|r| k(r)).count() as f64 / n as f64;
        println!(
            "{case:?}: n={n} sat_frac [{:.3}, {:.3}] target signal/floor [{:.2}, {:.1}] TIR SNR/NETD [{:.0}, {:.0}] \
             LRF miss {:.3} outliers {:.3} Earth in view {:.3}",
            min(|r| r.0),
            max(|r| r.0),
            min(|r| r.1),
            max(|r| r.1),
            min(|r| r.2),
            max(|r| r.2),
            1.0 - frac(|r| r.3),
            frac(|r| r.4),
            frac(|r| r.5),
        );
    }
}
