//! Each lighting case has its defining property, with the thresholds stated in the README.

use tmf_sim::render::tir_gain_sigma;
use tmf_sim::{Case, CaseSel, Config, Frame, Simulator};

const SEED: u64 = 20_260_101;
const N: u64 = 120;

/// Mean visible DN over target pixels, minus the black level.
fn target_signal(sim: &Simulator, f: &Frame) -> f64 {
    let (s, n) = f
        .visible
        .iter()
        .zip(&f.mask)
        .filter(|(_, &m)| m)
        .fold((0.0, 0usize), |(s, n), (&v, _)| (s + v as f64, n + 1));
    s / n.max(1) as f64 - sim.config.visible.black_dn
}

/// Mean TIR counts over target pixels above the deep-space offset, in units of the NETD noise (counts).
fn tir_snr(sim: &Simulator, f: &Frame) -> f64 {
    let (g, sigma) = tir_gain_sigma(&sim.config.tir, &sim.planck);
    let (s, n) = f
        .thermal
        .iter()
        .zip(&f.mask)
        .filter(|(_, &m)| m)
        .fold((0.0, 0usize), |(s, n), (&v, _)| (s + v as f64, n + 1));
    (s / n.max(1) as f64 - sim.config.tir.offset_counts) / (g * sigma)
}

fn frames(case: CaseSel) -> (Simulator, Vec<Frame>) {
    let sim = Simulator::new(Config::new(case));
    let v = (0..N)
        .map(|i| sim.frame(SEED, i))
        .filter(|f| f.mask.iter().any(|&m| m))
        .collect();
    (sim, v)
}

#[test]
fn case_a_is_lit_and_not_saturated() {
    let (sim, fr) = frames(CaseSel::A);
    assert!(fr.len() as u64 >= N * 9 / 10);
    let floor = sim.config.visible.noise_floor_dn();
    for f in &fr {
        assert_eq!(f.labels.case, Case::A);
        assert!(
            f.labels.sat_frac <= 0.10,
            "frame {}: sat_frac {}",
            f.labels.frame_index,
            f.labels.sat_frac
        );
        let s = target_signal(&sim, f);
        assert!(
            s >= 5.0 * floor,
            "frame {}: target signal {s} DN < 5 × floor {floor}",
            f.labels.frame_index
        );
        assert!(tir_snr(&sim, f) >= 20.0);
    }
}

#[test]
fn case_b_visible_at_noise_floor_tir_intact() {
    let (sim, fr) = frames(CaseSel::B);
    let floor = sim.config.visible.noise_floor_dn();
    for f in &fr {
        assert_eq!(f.labels.case, Case::B);
        let s = target_signal(&sim, f);
        assert!(
            s <= floor,
            "frame {}: target signal {s} DN above noise floor {floor}",
            f.labels.frame_index
        );
        let snr = tir_snr(&sim, f);
        assert!(
            snr >= 20.0,
            "frame {}: TIR target {snr} NETD above space",
            f.labels.frame_index
        );
        assert_eq!(f.labels.sat_frac, 0.0);
        assert!(f.labels.cycle_deg >= 120.0);
    }
}

#[test]
fn case_c_saturates_a_large_part_of_the_target() {
    let (sim, fr) = frames(CaseSel::C);
    let mut glints = 0;
    for f in &fr {
        assert_eq!(f.labels.case, Case::C);
        assert!(
            f.labels.sat_frac >= 0.30,
            "frame {}: sat_frac {}",
            f.labels.frame_index,
            f.labels.sat_frac
        );
        assert!(tir_snr(&sim, f) >= 20.0);
        // A constructed glint: the sun mirrored about the solar-array normal lands near the view direction.
        let (q, _) = f.pose;
        let n = q * nalgebra::Vector3::z();
        let s = nalgebra::Vector3::new(
            f.labels.sun_dir_c[0] as f64,
            f.labels.sun_dir_c[1] as f64,
            f.labels.sun_dir_c[2] as f64,
        );
        let c = nalgebra::Vector3::new(
            f.labels.centroid_c[0] as f64,
            f.labels.centroid_c[1] as f64,
            f.labels.centroid_c[2] as f64,
        );
        let refl = n * (2.0 * n.dot(&s)) - s;
        if refl.dot(&(-c.normalize())) > 8f64.to_radians().cos() {
            glints += 1;
        }
    }
    // About half the C frames are glint-aligned (glint_prob = 0.5).
    assert!(
        glints as f64 >= 0.3 * fr.len() as f64,
        "{glints} glints of {}",
        fr.len()
    );
}

#[test]
fn illumination_cycle_runs_from_sun_to_eclipse() {
    let (sim, fr) = frames(CaseSel::Cycle);
    let floor = sim.config.visible.noise_floor_dn();
    let (mut early, mut late) = (0, 0);
    for f in &fr {
        assert_eq!(f.labels.case, Case::Cycle);
        let c = f.labels.cycle_deg as f64;
        assert!((0.0..=180.0).contains(&c));
        let s = target_signal(&sim, f);
        if c <= 60.0 {
            assert!(s >= 5.0 * floor, "cycle {c}: signal {s}");
            early += 1;
        }
        if c >= 115.0 {
            assert!(s <= floor, "cycle {c}: signal {s}");
            late += 1;
        }
        assert!(tir_snr(&sim, f) >= 20.0);
    }
    assert!(early > 10 && late > 10);
}

#[test]
fn mixed_draws_all_cases_and_lrf_misses_in_range() {
    let sim = Simulator::new(Config::new(CaseSel::Mixed));
    let n = 400;
    let mut counts = [0usize; 4];
    let mut miss = 0;
    let mut outl = 0;
    let mut earth = 0;
    for i in 0..n {
        let f = sim.frame(SEED, i);
        counts[f.labels.case.code() as usize] += 1;
        miss += (!f.labels.range_valid) as usize;
        outl += f.labels.outlier as usize;
        earth += (f.earth_frac > 0.05) as usize;
        let r = (f.pose.0 * sim.tango.centroid_body() + f.pose.1).norm();
        assert!((3.0..=20.0).contains(&r));
        // The target stays mostly in the image: its centroid projects inside the frame.
        let p = sim
            .camera
            .project(&(f.pose.0 * sim.tango.centroid_body() + f.pose.1))
            .unwrap();
        assert!((0.0..128.0).contains(&p.x) && (0.0..128.0).contains(&p.y));
        // Ray casting and projection agree: the centroid is inside the body, so the pixel it projects to sees
        // the target (checked away from pixel borders, where the centre ray may pass beside a thin silhouette).
        let (fx, fy) = (p.x.fract(), p.y.fract());
        if (0.2..0.8).contains(&fx) && (0.2..0.8).contains(&fy) {
            assert!(
                f.mask[p.y as usize * 128 + p.x as usize],
                "frame {i}: centroid pixel not on target"
            );
        }
    }
    println!("cases {counts:?}, LRF miss {miss}/{n}, outliers {outl}, Earth in view {earth}/{n}");
    for (k, &c) in counts.iter().enumerate() {
        let expect = sim.config.mix[k] * n as f64;
        assert!(
            (c as f64 - expect).abs() < 0.35 * expect,
            "case {k}: {c} vs {expect}"
        );
    }
    let m = miss as f64 / n as f64;
    assert!((0.20..=0.40).contains(&m), "LRF miss rate {m}");
    assert!(outl <= n as usize / 20);
    assert!(earth > 0 && earth < n as usize, "Earth in {earth} of {n}");
}
