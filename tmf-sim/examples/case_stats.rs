//! Measure the case-defining properties over many frames (`--example case_stats -- [FRAMES] [SEED]`); the
//! README's measured values come from this.

use rayon::prelude::*;
use tmf_sim::render::tir_gain_sigma;
use tmf_sim::{CaseSel, Config, Simulator};

/// Per-frame measurements.
struct Row {
    sat: f64,
    /// Mean target signal above black, in noise floors.
    signal: f64,
    /// Mean target TIR above deep space, in NETD.
    tir: f64,
    valid: bool,
    outlier: bool,
    earth: bool,
}

fn main() {
    let mut a = std::env::args().skip(1);
    let n: u64 = a.next().and_then(|s| s.parse().ok()).unwrap_or(1000);
    let seed: u64 = a.next().and_then(|s| s.parse().ok()).unwrap_or(1);
    for case in [
        CaseSel::A,
        CaseSel::B,
        CaseSel::C,
        CaseSel::Cycle,
        CaseSel::Mixed,
    ] {
        let sim = Simulator::new(Config::new(case));
        let floor = sim.config.visible.noise_floor_dn();
        let (g, sigma) = tir_gain_sigma(&sim.config.tir, &sim.planck);
        let rows: Vec<Row> = (0..n)
            .into_par_iter()
            .map(|i| {
                let f = sim.frame(seed, i);
                let nt = f.mask.iter().filter(|&&m| m).count().max(1) as f64;
                let vis: f64 = f
                    .visible
                    .iter()
                    .zip(&f.mask)
                    .filter(|(_, &m)| m)
                    .map(|(&v, _)| v as f64)
                    .sum();
                let tir: f64 = f
                    .thermal
                    .iter()
                    .zip(&f.mask)
                    .filter(|(_, &m)| m)
                    .map(|(&v, _)| v as f64)
                    .sum();
                Row {
                    sat: f.labels.sat_frac as f64,
                    signal: (vis / nt - sim.config.visible.black_dn) / floor,
                    tir: (tir / nt - sim.config.tir.offset_counts) / (g * sigma),
                    valid: f.labels.range_valid,
                    outlier: f.labels.outlier,
                    earth: f.earth_frac > 0.05,
                }
            })
            .collect();
        let range = |k: &dyn Fn(&Row) -> f64| {
            rows.iter()
                .map(k)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                    (lo.min(x), hi.max(x))
                })
        };
        let frac =
            |k: &dyn Fn(&Row) -> bool| rows.iter().filter(|r| k(r)).count() as f64 / n as f64;
        let (s0, s1) = range(&|r| r.sat);
        let (v0, v1) = range(&|r| r.signal);
        let (t0, t1) = range(&|r| r.tir);
        println!(
            "{case:?}: n={n} sat_frac [{s0:.3}, {s1:.3}] target signal/floor [{v0:.2}, {v1:.1}] \
             TIR/NETD [{t0:.0}, {t1:.0}] LRF miss {:.3} outliers {:.3} Earth in view {:.3}",
            1.0 - frac(&|r| r.valid),
            frac(&|r| r.outlier),
            frac(&|r| r.earth),
        );
    }
}
