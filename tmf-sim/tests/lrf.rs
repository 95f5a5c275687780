//! LRF model statistics: noise σ = 0.02 m + 0.1 % of range, ~2 % short outliers, nulls only on misses.

use tmf_sim::{CaseSel, Config, Simulator};

#[test]
fn lrf_noise_outliers_and_nulls() {
    let sim = Simulator::new(Config::new(CaseSel::B));
    let (mut z2, mut n, mut hits, mut outl) = (0.0, 0usize, 0usize, 0usize);
    for i in 0..800 {
        let f = sim.frame(77, i);
        let l = &f.labels;
        let truth = sim
            .tango
            .ray_hit(&nalgebra::Vector3::zeros(), &f.beam_c, &f.pose);
        assert_eq!(truth.is_some(), l.range_valid, "frame {i}");
        // The jitter is small: the beam stays within 0.2° of the boresight.
        assert!(f.beam_c.z > 0.2f64.to_radians().cos());
        if !l.range_valid {
            assert!(l.range_m.is_nan() && l.range_true_m.is_nan() && !l.outlier);
            continue;
        }
        hits += 1;
        let (r, t) = (l.range_m as f64, l.range_true_m as f64);
        if l.outlier {
            outl += 1;
            assert!(
                r >= 0.3 * t - 1e-4 && r <= 0.95 * t + 1e-4,
                "outlier {r} of {t}"
            );
        } else {
            let z = (r - t) / (0.02 + 0.001 * t);
            z2 += z * z;
            n += 1;
        }
    }
    let sd = (z2 / n as f64).sqrt();
    assert!((0.9..1.1).contains(&sd), "normalised LRF noise sd {sd}");
    let of = outl as f64 / hits as f64;
    assert!(
        (0.005..0.045).contains(&of),
        "outlier fraction {of} of {hits} hits"
    );
}
