//! Temporal tracking: a fixed-size multiplicative EKF over the pipeline's per-frame pose estimates
//! and the LRF range, so that the relative state survives null returns, eclipse and rejected frames
//! (the equations are in `docs/tracking.md`).
//!
//! - **State** (nominal): the target attitude `q` (body → camera), its angular rate `ω` relative to
//!   the camera (camera frame), the body origin `t` and its velocity `v` (camera frame). The error
//!   state is `[δθ, δω, δt, δv]` (12), the attitude error a rotation vector on the left
//!   (`q = exp(δθ) ⊗ q̂`), so the covariance is one 12×12 matrix.
//! - **Motion**: constant angular rate and constant velocity, each driven by white acceleration of a
//!   stated spectral density ([`TrackConfig::angular_accel_psd`], [`TrackConfig::accel_psd`]).
//! - **Measurements**: the pipeline's pose (attitude and body origin, with a per-frame covariance
//!   from calibrated constants: the lateral error grows with the distance, the depth error depends
//!   on whether the crop was sized by the range) and the LRF range directly (`|c| − offset`, `c` the
//!   centroid). Each is gated by its normalised innovation (Mahalanobis) against a chi-square bound.
//! - **Symmetry**: Tango's body is nearly symmetric under four turns about its z axis; the pose
//!   measurement is first replaced by its symmetric variant nearest the prediction (so a wrong
//!   tie-break never drags the attitude), and the tie-break logits accumulate as evidence over the
//!   four hypotheses; when another hypothesis leads by [`TrackConfig::symmetry_switch_nats`], the
//!   state turns to it.
//! - **Health**: a gap longer than [`TrackConfig::max_gap_s`], a position uncertainty above
//!   [`TrackConfig::max_position_sigma_m`], [`TrackConfig::max_rejections`] pose measurements gated
//!   in a row, or a non-finite state discard the state ([`Health::Lost`]); the next pose
//!   measurement starts it again.
//!
//! Fixed size, no allocation, no panic: every step is closed-form (no loop depends on the input),
//! a bad timestamp is an [`Error`] that changes nothing, and a non-finite measurement is set aside
//! and reported ([`Verdict::Invalid`]).
//!
//! ```
//! use nalgebra::{UnitQuaternion, Vector3};
//! use tmf_nostd::track::{Health, PoseMeasurement, TrackConfig, TrackInput, Tracker};
//! let mut tracker = Tracker::new(TrackConfig::DEFAULT)?;
//! let pose = PoseMeasurement::untied(UnitQuaternion::identity(), Vector3::new(0.1, 0.0, 9.0), true);
//! let first = tracker.step(&TrackInput { timestamp_us: 0, pose: Some(pose), range_m: Some(8.98) })?;
//! assert_eq!(first.health, Health::Tracking);
//! // A frame without an estimate or a range coasts on the motion model.
//! let coast = tracker.step(&TrackInput { timestamp_us: 1_000_000, pose: None, range_m: None })?;
//! assert_eq!(coast.health, Health::Coasting);
//! // Time must move forward; a repeated timestamp changes nothing.
//! assert!(tracker.step(&TrackInput { timestamp_us: 1_000_000, pose: None, range_m: None }).is_err());
//! # Ok::<(), tmf_nostd::Error>(())
//! ```

use crate::error::Error;
use crate::pipeline::PipelineEstimate;
use crate::pipeline_geometry::{shortest_arc_from_z, CENTROID_BODY_M, LRF_CENTROID_OFFSET_M};
use crate::pnp::BODY_Z_SYMMETRY;
use crate::views::log_softmax;
use nalgebra::{Cholesky, Matrix3, Quaternion, SMatrix, SVector, UnitQuaternion, Vector3};

/// Error-state dimension: `[δθ, δω, δt, δv]`.
pub const STATE_DIM: usize = 12;
/// The error-state covariance.
pub type Covariance = SMatrix<f32, STATE_DIM, STATE_DIM>;

const THETA: usize = 0;
const OMEGA: usize = 3;
const POS: usize = 6;
const VEL: usize = 9;
const SYMMETRIES: usize = 4;

/// Poses and ranges farther than this (m) are not measurements of the target (the envelope is
/// 3–20 m); they are set aside, which also keeps every covariance term finite in f32.
pub const MAX_DISTANCE_M: f32 = 1000.0;

/// The filter's constants: motion model, measurement noise, gates, health limits.
///
/// [`TrackConfig::DEFAULT`] holds values calibrated on the shipped fusion pipeline (see
/// `docs/tracking.md` for the command that measures them).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TrackConfig {
    /// Spectral density of the white angular acceleration, rad²/s³.
    pub angular_accel_psd: f32,
    /// Spectral density of the white linear acceleration, m²/s³.
    pub accel_psd: f32,
    /// Attitude measurement σ per axis (rad), modulo the symmetry.
    pub attitude_sigma_rad: f32,
    /// Lateral position σ of a pose measurement, per metre of distance.
    pub lateral_sigma_per_m: f32,
    /// Lateral position σ that no distance goes below (m): close in, the pipeline's lateral error
    /// stops shrinking with the distance.
    pub lateral_sigma_floor_m: f32,
    /// Depth σ of a pose measurement whose crop the LRF range sized (m).
    pub depth_sigma_ranged_m: f32,
    /// Depth σ of a pose measurement without a range, per metre of distance.
    pub depth_sigma_null_per_m: f32,
    /// LRF range σ (m): the spread of the first surface hit about `|c| − offset`, and the noise.
    pub range_sigma_m: f32,
    /// The pipeline's errors stay correlated over about this many frames (the same view gives the
    /// same error): each pose and range updates the state as `1/N` of an independent measurement
    /// (its covariance times `N`), so that the filter's covariance stays honest (`N ≥ 1`). The
    /// gates test a single frame's spread (covariance times 1).
    pub correlation_frames: f32,
    /// A pose whose reprojection RMS exceeds this (crop pixels) has its attitude σ scaled by
    /// `rms / rms_reference_px` (measured: the attitude error grows with the RMS).
    pub rms_reference_px: f32,
    /// Gate on a pose measurement's normalised innovation (chi-square, 6 degrees of freedom).
    pub pose_gate: f32,
    /// Gate on a range's normalised innovation (chi-square, 1 degree of freedom).
    pub range_gate: f32,
    /// Weight of the tie-break's log-probabilities in the symmetry evidence.
    pub tie_break_weight: f32,
    /// Evidence lead (nats) at which the state turns to another symmetry hypothesis.
    pub symmetry_switch_nats: f32,
    /// Per-frame forgetting factor of the symmetry evidence (`0 < f ≤ 1`).
    pub symmetry_forget: f32,
    /// Angular-rate σ at initialisation (rad/s, per axis).
    pub init_rate_sigma_rad_s: f32,
    /// Velocity σ at initialisation (m/s, per axis).
    pub init_velocity_sigma_m_s: f32,
    /// A longer gap between timestamps (s) discards the state.
    pub max_gap_s: f32,
    /// A position σ (m, root of the trace) above this discards the state.
    pub max_position_sigma_m: f32,
    /// This many pose measurements gated in a row discard the state (the state, not the frames, is
    /// then the likelier culprit).
    pub max_rejections: u16,
}

impl TrackConfig {
    /// Calibrated defaults (`docs/tracking.md`).
    pub const DEFAULT: TrackConfig = TrackConfig {
        angular_accel_psd: 1e-5,
        accel_psd: 1e-6,
        attitude_sigma_rad: 0.27,
        lateral_sigma_per_m: 0.006,
        lateral_sigma_floor_m: 0.1,
        depth_sigma_ranged_m: 0.19,
        depth_sigma_null_per_m: 0.30,
        range_sigma_m: 0.16,
        correlation_frames: 30.0,
        rms_reference_px: 2.5,
        pose_gate: 22.46,
        range_gate: 10.83,
        tie_break_weight: 1.0,
        symmetry_switch_nats: 4.0,
        symmetry_forget: 0.98,
        init_rate_sigma_rad_s: 0.02,
        init_velocity_sigma_m_s: 0.1,
        max_gap_s: 120.0,
        max_position_sigma_m: 5.0,
        max_rejections: 8,
    };

    /// [`Error::TrackConfigOutOfRange`] unless every constant is finite and positive (and the
    /// forgetting factor at most 1).
    pub fn check(&self) -> Result<(), Error> {
        let positive = [
            self.angular_accel_psd,
            self.accel_psd,
            self.attitude_sigma_rad,
            self.lateral_sigma_per_m,
            self.lateral_sigma_floor_m,
            self.depth_sigma_ranged_m,
            self.depth_sigma_null_per_m,
            self.range_sigma_m,
            self.correlation_frames,
            self.rms_reference_px,
            self.pose_gate,
            self.range_gate,
            self.symmetry_switch_nats,
            self.symmetry_forget,
            self.init_rate_sigma_rad_s,
            self.init_velocity_sigma_m_s,
            self.max_gap_s,
            self.max_position_sigma_m,
        ];
        let ok = positive.iter().all(|v| v.is_finite() && *v > 0.0)
            && self.tie_break_weight.is_finite()
            && self.tie_break_weight >= 0.0
            && self.symmetry_forget <= 1.0
            && self.correlation_frames >= 1.0
            && self.max_rejections > 0;
        if ok {
            Ok(())
        } else {
            Err(Error::TrackConfigOutOfRange)
        }
    }
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// One frame's pose estimate, as the filter reads it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseMeasurement {
    /// Body → camera attitude.
    pub rotation: UnitQuaternion<f32>,
    /// Body origin in the camera frame (m).
    pub translation_m: Vector3<f32>,
    /// Tie-break logits over the four z-symmetries of the keypoint labelling (equal logits: no
    /// information).
    pub tie_break: [f32; SYMMETRIES],
    /// The symmetry `rotation` has already undone (the tie-break's choice, `0..4`).
    pub symmetry: u8,
    /// The crop was sized by an LRF range (the depth is then the range's, not the locator's).
    pub range_sized: bool,
    /// The pose solve's RMS reprojection error (crop pixels): the frame's own measure of how well
    /// its keypoints agree. Above [`TrackConfig::rms_reference_px`] it widens the frame's attitude
    /// σ in proportion; 0 (or not finite) means unknown and leaves it as calibrated.
    pub rms_px: f32,
}

impl PoseMeasurement {
    /// A measurement without tie-break information.
    pub fn untied(rotation: UnitQuaternion<f32>, translation_m: Vector3<f32>, range_sized: bool) -> Self {
        PoseMeasurement { rotation, translation_m, tie_break: [0.0; SYMMETRIES], symmetry: 0, range_sized, rms_px: 0.0 }
    }

    /// The pipeline's pose, or `None` when its pose solve failed (the flags say so).
    pub fn from_pipeline(est: &PipelineEstimate) -> Option<Self> {
        let p = &est.pose;
        p.flags.valid().then_some(PoseMeasurement {
            rotation: p.rotation,
            translation_m: p.translation_m,
            tie_break: p.raw.tie_break,
            symmetry: p.symmetry,
            range_sized: est.range_sized,
            rms_px: p.rms_px,
        })
    }

    /// Finite, a unit attitude (a caller may build one unchecked), and a body origin in front of
    /// the camera within [`MAX_DISTANCE_M`].
    fn usable(&self) -> bool {
        let finite = self.rotation.coords.iter().chain(self.translation_m.iter()).chain(self.tie_break.iter()).all(|v| v.is_finite());
        let d = self.translation_m.norm();
        finite && libm::fabsf(self.rotation.coords.norm() - 1.0) < 1e-3 && self.translation_m.z > 0.0 && d <= MAX_DISTANCE_M
    }
}

/// One filter step's input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackInput {
    /// Time of the frame (µs, strictly increasing).
    pub timestamp_us: u64,
    /// The frame's pose estimate, `None` when there is none (eclipse without TIR, a failed solve).
    pub pose: Option<PoseMeasurement>,
    /// The LRF range (m), `None` for a null return.
    pub range_m: Option<f32>,
}

/// What became of one measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Verdict {
    /// None was given.
    Absent,
    /// It was not usable and was set aside: not finite, a non-unit attitude, a body origin behind
    /// the camera, a range not positive, or farther than [`MAX_DISTANCE_M`].
    Invalid,
    /// It started the state.
    Initialised,
    /// Applied; its normalised innovation squared.
    Accepted(f32),
    /// Gated as an outlier; its normalised innovation squared.
    Gated(f32),
    /// There was no state to compare it with (a range before the first pose).
    Unused,
}

/// The filter's condition after a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Health {
    /// No state yet (no pose measurement since the start or the last loss).
    Empty,
    /// A measurement was applied this step.
    Tracking,
    /// No measurement was applied this step; the state was predicted only.
    Coasting,
    /// The state was discarded this step (gap, divergence, rejections, non-finite); the next pose
    /// measurement starts it again.
    Lost,
}

/// The tracked estimate after one step. Unless [`TrackEstimate::health`] is `Tracking` or
/// `Coasting`, the pose fields are the identity at the origin and the sigmas infinite.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackEstimate {
    /// The filter's condition.
    pub health: Health,
    /// Body → camera attitude, canonical `w ≥ 0`.
    pub rotation: UnitQuaternion<f32>,
    /// Body origin in the camera frame (m).
    pub translation_m: Vector3<f32>,
    /// Centroid in the camera frame (m).
    pub centroid_m: Vector3<f32>,
    /// Angular rate of the target relative to the camera, camera frame (rad/s).
    pub angular_rate_rad_s: Vector3<f32>,
    /// Velocity of the body origin in the camera frame (m/s).
    pub velocity_m_s: Vector3<f32>,
    /// Pointing correction Δq onto the centroid.
    pub pointing: UnitQuaternion<f32>,
    /// Attitude σ (rad): root of the mean of the attitude variances.
    pub attitude_sigma_rad: f32,
    /// Position σ (m): root of the trace of the position covariance.
    pub position_sigma_m: f32,
    /// What became of the pose measurement.
    pub pose: Verdict,
    /// What became of the range.
    pub range: Verdict,
    /// The state turned to another symmetry hypothesis this step.
    pub symmetry_switched: bool,
}

/// Words of [`TrackEstimate::words`].
pub const ESTIMATE_WORDS: usize = 28;

impl TrackEstimate {
    /// The estimate as the frozen-bits fixture stores it (`fixtures/track`): health, the pose
    /// verdict and its NIS bits, the range verdict and its NIS bits, the symmetry switch, then the
    /// f32 bits of rotation `w,x,y,z`, translation, centroid, rate, velocity, pointing, and the two
    /// sigmas. Verdict codes: 0 absent, 1 invalid, 2 initialised, 3 accepted, 4 gated, 5 unused;
    /// health: 0 empty, 1 tracking, 2 coasting, 3 lost. One definition for the host tests and the
    /// firmware.
    pub fn words(&self) -> [u32; ESTIMATE_WORDS] {
        let verdict = |v: Verdict| match v {
            Verdict::Absent => (0, 0),
            Verdict::Invalid => (1, 0),
            Verdict::Initialised => (2, 0),
            Verdict::Accepted(n) => (3, n.to_bits()),
            Verdict::Gated(n) => (4, n.to_bits()),
            Verdict::Unused => (5, 0),
        };
        let health = match self.health {
            Health::Empty => 0,
            Health::Tracking => 1,
            Health::Coasting => 2,
            Health::Lost => 3,
        };
        let ((pv, pn), (rv, rn)) = (verdict(self.pose), verdict(self.range));
        let (q, p, t, c, w, v) = (&self.rotation, &self.pointing, &self.translation_m, &self.centroid_m, &self.angular_rate_rad_s, &self.velocity_m_s);
        let f = [q.w, q.i, q.j, q.k, t.x, t.y, t.z, c.x, c.y, c.z, w.x, w.y, w.z, v.x, v.y, v.z, p.w, p.i, p.j, p.k, self.attitude_sigma_rad, self.position_sigma_m];
        let head = [health, pv, pn, rv, rn, u32::from(self.symmetry_switched)];
        let mut out = [0u32; ESTIMATE_WORDS];
        for (o, x) in out.iter_mut().zip(head.into_iter().chain(f.iter().map(|x| x.to_bits()))) {
            *o = x;
        }
        out
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Nominal {
    q: UnitQuaternion<f32>,
    omega: Vector3<f32>,
    t: Vector3<f32>,
    v: Vector3<f32>,
}

/// The filter: its constants and its whole mutable state ([`Tracker::BYTES`] bytes, no allocation).
#[derive(Clone, Debug, PartialEq)]
pub struct Tracker {
    config: TrackConfig,
    state: Option<Nominal>,
    /// `[12×12]` error-state covariance over `[δθ, δω, δt, δv]`.
    p: Covariance,
    last_us: Option<u64>,
    /// Log-evidence of "the truth is `q̂ ⊗ S_m`" relative to `m = 0`.
    evidence: [f32; SYMMETRIES],
    rejections: u16,
}

impl Tracker {
    /// Size in bytes.
    pub const BYTES: usize = core::mem::size_of::<Tracker>();

    /// An empty filter ([`Error::TrackConfigOutOfRange`] for a bad configuration).
    pub fn new(config: TrackConfig) -> Result<Self, Error> {
        config.check()?;
        Ok(Tracker { config, state: None, p: Covariance::zeros(), last_us: None, evidence: [0.0; SYMMETRIES], rejections: 0 })
    }

    /// Discard the state (the timestamp clock is kept: time must still move forward).
    pub fn reset(&mut self) {
        self.state = None;
        self.p = Covariance::zeros();
        self.evidence = [0.0; SYMMETRIES];
        self.rejections = 0;
    }

    /// The constants.
    pub fn config(&self) -> &TrackConfig {
        &self.config
    }

    /// The error-state covariance (zero while there is no state).
    pub fn covariance(&self) -> &Covariance {
        &self.p
    }

    /// The centroid the state predicts at `timestamp_us` (for steering the beam of the next frame),
    /// without changing the state; `None` without a state or for a time before the last step.
    pub fn predicted_centroid(&self, timestamp_us: u64) -> Option<Vector3<f32>> {
        let s = self.state?;
        let dt = seconds(timestamp_us.checked_sub(self.last_us?)?);
        let q = exp_map(&(s.omega * dt)) * s.q;
        Some(s.t + s.v * dt + q * Vector3::from(CENTROID_BODY_M))
    }

    /// One frame: predict to `input.timestamp_us`, apply the pose and the range, check health.
    ///
    /// [`Error::TimeNotIncreasing`] (nothing changes) unless the timestamp is after the last one.
    pub fn step(&mut self, input: &TrackInput) -> Result<TrackEstimate, Error> {
        let dt = match self.last_us {
            Some(last) if input.timestamp_us <= last => return Err(Error::TimeNotIncreasing),
            Some(last) => Some(seconds(input.timestamp_us - last)),
            None => None,
        };
        self.last_us = Some(input.timestamp_us);
        let mut lost = false;
        if let (Some(dt), Some(_)) = (dt, self.state) {
            if dt > self.config.max_gap_s {
                self.reset();
                lost = true;
            } else {
                self.predict(dt);
            }
        }
        let mut switched = false;
        let pose = match input.pose {
            None => Verdict::Absent,
            Some(m) if !m.usable() => Verdict::Invalid,
            Some(m) => match self.state {
                None => {
                    self.initialise(&m);
                    Verdict::Initialised
                }
                Some(_) => {
                    let (verdict, sw) = self.update_pose(&m);
                    switched = sw;
                    verdict
                }
            },
        };
        let range = match input.range_m {
            None => Verdict::Absent,
            Some(r) if !(r.is_finite() && r > 0.0 && r <= MAX_DISTANCE_M) => Verdict::Invalid,
            Some(r) => match self.state {
                None => Verdict::Unused,
                Some(_) => self.update_range(r),
            },
        };
        if self.state.is_some() && self.diverged() {
            self.reset();
            lost = true;
        }
        let applied = matches!(pose, Verdict::Accepted(_) | Verdict::Initialised) || matches!(range, Verdict::Accepted(_));
        let health = match (lost, self.state.is_some(), applied) {
            (true, _, _) => Health::Lost,
            (false, false, _) => Health::Empty,
            (false, true, true) => Health::Tracking,
            (false, true, false) => Health::Coasting,
        };
        Ok(self.estimate(health, pose, range, switched))
    }

    fn estimate(&self, health: Health, pose: Verdict, range: Verdict, symmetry_switched: bool) -> TrackEstimate {
        match (self.state, health) {
            (Some(s), Health::Tracking | Health::Coasting) => {
                let centroid = s.t + s.q * Vector3::from(CENTROID_BODY_M);
                let pp = self.p.fixed_view::<3, 3>(POS, POS);
                let pa = self.p.fixed_view::<3, 3>(THETA, THETA);
                TrackEstimate {
                    health,
                    rotation: canonical(s.q),
                    translation_m: s.t,
                    centroid_m: centroid,
                    angular_rate_rad_s: s.omega,
                    velocity_m_s: s.v,
                    pointing: shortest_arc_from_z(&centroid),
                    attitude_sigma_rad: libm::sqrtf(pa.trace() / 3.0),
                    position_sigma_m: libm::sqrtf(pp.trace()),
                    pose,
                    range,
                    symmetry_switched,
                }
            }
            _ => TrackEstimate {
                health,
                rotation: UnitQuaternion::identity(),
                translation_m: Vector3::zeros(),
                centroid_m: Vector3::zeros(),
                angular_rate_rad_s: Vector3::zeros(),
                velocity_m_s: Vector3::zeros(),
                pointing: UnitQuaternion::identity(),
                attitude_sigma_rad: f32::INFINITY,
                position_sigma_m: f32::INFINITY,
                pose,
                range,
                symmetry_switched,
            },
        }
    }

    fn initialise(&mut self, m: &PoseMeasurement) {
        let c = &self.config;
        let r = self.pose_noise(m);
        let mut p = Covariance::zeros();
        p.fixed_view_mut::<3, 3>(THETA, THETA).copy_from(&r.fixed_view::<3, 3>(0, 0));
        p.fixed_view_mut::<3, 3>(OMEGA, OMEGA).copy_from(&(Matrix3::identity() * (c.init_rate_sigma_rad_s * c.init_rate_sigma_rad_s)));
        p.fixed_view_mut::<3, 3>(POS, POS).copy_from(&r.fixed_view::<3, 3>(3, 3));
        p.fixed_view_mut::<3, 3>(VEL, VEL).copy_from(&(Matrix3::identity() * (c.init_velocity_sigma_m_s * c.init_velocity_sigma_m_s)));
        self.p = p;
        self.state = Some(Nominal { q: m.rotation, omega: Vector3::zeros(), t: m.translation_m, v: Vector3::zeros() });
        self.evidence = [0.0; SYMMETRIES];
        self.rejections = 0;
        self.add_evidence(m, 0);
    }

    /// Constant rate and velocity over `dt`; the covariance through the linearised transition plus
    /// the white-acceleration noise.
    fn predict(&mut self, dt: f32) {
        let Some(s) = self.state.as_mut() else { return };
        let turn = exp_map(&(s.omega * dt));
        s.q = turn * s.q;
        s.t += s.v * dt;
        let mut f = Covariance::identity();
        f.fixed_view_mut::<3, 3>(THETA, THETA).copy_from(turn.to_rotation_matrix().matrix());
        f.fixed_view_mut::<3, 3>(THETA, OMEGA).copy_from(&(Matrix3::identity() * dt));
        f.fixed_view_mut::<3, 3>(POS, VEL).copy_from(&(Matrix3::identity() * dt));
        let mut q = Covariance::zeros();
        for (base, psd) in [(THETA, self.config.angular_accel_psd), (POS, self.config.accel_psd)] {
            let (a, b, c) = (psd * dt * dt * dt / 3.0, psd * dt * dt / 2.0, psd * dt);
            q.fixed_view_mut::<3, 3>(base, base).copy_from(&(Matrix3::identity() * a));
            q.fixed_view_mut::<3, 3>(base, base + 3).copy_from(&(Matrix3::identity() * b));
            q.fixed_view_mut::<3, 3>(base + 3, base).copy_from(&(Matrix3::identity() * b));
            q.fixed_view_mut::<3, 3>(base + 3, base + 3).copy_from(&(Matrix3::identity() * c));
        }
        self.p = symmetric(&(f * self.p * f.transpose() + q));
    }

    /// The pose measurement's covariance `[δθ, δt]` (6×6): isotropic attitude; lateral σ growing
    /// with the distance, depth σ along the line of sight.
    fn pose_noise(&self, m: &PoseMeasurement) -> SMatrix<f32, 6, 6> {
        let c = &self.config;
        let d = m.translation_m.norm();
        let u = m.translation_m / d;
        let lat = libm::hypotf(c.lateral_sigma_per_m * d, c.lateral_sigma_floor_m);
        let dep = if m.range_sized { c.depth_sigma_ranged_m } else { c.depth_sigma_null_per_m * d };
        let rt = Matrix3::identity() * (lat * lat) + u * u.transpose() * (dep * dep - lat * lat);
        // The keypoints' disagreement widens the attitude's σ (the position is anchored by the
        // range and the crop; widening it too cost more than it gained, docs/tracking.md).
        let scale = if m.rms_px.is_finite() { (m.rms_px / c.rms_reference_px).max(1.0) } else { 1.0 };
        let sigma_att = c.attitude_sigma_rad * scale;
        let mut r = SMatrix::<f32, 6, 6>::zeros();
        r.fixed_view_mut::<3, 3>(0, 0).copy_from(&(Matrix3::identity() * (sigma_att * sigma_att)));
        r.fixed_view_mut::<3, 3>(3, 3).copy_from(&rt);
        r
    }

    fn update_pose(&mut self, m: &PoseMeasurement) -> (Verdict, bool) {
        let Some(s) = self.state else { return (Verdict::Unused, false) };
        // The symmetric variant of the measured attitude nearest the prediction.
        let mut best = (0usize, -1.0f32);
        for (j, sj) in BODY_Z_SYMMETRY.iter().enumerate() {
            let cand = m.rotation * quat(sj);
            let dot = libm::fabsf(cand.coords.dot(&s.q.coords));
            if dot > best.1 {
                best = (j, dot);
            }
        }
        let nearest = m.rotation * quat(BODY_Z_SYMMETRY.get(best.0).unwrap_or(&[1.0, 0.0, 0.0, 0.0]));
        let y_theta = log_map(&(nearest * s.q.inverse()));
        let y_t = m.translation_m - s.t;
        let y = SVector::<f32, 6>::new(y_theta.x, y_theta.y, y_theta.z, y_t.x, y_t.y, y_t.z);
        let mut h = SMatrix::<f32, 6, STATE_DIM>::zeros();
        h.fixed_view_mut::<3, 3>(0, THETA).copy_from(&Matrix3::identity());
        h.fixed_view_mut::<3, 3>(3, POS).copy_from(&Matrix3::identity());
        let r = self.pose_noise(m);
        let verdict = self.update(&h, &r, &y, self.config.pose_gate);
        let mut switched = false;
        match verdict {
            Verdict::Accepted(_) => {
                self.rejections = 0;
                self.add_evidence(m, best.0);
                switched = self.maybe_switch();
            }
            _ => self.rejections = self.rejections.saturating_add(1),
        }
        (verdict, switched)
    }

    fn update_range(&mut self, range: f32) -> Verdict {
        let Some(s) = self.state else { return Verdict::Unused };
        let rc = s.q * Vector3::from(CENTROID_BODY_M);
        let c = s.t + rc;
        let d = c.norm();
        if d.is_nan() || d <= 0.0 {
            return Verdict::Unused;
        }
        let u = c / d;
        // d|c|/dδθ = uᵀ d(R c_B)/dδθ = −uᵀ [R c_B]×  (= (R c_B × u)ᵀ); d|c|/dδt = uᵀ.
        let dth = rc.cross(&u);
        let mut h = SMatrix::<f32, 1, STATE_DIM>::zeros();
        h.fixed_view_mut::<1, 3>(0, THETA).copy_from(&dth.transpose());
        h.fixed_view_mut::<1, 3>(0, POS).copy_from(&u.transpose());
        let sigma = self.config.range_sigma_m;
        let r = SMatrix::<f32, 1, 1>::new(sigma * sigma);
        let y = SVector::<f32, 1>::new(range - (d - LRF_CENTROID_OFFSET_M));
        self.update(&h, &r, &y, self.config.range_gate)
    }

    /// The EKF update (Joseph form) of innovation `y` with Jacobian `h` and one frame's noise `r`,
    /// unless its normalised innovation squared exceeds `gate`; the update weighs the frame as
    /// `1 / correlation_frames` of an independent one.
    fn update<const M: usize>(&mut self, h: &SMatrix<f32, M, STATE_DIM>, r: &SMatrix<f32, M, M>, y: &SVector<f32, M>, gate: f32) -> Verdict {
        let pht = self.p * h.transpose();
        let Some(single) = Cholesky::new(symmetric(&(h * pht + r))) else { return Verdict::Gated(f32::INFINITY) };
        let nis = y.dot(&single.solve(y));
        if nis.is_nan() || nis > gate {
            return Verdict::Gated(nis);
        }
        let r = r * self.config.correlation_frames;
        let Some(chol) = Cholesky::new(symmetric(&(h * pht + r))) else { return Verdict::Gated(f32::INFINITY) };
        // K = P Hᵀ S⁻¹ = (S⁻¹ H P)ᵀ.
        let k = chol.solve(&pht.transpose()).transpose();
        let dx: SVector<f32, STATE_DIM> = k * y;
        let ikh = Covariance::identity() - k * h;
        self.p = symmetric(&(ikh * self.p * ikh.transpose() + k * r * k.transpose()));
        if let Some(s) = self.state.as_mut() {
            s.q = exp_map(&dx.fixed_rows::<3>(THETA).into_owned()) * s.q;
            s.omega += dx.fixed_rows::<3>(OMEGA);
            s.t += dx.fixed_rows::<3>(POS);
            s.v += dx.fixed_rows::<3>(VEL);
        }
        Verdict::Accepted(nis)
    }

    /// Add the tie-break's log-probabilities as evidence: the measurement's keypoint labelling
    /// was `q_kp = q_m ⊗ S_k` (`k` its chosen symmetry); the variant nearest the state was
    /// `q_m ⊗ S_j0`, so the hypothesis "truth = q̂ ⊗ S_m" is the labelling `k − j0 − m`.
    fn add_evidence(&mut self, m: &PoseMeasurement, j0: usize) {
        let c = &self.config;
        let logp = log_softmax(&m.tie_break);
        let k = usize::from(m.symmetry) % SYMMETRIES;
        for (mi, e) in self.evidence.iter_mut().enumerate() {
            let idx = (k + 2 * SYMMETRIES - j0 - mi) % SYMMETRIES;
            *e = c.symmetry_forget * *e + c.tie_break_weight * logp.get(idx).copied().unwrap_or(0.0);
        }
        let base = self.evidence.first().copied().unwrap_or(0.0);
        for e in self.evidence.iter_mut() {
            *e = (*e - base).clamp(-100.0, 100.0);
        }
    }

    /// Turn the state to the best-supported symmetry hypothesis when it leads by the switch margin.
    /// `q ⊗ S_m` keeps the camera-frame angular rate, and the body origin lies on the symmetry
    /// axis, so only the attitude and the evidence's reference change.
    fn maybe_switch(&mut self) -> bool {
        let mut best = (0usize, 0.0f32);
        for (mi, e) in self.evidence.iter().enumerate() {
            if *e > best.1 {
                best = (mi, *e);
            }
        }
        let (m, lead) = best;
        if m == 0 || lead < self.config.symmetry_switch_nats {
            return false;
        }
        let Some(s) = self.state.as_mut() else { return false };
        s.q *= quat(BODY_Z_SYMMETRY.get(m).unwrap_or(&[1.0, 0.0, 0.0, 0.0]));
        let old = self.evidence;
        for (mi, e) in self.evidence.iter_mut().enumerate() {
            *e = old.get((m + mi) % SYMMETRIES).copied().unwrap_or(0.0) - lead;
        }
        true
    }

    fn diverged(&self) -> bool {
        let Some(s) = self.state else { return false };
        let finite = s.q.coords.iter().chain(s.omega.iter()).chain(s.t.iter()).chain(s.v.iter()).chain(self.p.iter()).all(|v| v.is_finite());
        let pos_sigma = libm::sqrtf(self.p.fixed_view::<3, 3>(POS, POS).trace());
        !finite || pos_sigma.is_nan() || pos_sigma > self.config.max_position_sigma_m || self.rejections >= self.config.max_rejections
    }
}

fn seconds(us: u64) -> f32 {
    // Whole seconds and the remainder separately keep the µs of long gaps.
    (us / 1_000_000) as f32 + (us % 1_000_000) as f32 * 1e-6
}

fn quat(q: &[f32; 4]) -> UnitQuaternion<f32> {
    let [w, x, y, z] = *q;
    UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z))
}

fn canonical(q: UnitQuaternion<f32>) -> UnitQuaternion<f32> {
    if q.w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        q
    }
}

/// The rotation by the rotation vector `v` (its angle `|v|`, about `v / |v|`).
pub fn exp_map(v: &Vector3<f32>) -> UnitQuaternion<f32> {
    let angle = v.norm();
    if angle < 1e-6 {
        return UnitQuaternion::new_normalize(Quaternion::new(1.0, 0.5 * v.x, 0.5 * v.y, 0.5 * v.z));
    }
    let s = libm::sinf(0.5 * angle) / angle;
    UnitQuaternion::new_normalize(Quaternion::new(libm::cosf(0.5 * angle), s * v.x, s * v.y, s * v.z))
}

/// The rotation vector of `q` (the inverse of [`exp_map`], angle in `[0, π]`).
pub fn log_map(q: &UnitQuaternion<f32>) -> Vector3<f32> {
    let q = canonical(*q);
    let v = q.imag();
    let n = v.norm();
    if n < 1e-7 {
        return v * 2.0;
    }
    v * (2.0 * libm::atan2f(n, q.w) / n)
}


fn symmetric<const N: usize>(m: &SMatrix<f32, N, N>) -> SMatrix<f32, N, N> {
    (m + m.transpose()) * 0.5
}

#[cfg(test)]
#[allow(clippy::indexing_slicing, clippy::unwrap_used)] // a test may panic: that is how it fails
mod tests {
    use super::*;

    #[test]
    fn exp_and_log_are_inverse() {
        for v in [Vector3::new(0.3f32, -0.2, 0.1), Vector3::new(1e-8, 0.0, 0.0), Vector3::new(0.0, 3.0, 0.0)] {
            assert!((log_map(&exp_map(&v)) - v).norm() < 1e-5, "{v:?}");
        }
    }

    #[test]
    fn a_bad_config_is_refused() {
        let mut c = TrackConfig::DEFAULT;
        c.attitude_sigma_rad = f32::NAN;
        assert_eq!(Tracker::new(c).err(), Some(Error::TrackConfigOutOfRange));
        c = TrackConfig::DEFAULT;
        c.symmetry_forget = 1.5;
        assert_eq!(Tracker::new(c).err(), Some(Error::TrackConfigOutOfRange));
    }

    #[test]
    fn a_range_before_any_pose_is_unused() -> Result<(), Error> {
        let mut t = Tracker::new(TrackConfig::DEFAULT)?;
        let e = t.step(&TrackInput { timestamp_us: 5, pose: None, range_m: Some(7.0) })?;
        assert_eq!((e.health, e.range), (Health::Empty, Verdict::Unused));
        Ok(())
    }
}
