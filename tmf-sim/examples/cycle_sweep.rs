//! Contact sheet of one pose swept through the illumination cycle 0°, 36°, …, 180°
//! (`cargo run -p tmf-sim --release --example cycle_sweep -- OUT.png [SEED] [INDEX]`).

use tmf_sim::{CaseSel, Config, Simulator};

fn main() -> anyhow::Result<()> {
    let mut a = std::env::args().skip(1);
    let out = a
        .next()
        .ok_or_else(|| anyhow::anyhow!("usage: cycle_sweep OUT.png [SEED] [INDEX]"))?;
    let seed: u64 = a.next().map_or(Ok(1), |s| s.parse())?;
    let index: u64 = a.next().map_or(Ok(0), |s| s.parse())?;
    let mut frames = Vec::new();
    let mut sim = Simulator::new(Config::new(CaseSel::Cycle));
    for k in 0..6 {
        // Same seed and index: the pose is the same, only the orbit angle (lighting, temperatures) changes.
        sim.config.cycle_fixed_deg = Some(36.0 * k as f64);
        frames.push(sim.frame(seed, index));
    }
    tmf_sim::preview::contact_sheet(&sim, &frames, std::path::Path::new(&out))
}
