//! The tracking filter on synthetic measurement streams: truth from the filter's own motion model
//! (white angular and linear acceleration), measurements with known Gaussian noise, so that the
//! filter's covariance can be held to chi-square bounds (NEES, NIS), and injected faults (short
//! returns, wrong attitudes, wrong symmetry labels, a dropout) to its gates and its coasting.
//! Independent of any network.

use nalgebra::{UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tmf_nostd::pipeline_geometry::{CENTROID_BODY_M, LRF_CENTROID_OFFSET_M};
use tmf_nostd::pnp::BODY_Z_SYMMETRY;
use tmf_nostd::track::{exp_map, log_map, Health, PoseMeasurement, TrackConfig, TrackEstimate, TrackInput, Tracker, Verdict};
use tmf_nostd::Error;

const DT_US: u64 = 1_000_000;

/// The synthetic world's filter constants: white measurement noise (no frame-to-frame correlation,
/// unlike the pipeline's), a slow tumble's angular-acceleration density, the single-frame σ.
const SYNTHETIC: TrackConfig = TrackConfig {
    angular_accel_psd: 1e-8,
    attitude_sigma_rad: 0.25,
    lateral_sigma_per_m: 0.01,
    lateral_sigma_floor_m: 1e-6,
    depth_sigma_ranged_m: 0.15,
    depth_sigma_null_per_m: 0.10,
    correlation_frames: 1.0,
    ..TrackConfig::DEFAULT
};

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

fn nvec(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(normal(rng), normal(rng), normal(rng))
}

fn quat(q: &[f32; 4]) -> UnitQuaternion<f32> {
    UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// Wilson–Hilferty: the `p` quantile of chi-square with `k` degrees of freedom (`z` its normal quantile).
fn chi2_quantile(z: f64, k: f64) -> f64 {
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}

/// The true relative state, driven by the filter's own model (exact discretisation of white
/// acceleration: per axis the (angle, rate) and (position, velocity) increments are correlated).
struct Truth {
    q: UnitQuaternion<f64>,
    omega: Vector3<f64>,
    t: Vector3<f64>,
    v: Vector3<f64>,
}

impl Truth {
    fn new(rng: &mut ChaCha8Rng) -> Self {
        let q = UnitQuaternion::from_scaled_axis(nvec(rng) * 2.0);
        let omega = nvec(rng).normalize() * 0.3f64.to_radians() * rng.random_range(0.5..1.5);
        let t = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(6.0..14.0));
        let v = nvec(rng) * 0.01;
        Truth { q, omega, t, v }
    }

    fn step(&mut self, rng: &mut ChaCha8Rng, cfg: &TrackConfig, dt: f64) {
        let kick = |psd: f64, rng: &mut ChaCha8Rng| {
            // Cholesky of psd·[[dt³/3, dt²/2], [dt²/2, dt]] applied to two normals per axis.
            let (a, b, c) = (psd * dt.powi(3) / 3.0, psd * dt * dt / 2.0, psd * dt);
            let l11 = a.sqrt();
            let l21 = b / l11;
            let l22 = (c - l21 * l21).sqrt();
            let (z1, z2) = (nvec(rng), nvec(rng));
            (z1 * l11, z1 * l21 + z2 * l22)
        };
        let (dth, dw) = kick(cfg.angular_accel_psd as f64, rng);
        let (dp, dv) = kick(cfg.accel_psd as f64, rng);
        self.q = UnitQuaternion::from_scaled_axis(dth) * UnitQuaternion::from_scaled_axis(self.omega * dt) * self.q;
        self.t += self.v * dt + dp;
        self.omega += dw;
        self.v += dv;
    }

    fn centroid(&self) -> Vector3<f64> {
        self.t + self.q * Vector3::from(CENTROID_BODY_M.map(f64::from))
    }

    /// The filter's error against the truth, `[δθ, δω, δt, δv]`.
    fn error(&self, e: &TrackEstimate) -> [f64; 12] {
        let q = e.rotation.cast::<f64>();
        let dth = log_map(&(self.q * q.inverse()).cast::<f32>()).cast::<f64>();
        let dw = self.omega - e.angular_rate_rad_s.cast::<f64>();
        let dt = self.t - e.translation_m.cast::<f64>();
        let dv = self.v - e.velocity_m_s.cast::<f64>();
        let mut x = [0.0; 12];
        for i in 0..3 {
            (x[i], x[3 + i], x[6 + i], x[9 + i]) = (dth[i], dw[i], dt[i], dv[i]);
        }
        x
    }
}

/// The normalised estimation error squared of the block of `N` error-state components starting at `from`.
fn nees<const N: usize>(tr: &Tracker, x: &[f64; 12], from: usize) -> f64 {
    let p = tr.covariance().cast::<f64>();
    let sub = p.fixed_view::<N, N>(from, from).into_owned();
    let xs = nalgebra::SVector::<f64, N>::from_column_slice(&x[from..from + N]);
    let inv = sub.try_inverse().expect("covariance is invertible");
    (xs.transpose() * inv * xs)[(0, 0)]
}

/// A measurement of the truth with the filter's stated noise (`sigma_scale` 1 for a consistent stream).
fn measure(rng: &mut ChaCha8Rng, cfg: &TrackConfig, truth: &Truth, ranged: bool) -> PoseMeasurement {
    let q = UnitQuaternion::from_scaled_axis(nvec(rng) * cfg.attitude_sigma_rad as f64) * truth.q;
    let d = truth.t.norm();
    let u = truth.t / d;
    let lat = (cfg.lateral_sigma_per_m as f64 * d).hypot(cfg.lateral_sigma_floor_m as f64);
    let dep = if ranged { cfg.depth_sigma_ranged_m as f64 } else { cfg.depth_sigma_null_per_m as f64 * d };
    let n = nvec(rng) * lat;
    let n = n - u * u.dot(&n) + u * (normal(rng) * dep);
    PoseMeasurement::untied(q.cast::<f32>(), (truth.t + n).cast::<f32>(), ranged)
}

fn range_of(rng: &mut ChaCha8Rng, cfg: &TrackConfig, truth: &Truth) -> f32 {
    (truth.centroid().norm() - LRF_CENTROID_OFFSET_M as f64 + normal(rng) * cfg.range_sigma_m as f64) as f32
}

#[test]
fn nees_and_nis_lie_inside_their_chi_square_bounds() {
    // The estimator's algebra under its own assumptions: an attitude σ small enough (5.7°) that the
    // symmetric variants (90° apart) never compete, so the errors stay Gaussian. The shipped σ
    // (14.3°) makes a wrong snap possible in the first frames, where the state is as uncertain as
    // one measurement: `a_poor_first_estimate_converges` and the symmetry test cover that regime.
    let cfg = TrackConfig { attitude_sigma_rad: 0.1, ..SYNTHETIC };
    let (runs, steps, burn) = (40usize, 300usize, 30usize);
    let mut nees_sum = vec![0.0f64; steps];
    let mut nis_pose = vec![0.0f64; steps];
    let mut nis_range = vec![0.0f64; steps];
    for run in 0..runs {
        let mut rng = ChaCha8Rng::seed_from_u64(1000 + run as u64);
        let mut truth = Truth::new(&mut rng);
        let mut tr = Tracker::new(cfg).unwrap();
        for k in 0..steps {
            if k > 0 {
                truth.step(&mut rng, &cfg, 1.0);
            }
            let ranged = k % 5 != 4; // one frame in five without a range
            let pose = measure(&mut rng, &cfg, &truth, ranged);
            let range = ranged.then(|| range_of(&mut rng, &cfg, &truth));
            let e = tr.step(&TrackInput { timestamp_us: k as u64 * DT_US, pose: Some(pose), range_m: range }).unwrap();
            assert_ne!(e.health, Health::Lost, "run {run} step {k}");
            nees_sum[k] += nees::<12>(&tr, &truth.error(&e), 0);
            if let Verdict::Accepted(n) | Verdict::Gated(n) = e.pose {
                nis_pose[k] += n as f64;
            }
            if let Verdict::Accepted(n) | Verdict::Gated(n) = e.range {
                nis_range[k] += n as f64;
            }
        }
    }
    // Per step, the mean over the runs of a chi-square(n) statistic is chi-square(runs·n)/runs; its
    // two-sided 99 % interval. At most 5 % of the steps may fall outside (1 % expected).
    let check = |name: &str, sums: &[f64], dof: f64, count: &dyn Fn(usize) -> f64| {
        let mut outside = 0;
        let mut mean = 0.0;
        let mut n = 0;
        for (k, s) in sums.iter().enumerate().skip(burn) {
            let m = count(k);
            if m == 0.0 {
                continue;
            }
            let avg = s / m;
            let (lo, hi) = (chi2_quantile(-2.5758, m * dof) / m, chi2_quantile(2.5758, m * dof) / m);
            outside += usize::from(!(lo..=hi).contains(&avg));
            mean += avg;
            n += 1;
        }
        let share = outside as f64 / n as f64;
        eprintln!("{name}: mean {:.2} (dof {dof}), {:.1} % of steps outside the 99 % interval", mean / n as f64, 100.0 * share);
        assert!(share <= 0.05, "{name}: {:.1} % of steps outside", 100.0 * share);
    };
    let all = |_k: usize| runs as f64;
    let ranged = |k: usize| if k % 5 != 4 { runs as f64 } else { 0.0 };
    check("NEES", &nees_sum, 12.0, &all);
    check("NIS pose", &nis_pose, 6.0, &all);
    check("NIS range", &nis_range, 1.0, &ranged);
}

#[test]
fn a_poor_first_estimate_converges() {
    let cfg = SYNTHETIC;
    let mut worst: (f64, f64) = (0.0, 0.0);
    for run in 0..20u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(2000 + run);
        let mut truth = Truth::new(&mut rng);
        let mut tr = Tracker::new(cfg).unwrap();
        // The first measurement is 25° and 1.2 m off (within the gates' reach of the truth).
        let bad = PoseMeasurement::untied(
            (UnitQuaternion::from_scaled_axis(nvec(&mut rng).normalize() * 25f64.to_radians()) * truth.q).cast::<f32>(),
            (truth.t + nvec(&mut rng).normalize() * 1.2).cast::<f32>(),
            false,
        );
        tr.step(&TrackInput { timestamp_us: 0, pose: Some(bad), range_m: None }).unwrap();
        let mut e = None;
        for k in 1..120u64 {
            truth.step(&mut rng, &cfg, 1.0);
            let pose = measure(&mut rng, &cfg, &truth, true);
            let range = range_of(&mut rng, &cfg, &truth);
            e = Some(tr.step(&TrackInput { timestamp_us: k * DT_US, pose: Some(pose), range_m: Some(range) }).unwrap());
        }
        let e = e.unwrap();
        let rot = (truth.q.angle_to(&e.rotation.cast::<f64>())).to_degrees();
        let pos = (truth.t - e.translation_m.cast::<f64>()).norm();
        worst = (worst.0.max(rot), worst.1.max(pos));
        assert_eq!(e.health, Health::Tracking);
        // Inside four of its own σ (the attitude σ is per axis, the error's norm spans three).
        assert!(rot.to_radians() < 4.0 * 3f64.sqrt() * e.attitude_sigma_rad as f64, "run {run}: {rot:.1}° vs σ {:.1}°", e.attitude_sigma_rad.to_degrees());
        assert!(pos < 4.0 * e.position_sigma_m as f64, "run {run}: {pos:.3} m vs σ {:.3} m", e.position_sigma_m);
    }
    eprintln!("after 120 s: worst attitude error {:.2}°, worst position error {:.3} m", worst.0, worst.1);
    // Single-frame σ: 14.3° per axis and 0.15 m in depth; 120 frames later, several times less.
    assert!(worst.0 < 12.0 && worst.1 < 0.15, "{worst:?}");
}

#[test]
fn outliers_are_gated_and_good_frames_kept() {
    let cfg = SYNTHETIC;
    let (mut short, mut short_gated, mut wrong, mut wrong_gated, mut good, mut good_gated) = (0, 0, 0, 0, 0, 0);
    for run in 0..20u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(3000 + run);
        let mut truth = Truth::new(&mut rng);
        let mut tr = Tracker::new(cfg).unwrap();
        for k in 0..300u64 {
            if k > 0 {
                truth.step(&mut rng, &cfg, 1.0);
            }
            let mut pose = measure(&mut rng, &cfg, &truth, true);
            let mut range = range_of(&mut rng, &cfg, &truth);
            let (is_short, is_wrong) = (k > 20 && rng.random_bool(0.1), k > 20 && rng.random_bool(0.1));
            if is_short {
                range *= rng.random_range(0.3..0.9); // multipath / debris: a short return
            }
            if is_wrong {
                // An attitude far from the truth and from each of its symmetric variants, or a
                // position a metre off.
                if rng.random_bool(0.5) {
                    let axis = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 0.0).normalize();
                    pose.rotation = (truth.q * UnitQuaternion::from_scaled_axis(axis * 1.6)).cast::<f32>();
                } else {
                    pose.translation_m += (nvec(&mut rng).normalize() * 1.0).cast::<f32>();
                }
            }
            let e = tr.step(&TrackInput { timestamp_us: k * DT_US, pose: Some(pose), range_m: Some(range) }).unwrap();
            assert_ne!(e.health, Health::Lost, "run {run} step {k}");
            let gated = |v: Verdict| matches!(v, Verdict::Gated(_));
            if is_short {
                short += 1;
                short_gated += usize::from(gated(e.range));
            }
            if is_wrong {
                wrong += 1;
                wrong_gated += usize::from(gated(e.pose));
            } else if k > 20 {
                good += 1;
                good_gated += usize::from(gated(e.pose));
            }
        }
        let e = tr.step(&TrackInput { timestamp_us: 300 * DT_US, pose: None, range_m: None }).unwrap();
        let rot = truth.q.angle_to(&e.rotation.cast::<f64>());
        assert!(rot < 4.0 * 3f64.sqrt() * e.attitude_sigma_rad as f64, "run {run}: attitude {:.1}° off after the outliers", rot.to_degrees());
    }
    let pct = |a: usize, b: usize| 100.0 * a as f64 / b as f64;
    eprintln!(
        "short returns gated {:.1} % of {short}; wrong poses gated {:.1} % of {wrong}; good poses gated {:.2} % of {good}",
        pct(short_gated, short),
        pct(wrong_gated, wrong),
        pct(good_gated, good)
    );
    // A short return is at least 10 % of ~10 m short (≥ 6σ); a wrong pose 92° or 1 m off.
    assert!(pct(short_gated, short) > 95.0);
    assert!(pct(wrong_gated, wrong) > 95.0);
    assert!(pct(good_gated, good) < 1.0, "the 99.9 % gate should keep nearly every good frame");
}

#[test]
fn wrong_symmetry_labels_are_outvoted() {
    let cfg = SYNTHETIC;
    let mut right = 0;
    let runs = 30;
    for run in 0..runs {
        let mut rng = ChaCha8Rng::seed_from_u64(4000 + run as u64);
        let mut truth = Truth::new(&mut rng);
        let mut tr = Tracker::new(cfg).unwrap();
        let mut last = None;
        for k in 0..300u64 {
            if k > 0 {
                truth.step(&mut rng, &cfg, 1.0);
            }
            let mut pose = measure(&mut rng, &cfg, &truth, true);
            // The keypoints are labelled in a random symmetry; the tie-break names the right one
            // with probability 0.55 (the shipped networks' 53–61 %), with logits of a mildly
            // confident net, and the measured attitude is the one its choice implies.
            let label = rng.random_range(0..4usize);
            let choice = if k == 0 || rng.random_bool(0.45) { (label + rng.random_range(1..4usize)) % 4 } else { label };
            let mut logits = [0.0f32; 4];
            logits[choice] = 1.0;
            let kp = pose.rotation * quat(&BODY_Z_SYMMETRY[label]);
            pose.rotation = kp * quat(&BODY_Z_SYMMETRY[choice]).inverse();
            (pose.tie_break, pose.symmetry) = (logits, choice as u8);
            let range = range_of(&mut rng, &cfg, &truth);
            last = Some(tr.step(&TrackInput { timestamp_us: k * DT_US, pose: Some(pose), range_m: Some(range) }).unwrap());
        }
        let err = truth.q.angle_to(&last.unwrap().rotation.cast::<f64>()).to_degrees();
        right += usize::from(err < 10.0);
    }
    eprintln!("right symmetry after 300 frames in {right} of {runs} runs (the first frame always wrong)");
    assert!(right >= runs - 2);
}

#[test]
fn coasting_error_grows_as_the_covariance_says() {
    let cfg = SYNTHETIC;
    let (runs, coast) = (60usize, 60u64);
    let mut nees_pos = 0.0;
    let mut grew = 0;
    for run in 0..runs {
        let mut rng = ChaCha8Rng::seed_from_u64(5000 + run as u64);
        let mut truth = Truth::new(&mut rng);
        let mut tr = Tracker::new(cfg).unwrap();
        let mut sigma_before = 0.0;
        for k in 0..(120 + coast) {
            if k > 0 {
                truth.step(&mut rng, &cfg, 1.0);
            }
            let dropout = k >= 120;
            let pose = (!dropout).then(|| measure(&mut rng, &cfg, &truth, true));
            let range = (!dropout).then(|| range_of(&mut rng, &cfg, &truth));
            let e = tr.step(&TrackInput { timestamp_us: k * DT_US, pose, range_m: range }).unwrap();
            if k == 119 {
                sigma_before = e.position_sigma_m;
            }
            if dropout {
                assert_eq!(e.health, Health::Coasting);
            }
            if k == 120 + coast - 1 {
                nees_pos += nees::<6>(&tr, &truth.error(&e), 6);
                grew += usize::from(e.position_sigma_m > sigma_before);
            }
        }
    }
    let mean = nees_pos / runs as f64;
    let m = runs as f64;
    let (lo, hi) = (chi2_quantile(-2.5758, m * 6.0) / m, chi2_quantile(2.5758, m * 6.0) / m);
    eprintln!("position/velocity NEES after a {coast} s dropout: {mean:.2} (99 % interval {lo:.2}–{hi:.2})");
    assert_eq!(grew, runs, "the position σ must grow while coasting");
    assert!((lo..=hi).contains(&mean));
}

#[test]
fn bad_input_changes_nothing_and_loss_restarts() {
    let cfg = SYNTHETIC;
    let mut rng = ChaCha8Rng::seed_from_u64(6000);
    let truth = Truth::new(&mut rng);
    let mut tr = Tracker::new(cfg).unwrap();
    tr.step(&TrackInput { timestamp_us: 10, pose: Some(measure(&mut rng, &cfg, &truth, true)), range_m: Some(9.0) }).unwrap();
    let before = tr.clone();
    // A repeated or earlier timestamp is an error and changes nothing.
    for ts in [10, 5] {
        assert_eq!(tr.step(&TrackInput { timestamp_us: ts, pose: None, range_m: None }).err(), Some(Error::TimeNotIncreasing));
        assert_eq!(tr, before);
    }
    // Non-finite measurements are set aside and reported; the step coasts.
    let mut nan = measure(&mut rng, &cfg, &truth, true);
    nan.translation_m.x = f32::NAN;
    let e = tr.step(&TrackInput { timestamp_us: 20, pose: Some(nan), range_m: Some(f32::INFINITY) }).unwrap();
    assert_eq!((e.health, e.pose, e.range), (Health::Coasting, Verdict::Invalid, Verdict::Invalid));
    // So are a non-unit attitude built unchecked (found by the fuzzer), a body origin behind the
    // camera, and anything beyond MAX_DISTANCE_M.
    let good = measure(&mut rng, &cfg, &truth, true);
    let huge = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(2.4e30f32, 2.4e30, 2.4e30, 2.4e30));
    let behind = Vector3::new(0.2f32, 0.0, -5.0);
    for (k, (pose, range)) in [
        (PoseMeasurement { rotation: huge, ..good }, 9.0),
        (PoseMeasurement { translation_m: behind, ..good }, 9.0),
        (PoseMeasurement { translation_m: Vector3::new(0.0, 0.0, 2e3), ..good }, 2e3),
    ]
    .into_iter()
    .enumerate()
    {
        let before = tr.clone();
        let e = tr.step(&TrackInput { timestamp_us: 21 + k as u64, pose: Some(pose), range_m: Some(range) }).unwrap();
        assert_eq!(e.pose, Verdict::Invalid, "case {k}");
        assert_eq!(e.range == Verdict::Invalid, k == 2, "case {k}: only the far range is set aside");
        assert_ne!(tr.covariance(), before.covariance(), "time moved on: the state was predicted");
    }
    // A long gap loses the state; the next pose starts it again.
    let e = tr.step(&TrackInput { timestamp_us: 20 + 200 * DT_US, pose: None, range_m: None }).unwrap();
    assert_eq!(e.health, Health::Lost);
    assert!(e.position_sigma_m.is_infinite());
    let e = tr.step(&TrackInput { timestamp_us: 21 + 200 * DT_US, pose: Some(measure(&mut rng, &cfg, &truth, true)), range_m: None }).unwrap();
    assert_eq!((e.health, e.pose), (Health::Tracking, Verdict::Initialised));
    // A target that jumps elsewhere and stays there: the gates reject it until the rejection
    // limit, the state is lost, and the filter restarts on the new target.
    let moved = Truth { t: truth.t + Vector3::new(4.0, 0.0, 8.0), ..truth };
    let mut lost_at = None;
    for k in 0..20u64 {
        let e = tr.step(&TrackInput { timestamp_us: (202 + k) * DT_US, pose: Some(measure(&mut rng, &cfg, &moved, true)), range_m: None }).unwrap();
        if e.health == Health::Lost {
            lost_at = Some(k);
            break;
        }
    }
    assert_eq!(lost_at, Some(u64::from(cfg.max_rejections) - 1));
    let e = tr.step(&TrackInput { timestamp_us: 230 * DT_US, pose: Some(measure(&mut rng, &cfg, &moved, true)), range_m: None }).unwrap();
    assert_eq!(e.pose, Verdict::Initialised);
    assert!((e.translation_m.cast::<f64>() - moved.t).norm() < 1.0);
}

/// Errors that persist from frame to frame (the same view gives the same error): a first-order
/// autoregressive bias with a 15-frame time constant, whose long-run average is ~2τ = 30 times
/// less informative than white noise of the same spread. Weighting each frame as white (1 frame)
/// makes the filter overconfident; `correlation_frames = 30` keeps its NEES near its dimension.
#[test]
fn correlated_errors_need_correlation_frames() {
    let tau = 15.0f64;
    let a = (-1.0 / tau).exp();
    let k = (1.0 - a * a).sqrt();
    let mean_nees = |cfg: TrackConfig| {
        let (mut sum, mut count) = (0.0, 0.0);
        for run in 0..30u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(7000 + run);
            let mut truth = Truth::new(&mut rng);
            let mut tr = Tracker::new(cfg).unwrap();
            let (mut b_att, mut b_pos, mut b_rng) = (nvec(&mut rng), nvec(&mut rng), normal(&mut rng));
            for step in 0..400u64 {
                if step > 0 {
                    truth.step(&mut rng, &cfg, 1.0);
                }
                b_att = b_att * a + nvec(&mut rng) * k;
                b_pos = b_pos * a + nvec(&mut rng) * k;
                b_rng = b_rng * a + normal(&mut rng) * k;
                let d = truth.t.norm();
                let u = truth.t / d;
                let (lat, dep) = ((cfg.lateral_sigma_per_m as f64 * d).hypot(cfg.lateral_sigma_floor_m as f64), cfg.depth_sigma_ranged_m as f64);
                let n = b_pos * lat;
                let n = n - u * u.dot(&n) + u * (b_pos.dot(&u) * dep);
                let q = UnitQuaternion::from_scaled_axis(b_att * cfg.attitude_sigma_rad as f64) * truth.q;
                let pose = PoseMeasurement::untied(q.cast::<f32>(), (truth.t + n).cast::<f32>(), true);
                let range = (truth.centroid().norm() - LRF_CENTROID_OFFSET_M as f64 + b_rng * cfg.range_sigma_m as f64) as f32;
                let e = tr.step(&TrackInput { timestamp_us: step * DT_US, pose: Some(pose), range_m: Some(range) }).unwrap();
                if step >= 100 && matches!(e.health, Health::Tracking) {
                    sum += nees::<12>(&tr, &truth.error(&e), 0);
                    count += 1.0;
                }
            }
        }
        sum / count
    };
    // As in the NEES test, an attitude σ at which the symmetric variants never compete.
    let base = TrackConfig { attitude_sigma_rad: 0.1, ..SYNTHETIC };
    let (white, weighted) = (mean_nees(base), mean_nees(TrackConfig { correlation_frames: 30.0, ..base }));
    eprintln!("correlated errors: NEES {white:.1} weighting frames as white, {weighted:.1} with correlation_frames = 30 (dof 12)");
    assert!(white > 36.0, "white weighting should be overconfident: {white:.1}");
    assert!((6.0..24.0).contains(&weighted), "{weighted:.1}");
}

#[test]
fn the_shipped_constants_are_valid() {
    assert_eq!(TrackConfig::DEFAULT.check(), Ok(()));
    assert_eq!(Tracker::new(TrackConfig::default()).map(|t| *t.config()), Ok(TrackConfig::DEFAULT));
}

#[test]
fn exp_map_matches_nalgebra() {
    let v = Vector3::new(0.2f32, -0.4, 0.9);
    assert!(exp_map(&v).angle_to(&UnitQuaternion::from_scaled_axis(v)) < 1e-6);
}
