//! `Simulator::sensor_frame`: the 512×512 sensor frame of a scene is the 128×128 frame's scene at 4×
//! the resolution — the same pose, the same target silhouette, the same radiometry once binned 4×4 —
//! and it is deterministic.

use tmf_sim::{CaseSel, Config, Simulator};

fn bin4<T: Copy + Into<f64>>(img: &[T]) -> Vec<f64> {
    (0..128 * 128)
        .map(|i| {
            let (r, c) = (i / 128, i % 128);
            (0..16).map(|k| img[(4 * r + k / 4) * 512 + 4 * c + k % 4].into()).sum::<f64>() / 16.0
        })
        .collect()
}

#[test]
fn sensor_frames_are_the_frames_at_four_times_the_resolution() {
    let sim = Simulator::new(Config::new(CaseSel::A));
    let mut checked = 0;
    for index in 0..6 {
        let small = sim.frame(11, index);
        let big = sim.sensor_frame(11, index);
        assert_eq!(big.visible.len(), 512 * 512);
        assert_eq!(big.thermal.len(), 512 * 512);
        assert_eq!(big.pose, small.pose, "frame {index}: the scenario is the frame's");
        let target_small = small.mask.iter().filter(|&&m| m).count() as f64 / (128.0 * 128.0);
        let target_big = big.mask.iter().filter(|&&m| m).count() as f64 / (512.0 * 512.0);
        if target_small < 0.01 {
            continue; // too small a silhouette to compare areas
        }
        checked += 1;
        // Measured: within 1.2 % on these frames.
        assert!((target_big / target_small - 1.0).abs() < 0.03, "frame {index}: target area {target_big} vs {target_small}");
        // Binned, the thermal images agree to within the noise and the blur's reach (the NETD noise is
        // a few counts; edges move by the 3×3 blur's width). Measured: 0.7–2.5 % of the peak.
        let (tb, ts) = (bin4(&big.thermal), small.thermal.iter().map(|&v| f64::from(v)).collect::<Vec<_>>());
        let inside: Vec<f64> = small.mask.iter().zip(tb.iter().zip(&ts)).filter(|(m, _)| **m).map(|(_, (a, b))| (a - b).abs()).collect();
        let mean = inside.iter().sum::<f64>() / inside.len() as f64;
        let scale = ts.iter().cloned().fold(0.0, f64::max);
        assert!(mean < 0.05 * scale, "frame {index}: thermal differs by {mean} counts on the target (max {scale})");
    }
    assert!(checked >= 3, "only {checked} frames had a target to compare");
    let again = sim.sensor_frame(11, 2);
    let first = sim.sensor_frame(11, 2);
    assert!(again.visible == first.visible && again.thermal == first.thermal && again.labels.range_m.to_bits() == first.labels.range_m.to_bits());
}
