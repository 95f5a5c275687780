//! Time-ordered sequences: frames at a stated rate with motion that is consistent in time.
//!
//! - **Orbit and lighting**: the orbit angle runs `u(t) = u₀ + n t` (`n = 2π / period`), so the sun,
//!   the Earth, the eclipse and the target's temperatures (the thermal histories at orbit time
//!   `τ(u)`) move together; a sequence may cross eclipse entry (u ≈ 112.6°) or exit (≈ 247.4°).
//! - **Target attitude**: the tumble of one thermal history, `R_IB(τ)`, seen from the camera:
//!   `q(t) = R_CL · R_LI(u(t)) · R_IB(τ(t))`.
//! - **Chaser**: the camera is fixed in the chaser's LVLH frame (x radial, y along-track, z orbit
//!   normal), looking along ±V-bar at the target with a small pointing offset. The target centroid
//!   in LVLH follows Clohessy–Wiltshire free drift from a small velocity error, on top of either a
//!   V-bar hold at a fixed distance or a straight forced approach along V-bar (e.g. 20 → 3 m),
//!   whose guidance shrinks the drift in proportion to the distance.
//! - **Lighting case**: A while the sun is up (`sun_frac ≥ ½`), B in the umbra. The V-bar side and
//!   the start angle are drawn so that the sun lies behind the camera while it is up (ahead of
//!   the target for u₀ ∈ 30°–120°, behind it for 200°–290°).
//! - **LRF**: the shard's range is the open-loop one (the boresight beam with its jitter, as in
//!   single frames); [`Simulator::sequence_lrf`] casts a beam steered by the caller (closed-loop
//!   pointing) with an actuator jitter, from its own RNG stream. Besides beams that miss, the
//!   rangefinder has outages ([`SequenceConfig::dropout_fraction`]) during which it returns
//!   nothing although its beam is on the target.
//!
//! Each frame's bytes depend only on `(config, sequence config, seed, sequence, step)`: a
//! sequence can be made alone, and `--shard i/n` splits a job by sequence.

use crate::frame::{domain_rng, frame_rng, Case, Frame, Lrf, Scenario, Simulator, SENSOR_PX};
use crate::camera::{Camera, IMG};
use crate::render::{normal, uniform};
use crate::thermal::environment;
use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};
use rand::RngExt;
use serde::Serialize;
use std::f64::consts::TAU;

/// Parameters of a set of sequences (all recorded in the manifest).
#[derive(Clone, Debug, Serialize)]
pub struct SequenceConfig {
    /// Frames per sequence.
    pub frames: u64,
    /// Frame rate (Hz).
    pub rate_hz: f64,
    /// Share of sequences that approach (the others hold).
    pub approach_prob: f64,
    /// V-bar hold distance (m), uniform.
    pub hold_range_m: (f64, f64),
    /// Approach start and end distance (m).
    pub approach_m: (f64, f64),
    /// Velocity error driving the free drift, per LVLH axis (m/s, 1σ).
    pub drift_sigma_m_s: f64,
    /// Camera pointing offset from the target at the start, as a multiple of the target's apparent
    /// radius `atan(r_app / d)` (the single frames' `offset_mult`), uniform: the full-frame
    /// locator is trained inside that envelope and does not locate far outside it.
    pub boresight_offset_app: (f64, f64),
    /// Steered-beam actuator jitter per axis (deg, 1σ).
    pub steer_jitter_deg: f64,
    /// Share of the time the rangefinder returns nothing although its beam is on the target
    /// (specular foil turning the return away, detector recovery): outages of exponential length.
    pub dropout_fraction: f64,
    /// Mean outage length (s).
    pub dropout_mean_s: f64,
}

impl Default for SequenceConfig {
    fn default() -> Self {
        SequenceConfig {
            frames: 600,
            rate_hz: 1.0,
            approach_prob: 0.5,
            hold_range_m: (5.0, 16.0),
            approach_m: (20.0, 3.0),
            drift_sigma_m_s: 0.0003,
            boresight_offset_app: (0.0, 0.8),
            steer_jitter_deg: 0.05,
            dropout_fraction: 0.15,
            dropout_mean_s: 8.0,
        }
    }
}

/// One drawn sequence: where, when and how it flies.
#[derive(Clone, Debug, PartialEq)]
pub struct Sequence {
    /// Sequence index in the set.
    pub index: u64,
    /// Orbit angle at the first frame (rad from the sub-solar point).
    pub u0: f64,
    /// +1: the target lies ahead of the chaser (+V-bar); −1: behind.
    pub side: f64,
    /// Tumble history of the target.
    pub hist: usize,
    /// Start and end distance of the nominal trajectory (equal for a hold).
    pub range_m: (f64, f64),
    /// Velocity error of the free drift (LVLH, m/s).
    pub drift: Vector3<f64>,
    /// LVLH → camera rotation (constant: the camera is fixed in LVLH).
    pub r_cl: UnitQuaternion<f64>,
    /// Rangefinder outages `[start, end)` (s), in time order.
    pub dropouts: Vec<(f64, f64)>,
}

impl Sequence {
    /// Whether the rangefinder is out at `time_s`.
    pub fn dropout_at(&self, time_s: f64) -> bool {
        self.dropouts.iter().any(|&(a, b)| (a..b).contains(&time_s))
    }

    /// `lrf` as the rangefinder reports it at `time_s`: no range during an outage (the beam, and
    /// whether it lies on the target, `r_true`, are kept: pointing and ranging fail apart).
    fn outage(&self, time_s: f64, lrf: Lrf) -> Lrf {
        if self.dropout_at(time_s) {
            Lrf { range_m: f32::NAN, outlier: false, ..lrf }
        } else {
            lrf
        }
    }
}

/// A sequence frame and its time-domain labels.
#[derive(Clone, Debug)]
pub struct SequenceFrame {
    /// The frame (images, labels, pose, open-loop LRF).
    pub frame: Frame,
    /// Its time-domain labels.
    pub time: TimeLabels,
}

/// The time-domain labels of a sequence frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimeLabels {
    /// Sequence index.
    pub sequence: u64,
    /// Step within the sequence.
    pub step: u64,
    /// Time since the sequence's first frame (s).
    pub time_s: f64,
    /// True angular rate of the target relative to the camera, camera frame (rad/s):
    /// `q(t + h) = exp(ω h) ⊗ q(t)`.
    pub omega_c: Vector3<f64>,
    /// True velocity of the centroid in the camera frame (m/s).
    pub velocity_c: Vector3<f64>,
}

/// Mean motion of the orbit (rad/s).
fn mean_motion(sim: &Simulator) -> f64 {
    TAU / sim.config.orbit.period_s
}

/// Clohessy–Wiltshire free drift from the origin with velocity `v0` (LVLH: x radial, y along-track,
/// z normal) after `t` seconds at mean motion `n`.
pub fn cw_drift(v0: &Vector3<f64>, n: f64, t: f64) -> Vector3<f64> {
    let (s, c) = ((n * t).sin(), (n * t).cos());
    Vector3::new(
        s / n * v0.x + 2.0 / n * (1.0 - c) * v0.y,
        -2.0 / n * (1.0 - c) * v0.x + (4.0 * s - 3.0 * n * t) / n * v0.y,
        s / n * v0.z,
    )
}

/// The LVLH axes in inertial coordinates at orbit angle `u` (sun along +x, orbit in the x–y plane):
/// the rows of the inertial → LVLH rotation.
fn lvlh_from_inertial(u: f64) -> UnitQuaternion<f64> {
    let radial = Vector3::new(u.cos(), u.sin(), 0.0);
    let along = Vector3::new(-u.sin(), u.cos(), 0.0);
    let normal = Vector3::z();
    let m = Matrix3::from_rows(&[radial.transpose(), along.transpose(), normal.transpose()]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

impl Simulator {
    /// Draw sequence `index` of the set with `seed` (its own RNG stream).
    pub fn sequence(&self, sc: &SequenceConfig, seed: u64, index: u64) -> Sequence {
        let mut rng = domain_rng(b"tmf-sim/sequence/v1", seed, index);
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let u0 = if side > 0.0 { uniform(&mut rng, 30.0, 120.0) } else { uniform(&mut rng, 200.0, 290.0) }.to_radians();
        let hist = rng.random_range(0..self.thermal.len());
        let range_m = if rng.random_bool(sc.approach_prob) {
            sc.approach_m
        } else {
            let d = uniform(&mut rng, sc.hold_range_m.0, sc.hold_range_m.1);
            (d, d)
        };
        let drift = Vector3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)) * sc.drift_sigma_m_s;
        // Boresight: the LOS to the target turned by a small offset; a random roll about it.
        let los = Vector3::y() * side;
        let app = (self.config.r_app_m / range_m.0).atan();
        let off = uniform(&mut rng, sc.boresight_offset_app.0, sc.boresight_offset_app.1) * app;
        let tilt_axis = Unit::new_normalize(UnitQuaternion::from_axis_angle(&Unit::new_normalize(los), uniform(&mut rng, 0.0, TAU)) * Vector3::x());
        let z_c = UnitQuaternion::from_axis_angle(&tilt_axis, off) * los;
        let roll = uniform(&mut rng, 0.0, TAU);
        let x0 = if z_c.z.abs() < 0.9 { Vector3::z().cross(&z_c).normalize() } else { Vector3::x() };
        let x_c = UnitQuaternion::from_axis_angle(&Unit::new_normalize(z_c), roll) * x0;
        let y_c = z_c.cross(&x_c);
        let m = Matrix3::from_rows(&[x_c.transpose(), y_c.transpose(), z_c.transpose()]);
        let r_cl = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
        // Outages: alternating exponential up and down times with the stated share and mean.
        let mut dropouts = Vec::new();
        let span = sc.frames as f64 / sc.rate_hz;
        if sc.dropout_fraction > 0.0 && sc.dropout_mean_s > 0.0 {
            let up_mean = sc.dropout_mean_s * (1.0 - sc.dropout_fraction) / sc.dropout_fraction;
            let mut t = -up_mean * (1.0 - rng.random::<f64>()).ln();
            while t < span {
                let len = -sc.dropout_mean_s * (1.0 - rng.random::<f64>()).ln();
                dropouts.push((t, t + len));
                t += len - up_mean * (1.0 - rng.random::<f64>()).ln();
            }
        }
        Sequence { index, u0, side, hist, range_m, drift, r_cl, dropouts }
    }

    /// The scenario of `seq` at `time_s` (pose, lighting, temperatures' orbit time).
    fn sequence_scenario(&self, sc: &SequenceConfig, seq: &Sequence, time_s: f64) -> Scenario {
        let n = mean_motion(self);
        let u = seq.u0 + n * time_s;
        let period = self.config.orbit.period_s;
        let tau = (u / TAU * period).rem_euclid(period);
        let env = environment(u, self.thermal.vf.rho);
        let span = (sc.frames.saturating_sub(1)) as f64 / sc.rate_hz;
        // Linear in time, also just outside the span (the rates' central difference at the ends).
        let frac = if span > 0.0 { time_s / span } else { 0.0 };
        let d = seq.range_m.0 + (seq.range_m.1 - seq.range_m.0) * frac;
        // An approach's guidance shrinks the drift with the distance (the line-of-sight error
        // stays bounded as it closes); a hold drifts freely.
        let p_l = Vector3::y() * (seq.side * d) + cw_drift(&seq.drift, n, time_s) * (d / seq.range_m.0);
        let r_ci = seq.r_cl * lvlh_from_inertial(u);
        let r_ib = self.thermal.attitude(seq.hist, tau);
        let q = r_ci * r_ib;
        let c_c = seq.r_cl * p_l;
        let t = c_c - q * self.tango.centroid_body();
        let case = if env.sun_frac >= 0.5 { Case::A } else { Case::B };
        Scenario {
            case,
            hist: seq.hist,
            u,
            tau,
            c_c,
            q,
            t,
            r_ib,
            sun_b: r_ib.inverse_transform_vector(&env.sun_i),
            nadir_b: r_ib.inverse_transform_vector(&env.nadir_i),
            env,
        }
    }

    /// Frame `step` of `seq` at the sensor's resolution (512×512), with its open-loop LRF.
    pub fn sequence_frame(&self, sc: &SequenceConfig, seed: u64, seq: &Sequence, step: u64) -> SequenceFrame {
        let time_s = step as f64 / sc.rate_hz;
        let mut rng = frame_rng(seed, (seq.index << 32) | step);
        let s = self.sequence_scenario(sc, seq, time_s);
        let k = SENSOR_PX / IMG as f64;
        let cam = Camera { f: self.camera.f * k, cx: self.camera.cx * k, cy: self.camera.cy * k };
        let (rad, exposure, visible, thermal) = self.images(&s, &cam, SENSOR_PX as usize, None, &mut rng);
        let j = self.config.lrf_jitter_deg.to_radians();
        let beam = Vector3::new(j * normal(&mut rng), j * normal(&mut rng), 1.0).normalize();
        let lrf = seq.outage(time_s, self.lrf_along(&beam, &(s.q, s.t), &mut rng));
        let mut labels = self.labels((seq.index << 32) | step, &s, &lrf, &rad.mask, &visible);
        // An outage returns nothing although the beam is on the target.
        labels.range_valid &= lrf.range_m.is_finite();
        // Rates by a central difference of the scenario itself (the definition the filter uses).
        let h = 0.01;
        let (a, b) = (self.sequence_scenario(sc, seq, time_s - h), self.sequence_scenario(sc, seq, time_s + h));
        let omega_c = (b.q * a.q.inverse()).scaled_axis() / (2.0 * h);
        let velocity_c = (b.c_c - a.c_c) / (2.0 * h);
        let frame = Frame {
            visible,
            thermal,
            labels,
            pose: (s.q, s.t),
            mask: rad.mask,
            earth_frac: rad.earth_frac,
            exposure,
            beam_c: lrf.beam,
        };
        SequenceFrame { frame, time: TimeLabels { sequence: seq.index, step, time_s, omega_c, velocity_c } }
    }

    /// The LRF of frame `step` of `seq` along a steered beam: `command` (camera frame, any length)
    /// turned by the actuator jitter, against the true geometry at the frame's pose. Its own RNG
    /// stream, so the draw does not depend on who steers.
    pub fn sequence_lrf(&self, sc: &SequenceConfig, seed: u64, seq: &Sequence, step: u64, command: &Vector3<f64>) -> Lrf {
        let mut rng = domain_rng(b"tmf-sim/sequence-lrf/v1", seed, (seq.index << 32) | step);
        let s = self.sequence_scenario(sc, seq, step as f64 / sc.rate_hz);
        let j = sc.steer_jitter_deg.to_radians();
        let dir = command.try_normalize(1e-12).unwrap_or_else(Vector3::z);
        let jitter = UnitQuaternion::from_scaled_axis(Vector3::new(j * normal(&mut rng), j * normal(&mut rng), 0.0));
        let beam = UnitQuaternion::rotation_between(&Vector3::z(), &dir).unwrap_or_else(UnitQuaternion::identity) * (jitter * Vector3::z());
        seq.outage(step as f64 / sc.rate_hz, self.lrf_along(&beam, &(s.q, s.t), &mut rng))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{CaseSel, Config};

    #[test]
    fn cw_drift_solves_the_cw_equations() {
        let (n, v0) = (1.1e-3, Vector3::new(1e-3, -2e-3, 5e-4));
        let p = |t: f64| cw_drift(&v0, n, t);
        let h = 0.5;
        for t in [10.0, 300.0, 2000.0] {
            let (x, xp, xm) = (p(t), p(t + h), p(t - h));
            let (vel, acc) = ((xp - xm) / (2.0 * h), (xp - 2.0 * x + xm) / (h * h));
            // ẍ = 3n²x + 2nẏ, ÿ = −2nẋ, z̈ = −n²z
            let want = Vector3::new(3.0 * n * n * x.x + 2.0 * n * vel.y, -2.0 * n * vel.x, -n * n * x.z);
            assert!((acc - want).norm() < 1e-9, "t {t}: {acc:?} vs {want:?}");
        }
        assert!(((p(1e-3) - v0 * 1e-3).norm()) < 1e-9);
    }

    #[test]
    fn a_sequence_moves_smoothly_and_its_rates_integrate() {
        let sim = Simulator::new(Config::new(CaseSel::A));
        let sc = SequenceConfig { frames: 40, ..SequenceConfig::default() };
        let seq = sim.sequence(&sc, 3, 1);
        let a = sim.sequence_scenario(&sc, &seq, 10.0);
        let b = sim.sequence_scenario(&sc, &seq, 11.0);
        let f = sim.sequence_frame(&sc, 3, &seq, 10);
        let predicted = UnitQuaternion::from_scaled_axis(f.time.omega_c * 1.0) * a.q;
        // Exact up to the rate's own drift: in the camera (fixed in LVLH, turning at n) the rate
        // turns at n·|ω| ≈ 1e-3 · 1e-2 rad/s², 5e-6 rad over one second at most.
        let miss = predicted.angle_to(&b.q);
        assert!(miss < 1e-5, "the labelled rate carries q(10 s) onto q(11 s): {miss:e} rad");
        assert!(((a.c_c + f.time.velocity_c) - b.c_c).norm() < 1e-3);
        assert!(f.time.omega_c.norm().to_degrees() < 1.0, "a slow tumble");
        // The same frame again, byte for byte; and the target in front of the camera.
        let g = sim.sequence_frame(&sc, 3, &seq, 10);
        assert_eq!((f.frame.visible, f.frame.thermal), (g.frame.visible, g.frame.thermal));
        assert!(a.c_c.z > 2.0);
    }

    #[test]
    fn a_beam_steered_at_the_centroid_hits_and_one_steered_away_misses() {
        let sim = Simulator::new(Config::new(CaseSel::A));
        let sc = SequenceConfig { frames: 20, ..SequenceConfig::default() };
        let seq = sim.sequence(&sc, 5, 0);
        let s = sim.sequence_scenario(&sc, &seq, 4.0);
        let on = sim.sequence_lrf(&sc, 5, &seq, 4, &s.c_c);
        assert!(on.r_true.is_some_and(|r| (r - s.c_c.norm()).abs() < 1.0));
        let away = sim.sequence_lrf(&sc, 5, &seq, 4, &(s.c_c + Vector3::new(3.0, 0.0, 0.0)));
        assert_eq!(away.r_true, None);
        assert!(away.range_m.is_nan());
    }

    #[test]
    fn outages_take_their_share_of_the_time_and_return_nothing() {
        let sim = Simulator::new(Config::new(CaseSel::A));
        let sc = SequenceConfig::default();
        let (mut out, mut total) = (0.0, 0.0);
        for i in 0..40 {
            let seq = sim.sequence(&sc, 9, i);
            out += seq.dropouts.iter().map(|(a, b)| b.min(600.0) - a).sum::<f64>();
            total += 600.0;
        }
        let share = out / total;
        assert!((0.10..0.20).contains(&share), "outage share {share:.3} vs {}", sc.dropout_fraction);
        // A frame inside an outage, the beam steered onto the centroid: on target, no return.
        let (seq, t) = (0..40)
            .map(|i| sim.sequence(&sc, 9, i))
            .find_map(|s| s.dropouts.iter().map(|d| d.0.ceil()).find(|&t| s.dropout_at(t) && t < 600.0).map(|t| (s, t)))
            .unwrap();
        let s = sim.sequence_scenario(&sc, &seq, t);
        let l = sim.sequence_lrf(&sc, 9, &seq, t as u64, &s.c_c);
        assert!(l.r_true.is_some() && l.range_m.is_nan(), "on target, no return");
    }
}
