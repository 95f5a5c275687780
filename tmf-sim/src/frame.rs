//! Scenario sampling (case, orbit time, pose, exposure), the LRF model, and per-frame labels.

use crate::camera::{Camera, IMG, NPIX};
use crate::geometry::Tango;
use crate::render::{
    normal, tir_sensor, uniform, visible_sensor, Radiance, Scene, TirSensor, VisibleSensor,
};
use crate::thermal::{
    environment, random_rotation, Environment, OrbitParams, PlanckLut, ThermalHistories,
};
use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::f64::consts::{PI, TAU};

/// Lighting case of a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Case {
    /// Sunlit, nominal exposure.
    A,
    /// Eclipse.
    B,
    /// Saturated (glint / over-exposure).
    C,
    /// Illumination cycle 0°–180°.
    Cycle,
}

impl Case {
    /// Label code: 0 = A, 1 = B, 2 = C, 3 = cycle.
    pub fn code(self) -> u8 {
        match self {
            Case::A => 0,
            Case::B => 1,
            Case::C => 2,
            Case::Cycle => 3,
        }
    }
}

/// Which cases a dataset draws from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
pub enum CaseSel {
    /// Only case A.
    #[value(name = "A", alias = "a")]
    A,
    /// Only case B.
    #[value(name = "B", alias = "b")]
    B,
    /// Only case C.
    #[value(name = "C", alias = "c")]
    C,
    /// Only the illumination cycle.
    #[value(name = "cycle")]
    #[serde(rename = "cycle")]
    Cycle,
    /// Per-frame draw with [`Config::mix`] probabilities.
    #[value(name = "mixed")]
    #[serde(rename = "mixed")]
    Mixed,
}

/// Every generator parameter (all recorded in the manifest).
#[derive(Clone, Debug, Serialize)]
pub struct Config {
    /// Case selection.
    pub case: CaseSel,
    /// Mixed-case probabilities for A, B, C, cycle.
    pub mix: [f64; 4],
    /// Distance camera → target centroid (m), uniform.
    pub range_m: (f64, f64),
    /// Centroid off-axis angle as a multiple of the target's apparent radius atan(r_app / d), uniform.
    pub offset_mult: (f64, f64),
    /// Apparent target radius used to scale the offset (m).
    pub r_app_m: f64,
    /// Cap on the centroid off-axis angle (deg) so the target stays mostly inside the 30° FOV.
    pub max_offset_deg: f64,
    /// LRF beam pointing jitter, per axis (deg, 1σ).
    pub lrf_jitter_deg: f64,
    /// LRF range noise σ = a + b·r (m, fraction).
    pub lrf_sigma: (f64, f64),
    /// Probability that a return is a short outlier (multipath / debris).
    pub outlier_prob: f64,
    /// Outlier range as a fraction of the true range, uniform.
    pub outlier_frac: (f64, f64),
    /// Orbit angles for case A (deg from the sub-solar point), uniform.
    pub sunlit_u_deg: (f64, f64),
    /// Orbit angles for case C (deg), uniform: |u| < 90° so Earth albedo lights every face that is not
    /// sunlit, which lets the over-exposure saturate shadowed faces too.
    pub saturated_u_deg: (f64, f64),
    /// Orbit angles for case B (deg), uniform; the umbra spans 180° ± 67.4°.
    pub eclipse_u_deg: (f64, f64),
    /// A, cycle and non-glint C: the sun lies in the camera's rear cone, sun_c.z ≤ this (phase angle ≲ 60°).
    pub sun_behind_max_z: f64,
    /// Cycle frames: use this angle (deg) instead of drawing it uniformly in [0°, 180°] (sweeps for Fig. 3).
    pub cycle_fixed_deg: Option<f64>,
    /// Case C: fraction of frames with a constructed solar-array glint.
    pub glint_prob: f64,
    /// Case C: over-exposure puts this quantile of the target radiance at full well, uniform.
    pub c_quantile: (f64, f64),
    /// Visible sensor.
    pub visible: VisibleSensor,
    /// Thermal sensor.
    pub tir: TirSensor,
    /// Orbit, environment and thermal integration.
    pub orbit: OrbitParams,
}

impl Config {
    /// Defaults for a case selection.
    pub fn new(case: CaseSel) -> Self {
        let orbit = OrbitParams::default();
        Config {
            case,
            mix: [0.30, 0.20, 0.20, 0.30],
            range_m: (3.0, 20.0),
            offset_mult: (0.0, 1.25),
            r_app_m: 0.45,
            max_offset_deg: 11.0,
            lrf_jitter_deg: 0.03,
            lrf_sigma: (0.02, 0.001),
            outlier_prob: 0.02,
            outlier_frac: (0.3, 0.95),
            sunlit_u_deg: (-90.0, 90.0),
            saturated_u_deg: (-80.0, 80.0),
            eclipse_u_deg: (125.0, 235.0),
            sun_behind_max_z: -0.5,
            cycle_fixed_deg: None,
            glint_prob: 0.5,
            c_quantile: (0.3, 0.6),
            visible: VisibleSensor::new(orbit.solar),
            tir: TirSensor::default(),
            orbit,
        }
    }
}

/// Per-frame labels (the shard's label tensors).
#[derive(Clone, Debug)]
pub struct Labels {
    /// Global frame index.
    pub frame_index: i64,
    /// Lighting case.
    pub case: Case,
    /// Orbit angle from the sub-solar point folded into [0°, 180°] (the illumination-cycle angle; filled for
    /// every case: it is the physical quantity the cycle sweeps).
    pub cycle_deg: f32,
    /// Measured LRF range (NaN on a null return).
    pub range_m: f32,
    /// LRF returned a range.
    pub range_valid: bool,
    /// True distance along the jittered beam (NaN on a miss).
    pub range_true_m: f32,
    /// Return is an injected outlier.
    pub outlier: bool,
    /// Body origin in the camera frame (m).
    pub t: [f32; 3],
    /// Rotation body→camera, [w, x, y, z], w ≥ 0.
    pub q: [f32; 4],
    /// Pointing correction: shortest arc taking +z onto c_C/|c_C|, [w, x, y, z].
    pub dq: [f32; 4],
    /// Geometric centroid in the camera frame (m).
    pub centroid_c: [f32; 3],
    /// Unit sun direction in the camera frame.
    pub sun_dir_c: [f32; 3],
    /// Fraction of target pixels saturated in the visible image.
    pub sat_frac: f32,
}

/// One generated frame.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Visible image, row-major 128×128 u8 (512×512 from [`Simulator::sensor_frame`]).
    pub visible: Vec<u8>,
    /// TIR image, row-major 128×128 14-bit counts (512×512 from [`Simulator::sensor_frame`]).
    pub thermal: Vec<u16>,
    /// Labels.
    pub labels: Labels,
    /// Exact pose (f64): rotation body→camera and translation.
    pub pose: (UnitQuaternion<f64>, Vector3<f64>),
    /// Pixels that see the target (not stored in shards; for tests and evaluation).
    pub mask: Vec<bool>,
    /// Fraction of the image showing the Earth.
    pub earth_frac: f64,
    /// Visible exposure used (e⁻ per radiance unit).
    pub exposure: f64,
    /// Jittered LRF beam direction (camera frame, unit).
    pub beam_c: Vector3<f64>,
}

/// Sensor frame side (pixels) of the locate → crop → estimate pipeline; the shards' 128×128 frames are
/// this frame binned 4×4 (same field of view).
pub const SENSOR_PX: f64 = 512.0;

/// A crop window rendered directly instead of a full frame (the training pilot's data): the window is
/// sized `f · extent_m / |c_C|` sensor pixels around the projected centroid, with uniform jitter.
///
/// The pixels are ray-cast at the crop's own sampling, so they are *not* the bytes of a 512×512 render
/// cropped and resampled (no box filter, sensor noise per crop pixel); pixels outside the sensor frame
/// are filled with 0 in both images.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct CropJitter {
    /// Object-space side of the window (m).
    pub extent_m: f64,
    /// Centre jitter per axis, as a fraction of the side (uniform in ±this).
    pub centre_frac: f64,
    /// Side jitter, as a fraction (uniform in ±this).
    pub scale_frac: f64,
}

/// A square window of the 512×512 sensor frame (pixels; pixel `i` spans `[i, i+1)`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropWindow {
    /// Centre column.
    pub u: f64,
    /// Centre row.
    pub v: f64,
    /// Side.
    pub side: f64,
}

impl CropWindow {
    /// The pinhole camera whose [`IMG`]×[`IMG`] pixels sample this window of the sensor frame.
    pub fn camera(&self, sensor: &Camera) -> Camera {
        let k = IMG as f64 / self.side;
        let f = sensor.f * SENSOR_PX / IMG as f64;
        Camera {
            f: f * k,
            cx: IMG as f64 / 2.0 - (self.u - SENSOR_PX / 2.0) * k,
            cy: IMG as f64 / 2.0 - (self.v - SENSOR_PX / 2.0) * k,
        }
    }

    /// Whether crop pixel (`col`, `row`) samples a point inside the sensor frame.
    pub fn inside_sensor(&self, col: usize, row: usize) -> bool {
        let s = self.side / IMG as f64;
        let x = self.u - self.side / 2.0 + (col as f64 + 0.5) * s;
        let y = self.v - self.side / 2.0 + (row as f64 + 0.5) * s;
        (0.0..SENSOR_PX).contains(&x) && (0.0..SENSOR_PX).contains(&y)
    }
}

/// One frame's drawn scenario: everything the renderer, the LRF and the labels need (a single
/// frame's draw, or one instant of a sequence: `crate::sequence`).
pub(crate) struct Scenario {
    pub(crate) case: Case,
    /// Tumble history index.
    pub(crate) hist: usize,
    /// Orbit angle from the sub-solar point (rad).
    pub(crate) u: f64,
    /// Time into the orbit (s).
    pub(crate) tau: f64,
    /// Centroid in the camera frame (m).
    pub(crate) c_c: Vector3<f64>,
    pub(crate) q: UnitQuaternion<f64>,
    pub(crate) t: Vector3<f64>,
    /// Inertial → body rotation of the tumble at `tau`.
    pub(crate) r_ib: UnitQuaternion<f64>,
    pub(crate) sun_b: Vector3<f64>,
    pub(crate) nadir_b: Vector3<f64>,
    pub(crate) env: Environment,
}

/// One LRF measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lrf {
    /// Beam direction (camera frame, unit).
    pub beam: Vector3<f64>,
    /// True distance along the beam, `None` on a miss.
    pub r_true: Option<f64>,
    /// Measured range (NaN on a miss).
    pub range_m: f32,
    /// The return is an injected short outlier.
    pub outlier: bool,
}

/// The generator: configuration plus everything precomputed once (geometry, thermal histories, tables).
///
/// Every field of `config` except `orbit` is read per frame, so the case, mix, envelope, LRF and sensor settings
/// (and `cycle_fixed_deg`) may be changed on a live simulator; changing `orbit` needs a new `Simulator`.
pub struct Simulator {
    /// Configuration.
    pub config: Config,
    /// Target model.
    pub tango: Tango,
    /// Camera.
    pub camera: Camera,
    /// Thermal histories.
    pub thermal: ThermalHistories,
    /// Planck band table.
    pub planck: PlanckLut,
}

/// Per-frame RNG: ChaCha8 keyed by SHA-256(domain ‖ seed ‖ index), so any frame can be made alone.
pub fn frame_rng(seed: u64, index: u64) -> ChaCha8Rng {
    domain_rng(b"tmf-sim/frame/v1", seed, index)
}

/// ChaCha8 keyed by SHA-256(domain ‖ seed ‖ index): one independent stream per purpose, so adding a
/// draw for one purpose (the crop window) leaves every other stream, and so every frame byte, unchanged.
pub(crate) fn domain_rng(domain: &[u8], seed: u64, index: u64) -> ChaCha8Rng {
    let mut h = Sha256::new();
    h.update(domain);
    h.update(seed.to_le_bytes());
    h.update(index.to_le_bytes());
    let d = h.finalize();
    let mut s = [0u8; 32];
    s.copy_from_slice(&d);
    ChaCha8Rng::from_seed(s)
}

fn canon(q: &UnitQuaternion<f64>) -> [f32; 4] {
    let c = q.quaternion().coords; // (x, y, z, w)
    let sgn = if c.w < 0.0 { -1.0 } else { 1.0 };
    [
        (sgn * c.w) as f32,
        (sgn * c.x) as f32,
        (sgn * c.y) as f32,
        (sgn * c.z) as f32,
    ]
}

fn v3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// Shortest-arc rotation in C taking +z onto the direction of `c` (the pointing correction Δq).
pub fn pointing_correction(c: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(&Vector3::z(), c).unwrap_or_else(UnitQuaternion::identity)
}

/// Rotation mapping body vectors (a1, a2) onto camera vectors (b1, b2): a1 → b1 exactly, a2 into the b1–b2 plane.
fn triad(
    a1: &Vector3<f64>,
    a2: &Vector3<f64>,
    b1: &Vector3<f64>,
    b2: &Vector3<f64>,
) -> Option<UnitQuaternion<f64>> {
    let basis = |x: &Vector3<f64>, y: &Vector3<f64>| {
        let e1 = x.normalize();
        let e2 = y - e1 * y.dot(&e1);
        (e2.norm() > 1e-6).then(|| {
            let e2 = e2.normalize();
            Matrix3::from_columns(&[e1, e2, e1.cross(&e2)])
        })
    };
    let (a, b) = (basis(a1, a2)?, basis(b1, b2)?);
    Some(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(b * a.transpose()),
    ))
}

/// Any unit vector perpendicular to `v`.
fn perp(v: &Vector3<f64>) -> Vector3<f64> {
    let p = if v.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    v.cross(&p).normalize()
}

/// Generate one frame in memory from `(config, seed, index)`. This builds a [`Simulator`] (≈ 0.6 s of
/// precompute) each call; to make many frames, build the `Simulator` once and call [`Simulator::frame`].
pub fn generate_frame(config: &Config, seed: u64, index: u64) -> Frame {
    Simulator::new(config.clone()).frame(seed, index)
}

/// A uniformly random unit vector perpendicular to `v`.
fn random_perp(v: &Vector3<f64>, rng: &mut ChaCha8Rng) -> Unit<Vector3<f64>> {
    let spin = UnitQuaternion::from_axis_angle(&Unit::new_normalize(*v), uniform(rng, 0.0, TAU));
    Unit::new_normalize(spin * perp(v))
}

impl Simulator {
    /// Precompute geometry, thermal histories and lookup tables (≈ 0.2 s).
    pub fn new(config: Config) -> Self {
        let tango = Tango::new();
        let thermal = ThermalHistories::new(&tango, config.orbit.clone());
        Simulator {
            config,
            tango,
            camera: Camera::default(),
            thermal,
            planck: PlanckLut::new(),
        }
    }

    /// Generate frame `index` of the dataset with `seed`, entirely in memory.
    pub fn frame(&self, seed: u64, index: u64) -> Frame {
        self.frame_in(seed, index, None).0
    }

    /// Frame `index` of the dataset with `seed` at the sensor's resolution: 512×512 images (and mask)
    /// of the same field of view, the locate → crop → estimate pipeline's input. The scenario (pose,
    /// lighting, temperatures) is that of [`Simulator::frame`]`(seed, index)`; the sensor noise is drawn
    /// per sensor pixel, so the images' noise and the LRF draws that follow them are the sensor frame's
    /// own. The optics blur and blooming act on sensor pixels.
    pub fn sensor_frame(&self, seed: u64, index: u64) -> Frame {
        let mut rng = frame_rng(seed, index);
        let sc = self.scenario(&mut rng);
        let k = SENSOR_PX / IMG as f64;
        let cam = Camera { f: self.camera.f * k, cx: self.camera.cx * k, cy: self.camera.cy * k };
        let (rad, exposure, visible, thermal) = self.images(&sc, &cam, SENSOR_PX as usize, None, &mut rng);
        let lrf = self.lrf(&(sc.q, sc.t), &mut rng);
        let labels = self.labels(index, &sc, &lrf, &rad.mask, &visible);
        Frame { visible, thermal, labels, pose: (sc.q, sc.t), mask: rad.mask, earth_frac: rad.earth_frac, exposure, beam_c: lrf.beam }
    }

    /// [`Simulator::frame`], or with `crop` the same scene rendered in a jittered crop window (the pose,
    /// lighting and LRF are those of the full frame; images, mask and saturation are the window's).
    ///
    /// The stages draw from the frame's RNG in a fixed order (scenario, exposure and sensor noise, LRF),
    /// so each frame's bytes depend only on `(config, seed, index)`.
    pub fn frame_in(
        &self,
        seed: u64,
        index: u64,
        crop: Option<&CropJitter>,
    ) -> (Frame, Option<CropWindow>) {
        let mut rng = frame_rng(seed, index);
        let sc = self.scenario(&mut rng);
        let window = crop.map(|j| self.crop_window(j, &sc.c_c, seed, index));
        let cam = window.map_or(self.camera, |w| w.camera(&self.camera));
        let (rad, k, visible, thermal) = self.images(&sc, &cam, IMG, window.as_ref(), &mut rng);
        let lrf = self.lrf(&(sc.q, sc.t), &mut rng);
        let labels = self.labels(index, &sc, &lrf, &rad.mask, &visible);
        let frame = Frame {
            visible,
            thermal,
            labels,
            pose: (sc.q, sc.t),
            mask: rad.mask,
            earth_frac: rad.earth_frac,
            exposure: k,
            beam_c: lrf.beam,
        };
        (frame, window)
    }

    /// The lighting case: the configured one, or a draw with the mixed-case probabilities.
    fn draw_case(&self, rng: &mut ChaCha8Rng) -> Case {
        let cfg = &self.config;
        match cfg.case {
            CaseSel::A => Case::A,
            CaseSel::B => Case::B,
            CaseSel::C => Case::C,
            CaseSel::Cycle => Case::Cycle,
            CaseSel::Mixed => {
                let x: f64 = rng.random::<f64>() * cfg.mix.iter().sum::<f64>();
                let mut acc = 0.0;
                let mut pick = Case::Cycle;
                for (p, c) in cfg.mix.iter().zip([Case::A, Case::B, Case::C, Case::Cycle]) {
                    acc += p;
                    if x < acc {
                        pick = c;
                        break;
                    }
                }
                pick
            }
        }
    }

    /// Sun direction (body frame) and environment at tumble history `hist`, orbit angle `u`.
    fn sun_body(&self, hist: usize, u: f64) -> (Vector3<f64>, Environment) {
        let period = self.config.orbit.period_s;
        let env = environment(u, self.thermal.vf.rho);
        let tau = (u / TAU * period).rem_euclid(period);
        (
            self.thermal
                .attitude(hist, tau)
                .inverse_transform_vector(&env.sun_i),
            env,
        )
    }

    /// Case, orbit time, target position and attitude (a solar-array glint in part of case C, the
    /// lighting-constrained uniform attitude otherwise, fully uniform in eclipse).
    fn scenario(&self, rng: &mut ChaCha8Rng) -> Scenario {
        let cfg = &self.config;
        let case = self.draw_case(rng);
        let mut hist = rng.random_range(0..self.thermal.len());
        let draw_u = |rng: &mut ChaCha8Rng, r: (f64, f64)| uniform(rng, r.0, r.1).to_radians();
        let mut u = match case {
            Case::A => draw_u(rng, cfg.sunlit_u_deg),
            Case::C => draw_u(rng, cfg.saturated_u_deg),
            Case::B => draw_u(rng, cfg.eclipse_u_deg),
            Case::Cycle => {
                let x = uniform(rng, 0.0, PI);
                cfg.cycle_fixed_deg.map_or(x, f64::to_radians)
            }
        };
        // Target position: distance and off-axis angle scaled by the apparent size (so the miss rate is
        // roughly range-independent), capped to keep the target mostly in view.
        let d = uniform(rng, cfg.range_m.0, cfg.range_m.1);
        let app = (cfg.r_app_m / d).atan();
        let beta = (uniform(rng, cfg.offset_mult.0, cfg.offset_mult.1) * app)
            .min(cfg.max_offset_deg.to_radians());
        let phi = uniform(rng, 0.0, TAU);
        let c_dir = Vector3::new(beta.sin() * phi.cos(), beta.sin() * phi.sin(), beta.cos());
        let c_c = c_dir * d;

        let glint = case == Case::C && rng.random::<f64>() < cfg.glint_prob;
        let mut q: Option<UnitQuaternion<f64>> = None;
        if glint {
            // Pick a (tumble history, orbit time) at which the solar array is lit at < 50° incidence (some tumble
            // axes never get there), then orient the target so the array's normal bisects the sun and view
            // directions (a specular glint), with up to 2° of lobe jitter.
            for _ in 0..64 {
                let hh = rng.random_range(0..self.thermal.len());
                let uu = draw_u(rng, cfg.saturated_u_deg);
                let (s_b, _) = self.sun_body(hh, uu);
                if s_b.z > 50f64.to_radians().cos() {
                    u = uu;
                    hist = hh;
                    let v = -c_dir;
                    let half = s_b.z.clamp(-1.0, 1.0).acos();
                    let ax = random_perp(&v, rng);
                    let h = UnitQuaternion::from_axis_angle(&ax, half) * v;
                    let s_c = h * (2.0 * h.dot(&v)) - v;
                    let tilt_axis = random_perp(&h, rng);
                    let tilt = UnitQuaternion::from_axis_angle(
                        &tilt_axis,
                        uniform(rng, 0.0, 2f64.to_radians()),
                    );
                    let h = tilt * h;
                    q = triad(&Vector3::z(), &s_b, &h, &s_c)
                        .or_else(|| UnitQuaternion::rotation_between(&Vector3::z(), &h));
                    break;
                }
            }
        }
        let (sun_b, env) = self.sun_body(hist, u);
        let q = match (q, case) {
            (Some(q), _) => q,
            (None, Case::B) => random_rotation(rng),
            (None, _) => {
                // Sun in the camera's rear cone (uniform on the cap), then a uniform spin about the sun line:
                // this is the uniform attitude distribution conditioned on the lighting constraint.
                let z = uniform(rng, -1.0, cfg.sun_behind_max_z);
                let a = uniform(rng, 0.0, TAU);
                let r = (1.0 - z * z).max(0.0).sqrt();
                let s_c = Vector3::new(r * a.cos(), r * a.sin(), z);
                let spin = UnitQuaternion::from_axis_angle(
                    &Unit::new_normalize(sun_b),
                    uniform(rng, 0.0, TAU),
                );
                let align = UnitQuaternion::rotation_between(&sun_b, &s_c).unwrap_or_else(|| {
                    UnitQuaternion::from_axis_angle(&Unit::new_normalize(perp(&sun_b)), PI)
                });
                align * spin
            }
        };
        let period = cfg.orbit.period_s;
        let tau = (u / TAU * period).rem_euclid(period);
        let r_ib = self.thermal.attitude(hist, tau);
        let nadir_b = r_ib.inverse_transform_vector(&env.nadir_i);
        let t = c_c - q * self.tango.centroid_body();
        Scenario {
            case,
            hist,
            u,
            tau,
            c_c,
            q,
            t,
            r_ib,
            sun_b,
            nadir_b,
            env,
        }
    }

    /// The jittered crop window around the true centroid (its own RNG stream).
    /// The jittered crop window [`Simulator::frame_in`] renders frame `index` of `seed` in (drawn
    /// from its own stream, so it does not disturb the frame's), without rendering: what a crop of
    /// the [`Simulator::sensor_frame`] of the same frame is cut at to make training crops with the
    /// flight crate's crop.
    pub fn jittered_window(&self, seed: u64, index: u64, j: &CropJitter) -> CropWindow {
        let sc = self.scenario(&mut frame_rng(seed, index));
        self.crop_window(j, &sc.c_c, seed, index)
    }

    fn crop_window(&self, j: &CropJitter, c_c: &Vector3<f64>, seed: u64, index: u64) -> CropWindow {
        let mut r = domain_rng(b"tmf-sim/crop/v1", seed, index);
        let f = self.camera.f * SENSOR_PX / IMG as f64;
        let side =
            f * j.extent_m / c_c.norm() * (1.0 + uniform(&mut r, -j.scale_frac, j.scale_frac));
        CropWindow {
            u: f * c_c.x / c_c.z
                + SENSOR_PX / 2.0
                + side * uniform(&mut r, -j.centre_frac, j.centre_frac),
            v: f * c_c.y / c_c.z
                + SENSOR_PX / 2.0
                + side * uniform(&mut r, -j.centre_frac, j.centre_frac),
            side,
        }
    }

    /// Render the scene through `cam`, expose, apply both sensor models, fill what lies outside
    /// the sensor frame (crop windows only).
    pub(crate) fn images(
        &self,
        sc: &Scenario,
        cam: &Camera,
        side: usize,
        window: Option<&CropWindow>,
        rng: &mut ChaCha8Rng,
    ) -> (Radiance, f64, Vec<u8>, Vec<u16>) {
        let cfg = &self.config;
        let temps = self.thermal.surface_temps(sc.hist, sc.tau);
        let scene = Scene {
            tango: &self.tango,
            cam,
            side,
            q: sc.q,
            t: sc.t,
            r_ib: sc.r_ib,
            sun_b: sc.sun_b,
            nadir_b: sc.nadir_b,
            sun_frac: sc.env.sun_frac,
            albedo_scale: sc.env.albedo_scale,
            solar: cfg.orbit.solar,
            albedo: cfg.orbit.albedo,
            orbit_r: cfg.orbit.radius(),
            temps: &temps,
            props: &self.thermal.props,
            vf: &self.thermal.vf,
            planck: &self.planck,
        };
        let rad = scene.render();
        let k = self.exposure(sc.case, &rad.vis, &rad.mask, rng);
        let mut visible = visible_sensor(&rad.vis, k, &cfg.visible, rng);
        let mut thermal = tir_sensor(&rad.tir, &cfg.tir, &self.planck, rng);
        if let Some(w) = window {
            for (i, (v, t)) in visible.iter_mut().zip(thermal.iter_mut()).enumerate() {
                if !w.inside_sensor(i % IMG, i / IMG) {
                    (*v, *t) = (0, 0);
                }
            }
        }
        (rad, k, visible, thermal)
    }

    /// The LRF: a boresight beam with Gaussian pointing jitter, range noise, short outliers.
    fn lrf(&self, pose: &(UnitQuaternion<f64>, Vector3<f64>), rng: &mut ChaCha8Rng) -> Lrf {
        let j = self.config.lrf_jitter_deg.to_radians();
        let beam = Vector3::new(j * normal(rng), j * normal(rng), 1.0).normalize();
        self.lrf_along(&beam, pose, rng)
    }

    /// The LRF along `beam` (camera frame, unit): the first surface hit, range noise, short outliers.
    pub(crate) fn lrf_along(&self, beam: &Vector3<f64>, pose: &(UnitQuaternion<f64>, Vector3<f64>), rng: &mut ChaCha8Rng) -> Lrf {
        let cfg = &self.config;
        let beam = *beam;
        let r_true = self.tango.ray_hit(&Vector3::zeros(), &beam, pose);
        let noise = normal(rng);
        let out_draw: f64 = rng.random();
        let out_frac = uniform(rng, cfg.outlier_frac.0, cfg.outlier_frac.1);
        let (range_m, outlier) = match r_true {
            Some(r) if out_draw < cfg.outlier_prob => ((r * out_frac) as f32, true),
            Some(r) => (
                (r + (cfg.lrf_sigma.0 + cfg.lrf_sigma.1 * r) * noise) as f32,
                false,
            ),
            None => (f32::NAN, false),
        };
        Lrf {
            beam,
            r_true,
            range_m,
            outlier,
        }
    }

    /// The frame's labels.
    pub(crate) fn labels(
        &self,
        index: u64,
        sc: &Scenario,
        lrf: &Lrf,
        mask: &[bool],
        visible: &[u8],
    ) -> Labels {
        let (q, t, u) = (sc.q, sc.t, sc.u);
        let (r_true, range_m, outlier) = (lrf.r_true, lrf.range_m, lrf.outlier);
        let n_t = mask.iter().filter(|&&m| m).count();
        let n_sat = visible
            .iter()
            .zip(mask)
            .filter(|(&v, &m)| m && v == 255)
            .count();
        let centroid_c = q * self.tango.centroid_body() + t;
        let sun_c = q * sc.sun_b;
        let uf = u.rem_euclid(TAU);
        let cycle = if uf > PI { TAU - uf } else { uf };
        Labels {
            frame_index: index as i64,
            case: sc.case,
            cycle_deg: cycle.to_degrees() as f32,
            range_m,
            range_valid: r_true.is_some(),
            range_true_m: r_true.map_or(f32::NAN, |r| r as f32),
            outlier,
            t: v3(&t),
            q: canon(&q),
            dq: canon(&pointing_correction(&centroid_c)),
            centroid_c: v3(&centroid_c),
            sun_dir_c: v3(&sun_c.normalize()),
            sat_frac: if n_t > 0 {
                n_sat as f32 / n_t as f32
            } else {
                0.0
            },
        }
    }

    /// Exposure rule per case (README §Cases): A/B/cycle use a target-metering auto-exposure with highlight
    /// protection inside a limited range; C is a metering failure that puts a low quantile at full well.
    fn exposure(&self, case: Case, vis: &[f32], mask: &[bool], rng: &mut ChaCha8Rng) -> f64 {
        let s = &self.config.visible;
        let mut tv: Vec<f32> = vis
            .iter()
            .zip(mask)
            .filter(|(_, &m)| m)
            .map(|(&v, _)| v)
            .collect();
        let jitter = uniform(rng, 0.85, 1.0);
        let cq = uniform(rng, self.config.c_quantile.0, self.config.c_quantile.1);
        let over = uniform(rng, 1.1, 1.3);
        if tv.is_empty() {
            return s.k_nominal;
        }
        let mut quant = |p: f64| {
            let i = ((tv.len() - 1) as f64 * p).round() as usize;
            let (_, x, _) = tv.select_nth_unstable_by(i, |a, b| a.total_cmp(b));
            *x as f64
        };
        match case {
            Case::C => {
                let l = quant(cq);
                if l > 0.0 {
                    over * s.full_well / l
                } else {
                    s.k_nominal * 64.0
                }
            }
            _ => {
                let hi = quant(s.ae_highlight_q);
                let mean = tv.iter().map(|&v| v as f64).sum::<f64>() / tv.len() as f64;
                let mut k = s.k_nominal * s.ae_range.1;
                if mean > 0.0 {
                    k = k.min(s.ae_mean * s.full_well / mean);
                }
                if hi > 0.0 {
                    k = k.min(0.95 * s.full_well / hi);
                }
                (k * jitter).clamp(s.k_nominal * s.ae_range.0, s.k_nominal * s.ae_range.1)
            }
        }
    }
}

/// Number of pixels per image (re-exported for shard writers).
pub const PIXELS: usize = NPIX;
