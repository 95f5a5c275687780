//! Thermal model: LEO orbit environment, 1-D transient conduction through each surface element (implicit Euler,
//! linearised radiation), precomputed orbit histories, and the 8–14 µm Planck band radiance.

use crate::geometry::{Tango, FACE_GRID, FACE_TOP, N_APPENDAGES, N_ELEMENTS, N_FACES};
use nalgebra::{Unit, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use serde::Serialize;

/// Stefan–Boltzmann constant (W m⁻² K⁻⁴).
pub const SIGMA: f64 = 5.670_374_419e-8;
const H_PLANCK: f64 = 6.626_070_15e-34;
const C_LIGHT: f64 = 2.997_924_58e8;
const K_BOLTZ: f64 = 1.380_649e-23;
/// Earth radius (m).
pub const R_EARTH: f64 = 6.371e6;
const MU_EARTH: f64 = 3.986_004_418e14;

/// In-band (λ1..λ2) blackbody radiance (W m⁻² sr⁻¹) at temperature `t` (K), by composite Simpson quadrature.
pub fn planck_band_radiance(t: f64, l1: f64, l2: f64) -> f64 {
    if t <= 0.0 {
        return 0.0;
    }
    let n = 400;
    let h = (l2 - l1) / n as f64;
    let f = |l: f64| {
        let x = H_PLANCK * C_LIGHT / (l * K_BOLTZ * t);
        if x > 700.0 {
            0.0
        } else {
            2.0 * H_PLANCK * C_LIGHT * C_LIGHT / l.powi(5) / x.exp_m1()
        }
    };
    let mut s = f(l1) + f(l2);
    for i in 1..n {
        s += f(l1 + h * i as f64) * if i % 2 == 1 { 4.0 } else { 2.0 };
    }
    s * h / 3.0
}

/// Lookup table of the 8–14 µm band radiance, 0..600 K in 0.05 K steps, linear interpolation (per-pixel speed).
#[derive(Clone, Debug)]
pub struct PlanckLut {
    step: f64,
    v: Vec<f32>,
}

impl Default for PlanckLut {
    fn default() -> Self {
        Self::new()
    }
}

impl PlanckLut {
    /// Build the table (≈ 12 000 quadratures).
    pub fn new() -> Self {
        let step = 0.05;
        let v = (0..=12_000)
            .map(|i| planck_band_radiance(i as f64 * step, 8e-6, 14e-6) as f32)
            .collect();
        PlanckLut { step, v }
    }
    /// Band radiance at `t` kelvin (clamped to the table range).
    pub fn radiance(&self, t: f64) -> f64 {
        let x = (t / self.step).clamp(0.0, (self.v.len() - 2) as f64);
        let i = x as usize;
        let fr = x - i as f64;
        self.v[i] as f64 * (1.0 - fr) + self.v[i + 1] as f64 * fr
    }
}

/// View factor from a plate to the Earth sphere as a function of the angle γ between the plate normal and nadir,
/// tabulated by quadrature over the Earth's disc (so the same table serves albedo and Earth-IR loads).
#[derive(Clone, Debug)]
pub struct EarthViewFactor {
    /// Earth angular radius ρ seen from the orbit (rad).
    pub rho: f64,
    v: Vec<f64>,
}

impl EarthViewFactor {
    /// Tabulate for an orbit radius `r` (m).
    pub fn new(r: f64) -> Self {
        let rho = (R_EARTH / r).asin();
        let n = 180;
        let (np, nf) = (48, 96);
        let v = (0..=n)
            .map(|i| {
                let g = std::f64::consts::PI * i as f64 / n as f64;
                let (sg, cg) = g.sin_cos();
                let mut acc = 0.0;
                for a in 0..np {
                    let psi = rho * (a as f64 + 0.5) / np as f64;
                    let (sp, cp) = psi.sin_cos();
                    for b in 0..nf {
                        let phi = std::f64::consts::TAU * (b as f64 + 0.5) / nf as f64;
                        let c = cp * cg + sp * phi.cos() * sg;
                        if c > 0.0 {
                            acc += c * sp;
                        }
                    }
                }
                acc * (rho / np as f64) * (std::f64::consts::TAU / nf as f64) / std::f64::consts::PI
            })
            .collect();
        EarthViewFactor { rho, v }
    }
    /// View factor for a plate whose normal makes cos γ = `cos_g` with nadir.
    pub fn at(&self, cos_g: f64) -> f64 {
        let g = cos_g.clamp(-1.0, 1.0).acos();
        let x = g / std::f64::consts::PI * (self.v.len() - 1) as f64;
        let i = (x as usize).min(self.v.len() - 2);
        let fr = x - i as f64;
        self.v[i] * (1.0 - fr) + self.v[i + 1] * fr
    }
}

/// Boundary condition on one face of a slab.
#[derive(Clone, Copy, Debug)]
pub enum Boundary {
    /// Fixed temperature (K).
    Fixed(f64),
    /// Absorbed flux `q` (W/m²) in, grey-body emission `eps σ T⁴` to deep space, and a conductance `h`
    /// (W/m²K) to a reservoir at `t_env` (the bus for the inner face).
    Flux {
        /// Absorbed flux (W/m²).
        q: f64,
        /// Emissivity of a radiating face (0 = not radiating).
        eps: f64,
        /// Conductance to the reservoir (W/m²K).
        h: f64,
        /// Reservoir temperature (K).
        t_env: f64,
    },
}

/// A 1-D slab discretised with vertex-centred finite volumes (half cells at both faces).
#[derive(Clone, Debug, Serialize)]
pub struct Slab {
    /// Thickness (m).
    pub thickness: f64,
    /// Conductivity (W/m K).
    pub k: f64,
    /// Volumetric heat capacity ρc (J/m³ K).
    pub rho_c: f64,
    /// Node count (≥ 8).
    pub nodes: usize,
}

/// Energy bookkeeping of one implicit step (per unit area, J/m²).
#[derive(Clone, Copy, Debug, Default)]
pub struct StepEnergy {
    /// Change of stored heat.
    pub stored: f64,
    /// Net heat entering through both faces during the step.
    pub net_in: f64,
    /// Absorbed (environment) heat.
    pub absorbed: f64,
}

impl Slab {
    fn dx(&self) -> f64 {
        self.thickness / (self.nodes - 1) as f64
    }

    /// Heat capacity of node `i` per unit area (J/m²K).
    pub fn cap(&self, i: usize) -> f64 {
        let c = self.rho_c * self.dx();
        if i == 0 || i == self.nodes - 1 {
            c / 2.0
        } else {
            c
        }
    }

    /// Stored heat per unit area relative to 0 K (J/m²).
    pub fn energy(&self, t: &[f64]) -> f64 {
        t.iter().enumerate().map(|(i, &x)| self.cap(i) * x).sum()
    }

    /// One implicit-Euler step of `dt` seconds. Radiation is linearised about the old temperature
    /// (σT⁴ ≈ σ(4T₀³T − 3T₀⁴)), which keeps the system linear and tridiagonal and the scheme unconditionally
    /// stable. Node 0 is the outer (sunlit) face, node n−1 the inner face.
    pub fn step(&self, t: &mut [f64], dt: f64, outer: Boundary, inner: Boundary) -> StepEnergy {
        let n = self.nodes;
        let g = self.k / self.dx();
        let mut a = vec![0.0; n]; // sub-diagonal
        let mut b = vec![0.0; n];
        let mut c = vec![0.0; n]; // super-diagonal
        let mut r = vec![0.0; n];
        for i in 0..n {
            let ci = self.cap(i) / dt;
            b[i] = ci;
            r[i] = ci * t[i];
            if i > 0 {
                a[i] = -g;
                b[i] += g;
            }
            if i + 1 < n {
                c[i] = -g;
                b[i] += g;
            }
        }
        let mut absorbed = 0.0;
        // Face flux as (constant, coefficient on T_new): q_face = k0 - k1 T.
        let mut face = |idx: usize,
                        bc: Boundary,
                        b: &mut [f64],
                        r: &mut [f64],
                        a: &mut [f64],
                        c: &mut [f64]| {
            match bc {
                Boundary::Fixed(tf) => {
                    b[idx] = 1.0;
                    r[idx] = tf;
                    a[idx] = 0.0;
                    c[idx] = 0.0;
                    None
                }
                Boundary::Flux { q, eps, h, t_env } => {
                    let t0 = t[idx];
                    let k1 = 4.0 * eps * SIGMA * t0.powi(3) + h;
                    let k0 = q + 3.0 * eps * SIGMA * t0.powi(4) + h * t_env;
                    b[idx] += k1;
                    r[idx] += k0;
                    absorbed += q * dt;
                    Some((k0, k1))
                }
            }
        };
        let fo = face(0, outer, &mut b, &mut r, &mut a, &mut c);
        let fi = face(n - 1, inner, &mut b, &mut r, &mut a, &mut c);
        let before = self.energy(t);
        // Thomas algorithm.
        for i in 1..n {
            let m = a[i] / b[i - 1];
            b[i] -= m * c[i - 1];
            r[i] -= m * r[i - 1];
        }
        t[n - 1] = r[n - 1] / b[n - 1];
        for i in (0..n - 1).rev() {
            t[i] = (r[i] - c[i] * t[i + 1]) / b[i];
        }
        let flux = |f: Option<(f64, f64)>, tn: f64| f.map_or(0.0, |(k0, k1)| (k0 - k1 * tn) * dt);
        StepEnergy {
            stored: self.energy(t) - before,
            net_in: flux(fo, t[0]) + flux(fi, t[n - 1]),
            absorbed,
        }
    }
}

/// Optical and thermal properties of one surface element.
#[derive(Clone, Debug, Serialize)]
pub struct ElementProps {
    /// Solar absorptance.
    pub alpha: f64,
    /// IR emissivity (also the 8–14 µm emissivity: grey body).
    pub eps: f64,
    /// Through-thickness slab.
    pub slab: Slab,
    /// Conductance of the inner face to the bus (W/m²K).
    pub h_bus: f64,
}

/// Orbit and environment parameters.
#[derive(Clone, Debug, Serialize)]
pub struct OrbitParams {
    /// Orbital period (s).
    pub period_s: f64,
    /// Solar constant (W/m²).
    pub solar: f64,
    /// Bond albedo of the Earth.
    pub albedo: f64,
    /// Earth IR exitance at the surface (W/m²).
    pub earth_ir: f64,
    /// Bus temperature (K).
    pub t_bus: f64,
    /// Integration step (s).
    pub dt_s: f64,
    /// Spin-up orbits before the recorded one.
    pub spinup_orbits: usize,
    /// Stored sample spacing of the recorded orbit (s).
    pub record_dt_s: f64,
    /// Number of tumble histories.
    pub histories: usize,
    /// Tumble rate range (deg/s).
    pub tumble_deg_s: (f64, f64),
    /// Seed of the (fixed) tumble histories and material patches.
    pub world_seed: u64,
}

impl Default for OrbitParams {
    fn default() -> Self {
        OrbitParams {
            period_s: 95.0 * 60.0,
            solar: 1361.0,
            albedo: 0.30,
            earth_ir: 237.0,
            t_bus: 293.0,
            dt_s: 10.0,
            spinup_orbits: 2,
            record_dt_s: 30.0,
            histories: 8,
            tumble_deg_s: (0.1, 0.5),
            world_seed: 0x7a4e_601d,
        }
    }
}

impl OrbitParams {
    /// Circular orbit radius from the period (m).
    pub fn radius(&self) -> f64 {
        (MU_EARTH * (self.period_s / std::f64::consts::TAU).powi(2)).cbrt()
    }
}

/// Environment at orbit angle `u` (rad from the sub-solar point; beta angle 0, sun along +x inertial).
#[derive(Clone, Copy, Debug)]
pub struct Environment {
    /// Sun direction (inertial).
    pub sun_i: Vector3<f64>,
    /// Nadir direction (inertial).
    pub nadir_i: Vector3<f64>,
    /// Fraction of the solar disc visible (1 sunlit, 0 umbra, linear penumbra).
    pub sun_frac: f64,
    /// Albedo scale: max(cos u, 0) (sub-satellite illumination).
    pub albedo_scale: f64,
}

/// Environment at orbit angle `u` for an orbit of Earth angular radius `rho`.
pub fn environment(u: f64, rho: f64) -> Environment {
    let sun_i = Vector3::x();
    let nadir_i = -Vector3::new(u.cos(), u.sin(), 0.0);
    let psi = sun_i.dot(&nadir_i).clamp(-1.0, 1.0).acos(); // sun–Earth-centre separation
    let rs = 0.2666f64.to_radians();
    let sun_frac = ((psi - (rho - rs)) / (2.0 * rs)).clamp(0.0, 1.0);
    Environment {
        sun_i,
        nadir_i,
        sun_frac,
        albedo_scale: u.cos().max(0.0),
    }
}

/// Precomputed thermal histories: for each tumble, the outer-surface temperature of every element over one orbit.
#[derive(Clone, Debug)]
pub struct ThermalHistories {
    /// Parameters used.
    pub params: OrbitParams,
    /// Per-element properties (shared by all histories).
    pub props: Vec<ElementProps>,
    /// Earth view-factor table.
    pub vf: EarthViewFactor,
    tumbles: Vec<Tumble>,
    /// temps[h][sample * N_ELEMENTS + e] (K).
    temps: Vec<Vec<f32>>,
    samples: usize,
}

#[derive(Clone, Debug)]
struct Tumble {
    r0: UnitQuaternion<f64>,
    axis: Unit<Vector3<f64>>,
    rate: f64,
}

impl Tumble {
    /// Body→inertial rotation at time `t` (s from the recorded orbit's noon).
    fn r_ib(&self, t: f64) -> UnitQuaternion<f64> {
        self.r0 * UnitQuaternion::from_axis_angle(&self.axis, self.rate * t)
    }
}

/// Uniformly distributed random rotation (Shoemake's method).
pub fn random_rotation<R: rand::Rng>(rng: &mut R) -> UnitQuaternion<f64> {
    let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let (t2, t3) = (std::f64::consts::TAU * u2, std::f64::consts::TAU * u3);
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        b * t3.cos(),
        a * t2.sin(),
        a * t2.cos(),
        b * t3.sin(),
    ))
}

/// Default element properties; MLI patches draw α and ε within the ranges of `tmf-sim/README.md` (crinkled foil varies).
pub fn element_props<R: rand::Rng>(rng: &mut R) -> Vec<ElementProps> {
    let mut v = Vec::with_capacity(N_ELEMENTS);
    for f in 0..N_FACES {
        for _ in 0..FACE_GRID * FACE_GRID {
            v.push(if f == FACE_TOP {
                ElementProps {
                    alpha: 0.92,
                    eps: 0.85,
                    slab: Slab {
                        thickness: 0.012,
                        k: 1.0,
                        rho_c: 1.2e6,
                        nodes: 10,
                    },
                    h_bus: 1.0,
                }
            } else {
                ElementProps {
                    alpha: rng.random_range(0.41..0.54),
                    eps: rng.random_range(0.50..0.81),
                    slab: Slab {
                        thickness: 0.02,
                        k: 0.05,
                        rho_c: rng.random_range(0.8e5..1.6e5),
                        nodes: 10,
                    },
                    h_bus: 2.0,
                }
            });
        }
    }
    for _ in 0..N_APPENDAGES {
        v.push(ElementProps {
            alpha: 0.15,
            eps: rng.random_range(0.05..0.10),
            slab: Slab {
                thickness: 0.003,
                k: 160.0,
                rho_c: 2.4e6,
                nodes: 10,
            },
            h_bus: 0.5,
        });
    }
    v
}

impl ThermalHistories {
    /// Integrate every history (spin-up orbits, then one recorded orbit).
    pub fn new(tango: &Tango, params: OrbitParams) -> Self {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(params.world_seed);
        let props = element_props(&mut rng);
        let vf = EarthViewFactor::new(params.radius());
        let tumbles: Vec<Tumble> = (0..params.histories)
            .map(|_| {
                let r0 = random_rotation(&mut rng);
                let axis = Unit::new_normalize(random_rotation(&mut rng) * Vector3::z());
                let rate = rng
                    .random_range(params.tumble_deg_s.0..params.tumble_deg_s.1)
                    .to_radians();
                Tumble { r0, axis, rate }
            })
            .collect();
        // Sample normals: body faces use the face normal; appendages average 8 normals around the axis.
        let normals: Vec<Vec<Vector3<f64>>> = (0..N_ELEMENTS)
            .map(|e| {
                if e < N_FACES * FACE_GRID * FACE_GRID {
                    vec![tango.face_normal(e / (FACE_GRID * FACE_GRID))]
                } else {
                    let ax = tango.appendages()[e - N_FACES * FACE_GRID * FACE_GRID].b
                        - tango.appendages()[e - N_FACES * FACE_GRID * FACE_GRID].a;
                    let ax = ax.normalize();
                    let p = if ax.x.abs() < 0.9 {
                        Vector3::x()
                    } else {
                        Vector3::y()
                    };
                    let e1 = ax.cross(&p).normalize();
                    let e2 = ax.cross(&e1);
                    (0..8)
                        .map(|k| {
                            let a = std::f64::consts::TAU * k as f64 / 8.0;
                            e1 * a.cos() + e2 * a.sin()
                        })
                        .collect()
                }
            })
            .collect();
        let samples = (params.period_s / params.record_dt_s).round() as usize;
        let steps_per_sample = (params.record_dt_s / params.dt_s).round().max(1.0) as usize;
        let dt = params.record_dt_s / steps_per_sample as f64;
        let mut temps = Vec::with_capacity(tumbles.len());
        for tb in &tumbles {
            let mut state: Vec<Vec<f64>> = props
                .iter()
                .map(|p| vec![params.t_bus; p.slab.nodes])
                .collect();
            let mut rec = vec![0f32; samples * N_ELEMENTS];
            let total = (params.spinup_orbits * samples + samples) * steps_per_sample;
            let t_start = -(params.spinup_orbits as f64) * params.period_s;
            for step in 0..=total {
                let time = t_start + step as f64 * dt;
                if step % steps_per_sample == 0 {
                    let s = step / steps_per_sample;
                    if s >= params.spinup_orbits * samples
                        && s < params.spinup_orbits * samples + samples
                    {
                        let k = s - params.spinup_orbits * samples;
                        for (e, st) in state.iter().enumerate() {
                            rec[k * N_ELEMENTS + e] = st[0] as f32;
                        }
                    }
                }
                if step == total {
                    break;
                }
                // Loads evaluated at the step's end time (consistent with implicit Euler).
                let tn = time + dt;
                let u = std::f64::consts::TAU * tn / params.period_s;
                let env = environment(u, vf.rho);
                let r = tb.r_ib(tn);
                let s_b = r.inverse_transform_vector(&env.sun_i);
                let e_b = r.inverse_transform_vector(&env.nadir_i);
                for (e, st) in state.iter_mut().enumerate() {
                    let pr = &props[e];
                    let q = absorbed_flux(&normals[e], &s_b, &e_b, &env, pr, &params, &vf);
                    pr.slab.step(
                        st,
                        dt,
                        Boundary::Flux {
                            q,
                            eps: pr.eps,
                            h: 0.0,
                            t_env: 0.0,
                        },
                        Boundary::Flux {
                            q: 0.0,
                            eps: 0.0,
                            h: pr.h_bus,
                            t_env: params.t_bus,
                        },
                    );
                }
            }
            temps.push(rec);
        }
        ThermalHistories {
            params,
            props,
            vf,
            tumbles,
            temps,
            samples,
        }
    }

    /// Number of tumble histories.
    pub fn len(&self) -> usize {
        self.tumbles.len()
    }

    /// True when there are no histories.
    pub fn is_empty(&self) -> bool {
        self.tumbles.is_empty()
    }

    /// Body→inertial attitude of history `h` at orbit time `tau` (s since noon).
    pub fn attitude(&self, h: usize, tau: f64) -> UnitQuaternion<f64> {
        self.tumbles[h].r_ib(tau)
    }

    /// Outer-surface temperatures (K) of all elements of history `h` at orbit time `tau`, linearly interpolated.
    pub fn surface_temps(&self, h: usize, tau: f64) -> Vec<f64> {
        let x = (tau / self.params.record_dt_s).rem_euclid(self.samples as f64);
        let i = (x as usize).min(self.samples - 1);
        let j = (i + 1) % self.samples;
        let fr = x - i as f64;
        let t = &self.temps[h];
        (0..N_ELEMENTS)
            .map(|e| t[i * N_ELEMENTS + e] as f64 * (1.0 - fr) + t[j * N_ELEMENTS + e] as f64 * fr)
            .collect()
    }
}

/// Absorbed flux (W/m²) on an element with sample normals `normals` (averaged), body-frame sun and nadir.
pub fn absorbed_flux(
    normals: &[Vector3<f64>],
    s_b: &Vector3<f64>,
    e_b: &Vector3<f64>,
    env: &Environment,
    pr: &ElementProps,
    p: &OrbitParams,
    vf: &EarthViewFactor,
) -> f64 {
    let mut q = 0.0;
    for n in normals {
        let f = vf.at(n.dot(e_b));
        q += pr.alpha * p.solar * env.sun_frac * n.dot(s_b).max(0.0)
            + pr.alpha * p.solar * p.albedo * env.albedo_scale * f
            + pr.eps * p.earth_ir * f;
    }
    q / normals.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steady_linear_profile_with_fixed_faces() {
        let slab = Slab {
            thickness: 0.05,
            k: 2.0,
            rho_c: 2e6,
            nodes: 12,
        };
        let mut t = vec![250.0; 12];
        // Huge steps: implicit Euler is unconditionally stable and converges to the steady state.
        for _ in 0..200 {
            slab.step(&mut t, 1e5, Boundary::Fixed(350.0), Boundary::Fixed(200.0));
        }
        for (i, &x) in t.iter().enumerate() {
            let exact = 350.0 - 150.0 * i as f64 / 11.0;
            assert!((x - exact).abs() < 1e-9, "node {i}: {x} vs {exact}");
        }
    }

    #[test]
    fn sunlit_plate_radiative_equilibrium() {
        let (alpha, eps, s) = (0.92, 0.85, 1361.0);
        let slab = Slab {
            thickness: 0.01,
            k: 1.0,
            rho_c: 1e6,
            nodes: 10,
        };
        let mut t = vec![200.0; 10];
        for _ in 0..2000 {
            slab.step(
                &mut t,
                60.0,
                Boundary::Flux {
                    q: alpha * s,
                    eps,
                    h: 0.0,
                    t_env: 0.0,
                },
                Boundary::Flux {
                    q: 0.0,
                    eps: 0.0,
                    h: 0.0,
                    t_env: 0.0,
                },
            );
        }
        let exact = (alpha * s / (eps * SIGMA)).powf(0.25);
        assert!(
            (t[0] - exact).abs() < 1e-3 && (t[9] - exact).abs() < 1e-3,
            "{:?} vs {exact}",
            t[0]
        );
    }

    #[test]
    fn energy_is_conserved_per_step_and_over_a_cycle() {
        let slab = Slab {
            thickness: 0.02,
            k: 0.05,
            rho_c: 1.2e5,
            nodes: 10,
        };
        let mut t = vec![293.0; 10];
        let period = 5700.0;
        let dt = 10.0;
        let steps = (period / dt) as usize;
        let mut last = (0.0, 0.0, 0.0);
        for cycle in 0..6 {
            let (mut st, mut net, mut abs) = (0.0, 0.0, 0.0);
            for k in 0..steps {
                let ph = std::f64::consts::TAU * (k + 1) as f64 / steps as f64;
                let q = if ph.cos() > -0.38 {
                    600.0 * (1.0 + ph.cos())
                } else {
                    0.0
                } + 100.0;
                let e = slab.step(
                    &mut t,
                    dt,
                    Boundary::Flux {
                        q,
                        eps: 0.7,
                        h: 0.0,
                        t_env: 0.0,
                    },
                    Boundary::Flux {
                        q: 0.0,
                        eps: 0.0,
                        h: 2.0,
                        t_env: 293.0,
                    },
                );
                assert!(
                    (e.stored - e.net_in).abs() <= 1e-9 * e.absorbed.max(1.0),
                    "cycle {cycle} step {k}"
                );
                st += e.stored;
                net += e.net_in;
                abs += e.absorbed;
            }
            last = (st, net, abs);
        }
        // After spin-up the cycle is periodic: stored energy returns (< 0.1 % of the absorbed energy).
        assert!(
            last.0.abs() < 1e-3 * last.2,
            "stored {} of absorbed {}",
            last.0,
            last.2
        );
        assert!((last.0 - last.1).abs() < 1e-9 * last.2);
    }

    #[test]
    fn planck_band_matches_tabulated_blackbody_functions() {
        // Blackbody radiation functions F(0→λT) from Incropera & DeWitt, "Fundamentals of Heat and Mass
        // Transfer", table "Blackbody radiation functions": F(2400 µm·K) = 0.140256, F(4200 µm·K) = 0.516014.
        // At 300 K, 8 µm ↔ 2400 µm·K and 14 µm ↔ 4200 µm·K, so L_band = (0.516014 − 0.140256) σT⁴/π.
        let t: f64 = 300.0;
        let tab = (0.516014 - 0.140256) * SIGMA * t.powi(4) / std::f64::consts::PI;
        let got = planck_band_radiance(t, 8e-6, 14e-6);
        assert!((got - tab).abs() / tab < 1e-4, "{got} vs {tab}");
        let lut = PlanckLut::new();
        assert!((lut.radiance(300.0) - tab).abs() / tab < 1e-4);
        assert!(lut.radiance(3.0) < 1e-12 && lut.radiance(250.0) < lut.radiance(251.0));
    }

    #[test]
    fn earth_view_factor_limits() {
        let p = OrbitParams::default();
        let vf = EarthViewFactor::new(p.radius());
        let s2 = vf.rho.sin().powi(2);
        assert!((vf.at(1.0) - s2).abs() < 2e-3, "{} vs {s2}", vf.at(1.0));
        assert!(vf.at(-1.0) == 0.0 && vf.at(0.0) > 0.0 && vf.at(0.0) < vf.at(0.5));
        // ~95 min orbit: ~35 min eclipse (umbra half-angle = ρ).
        let ecl_min = 2.0 * vf.rho / std::f64::consts::TAU * p.period_s / 60.0;
        assert!((34.0..37.0).contains(&ecl_min), "eclipse {ecl_min} min");
        assert_eq!(environment(std::f64::consts::PI, vf.rho).sun_frac, 0.0);
        assert_eq!(environment(0.0, vf.rho).sun_frac, 1.0);
    }

    #[test]
    fn histories_are_bounded_and_eclipse_cools() {
        let tango = Tango::new();
        let p = OrbitParams {
            histories: 2,
            ..OrbitParams::default()
        };
        let h = ThermalHistories::new(&tango, p);
        for k in 0..2 {
            for s in 0..190 {
                for t in h.surface_temps(k, s as f64 * 30.0) {
                    assert!((80.0..450.0).contains(&t), "T = {t}");
                }
            }
        }
        // MLI (low mass) cools through eclipse: mean MLI temperature at eclipse exit < at eclipse entry.
        let mean_mli = |tau: f64| {
            let t = h.surface_temps(0, tau);
            t[16..96].iter().sum::<f64>() / 80.0
        };
        let period = 5700.0;
        assert!(mean_mli(period * 247.0 / 360.0) < mean_mli(period * 112.0 / 360.0) - 10.0);
    }
}
