//! Ray-cast rendering of radiance (visible and 8–14 µm) and the two sensor models.

use crate::camera::Camera;
use crate::geometry::{Hit, Material, Part, Tango, FACE_GRID};
use crate::thermal::{EarthViewFactor, ElementProps, PlanckLut, R_EARTH};
use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;
use rand::RngExt;
use rand_distr::StandardNormal;
use serde::Serialize;

/// Fraction of the spilled charge that survives each pixel it travels along a column.
const BLOOM_DECAY: f64 = 0.5;

/// Sun angular radius (rad).
const SUN_RADIUS: f64 = 0.004_653;

/// Visible sensor parameters.
#[derive(Clone, Debug, Serialize)]
pub struct VisibleSensor {
    /// Full-well capacity (e⁻).
    pub full_well: f64,
    /// Read noise (e⁻ rms).
    pub read_noise: f64,
    /// Black level (DN).
    pub black_dn: f64,
    /// Nominal exposure: electrons per unit radiance (W m⁻² sr⁻¹), set so a ρ = 0.5 Lambertian face-on to
    /// the sun reaches 60 % of full well.
    pub k_nominal: f64,
    /// Auto-exposure range as multiples of nominal (min, max).
    pub ae_range: (f64, f64),
    /// Auto-exposure target: mean target signal as a fraction of full well.
    pub ae_mean: f64,
    /// Auto-exposure highlight rule: this quantile of the target must stay below 95 % of full well.
    pub ae_highlight_q: f64,
    /// Fraction of the charge above full well that escapes the anti-blooming drain and spills along the column.
    pub bloom_spill: f64,
}

impl VisibleSensor {
    /// Defaults for a solar constant `s` (W/m²).
    pub fn new(s: f64) -> Self {
        let full_well = 10_000.0;
        VisibleSensor {
            full_well,
            read_noise: 60.0,
            black_dn: 8.0,
            k_nominal: 0.6 * full_well / (0.5 * s / std::f64::consts::PI),
            ae_range: (0.125, 8.0),
            ae_mean: 0.35,
            ae_highlight_q: 0.98,
            bloom_spill: 0.1,
        }
    }
    /// Electrons per DN (full well maps to 255).
    pub fn gain(&self) -> f64 {
        self.full_well / (255.0 - self.black_dn)
    }
    /// Noise floor in DN: read noise and quantisation (the signal-free noise).
    pub fn noise_floor_dn(&self) -> f64 {
        ((self.read_noise / self.gain()).powi(2) + 1.0 / 12.0).sqrt()
    }
}

/// Microbolometer parameters.
#[derive(Clone, Debug, Serialize)]
pub struct TirSensor {
    /// Noise-equivalent temperature difference at 300 K (K).
    pub netd_k: f64,
    /// Counts of a zero-radiance (deep-space) scene.
    pub offset_counts: f64,
    /// Scene temperature that maps to the top of the 14-bit range (K), less a small headroom.
    pub t_max_k: f64,
}

impl Default for TirSensor {
    fn default() -> Self {
        TirSensor {
            netd_k: 0.05,
            offset_counts: 1024.0,
            t_max_k: 400.0,
        }
    }
}

/// Everything the renderer needs about one frame's scene.
pub struct Scene<'a> {
    /// Target model.
    pub tango: &'a Tango,
    /// Camera.
    pub cam: &'a Camera,
    /// Image side in pixels (the images are `side × side`).
    pub side: usize,
    /// Pose body→camera.
    pub q: UnitQuaternion<f64>,
    /// Body origin in the camera frame.
    pub t: Vector3<f64>,
    /// Body→inertial attitude (for the Earth texture).
    pub r_ib: UnitQuaternion<f64>,
    /// Sun direction, body frame.
    pub sun_b: Vector3<f64>,
    /// Nadir direction, body frame.
    pub nadir_b: Vector3<f64>,
    /// Visible fraction of the solar disc.
    pub sun_frac: f64,
    /// Albedo scale max(cos u, 0).
    pub albedo_scale: f64,
    /// Solar constant.
    pub solar: f64,
    /// Earth albedo.
    pub albedo: f64,
    /// Orbit radius (m).
    pub orbit_r: f64,
    /// Surface temperatures per element (K).
    pub temps: &'a [f64],
    /// Element properties.
    pub props: &'a [ElementProps],
    /// Earth view factor table.
    pub vf: &'a EarthViewFactor,
    /// Planck table.
    pub planck: &'a PlanckLut,
}

/// Radiance images and the target mask.
pub struct Radiance {
    /// Visible radiance (W m⁻² sr⁻¹, solar band).
    pub vis: Vec<f32>,
    /// 8–14 µm radiance (W m⁻² sr⁻¹).
    pub tir: Vec<f32>,
    /// Pixel sees the target.
    pub mask: Vec<bool>,
    /// Fraction of pixels showing the Earth.
    pub earth_frac: f64,
}

fn hash3(x: i64, y: i64, z: i64, salt: u64) -> u64 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (z as u64).wrapping_mul(0x1656_67B1_9E37_79F9)
        ^ salt;
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    h = h.wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^ (h >> 32)
}

fn unit_hash(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Trilinear value noise in [0,1].
fn value_noise(p: Vector3<f64>, salt: u64) -> f64 {
    let (fx, fy, fz) = (p.x.floor(), p.y.floor(), p.z.floor());
    let (x0, y0, z0) = (fx as i64, fy as i64, fz as i64);
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (tx, ty, tz) = (s(p.x - fx), s(p.y - fy), s(p.z - fz));
    let mut acc = 0.0;
    for dz in 0..2 {
        for dy in 0..2 {
            for dx in 0..2 {
                let w = (if dx == 1 { tx } else { 1.0 - tx })
                    * (if dy == 1 { ty } else { 1.0 - ty })
                    * (if dz == 1 { tz } else { 1.0 - tz });
                acc += w * unit_hash(hash3(x0 + dx, y0 + dy, z0 + dz, salt));
            }
        }
    }
    acc
}

/// Cloud cover in [0,1] at an Earth-fixed unit vector (three octaves of value noise).
fn clouds(m: &Vector3<f64>) -> f64 {
    let f = 0.5 * value_noise(m * 4.0, 1)
        + 0.3 * value_noise(m * 9.0, 2)
        + 0.2 * value_noise(m * 21.0, 3);
    ((f - 0.42) / 0.25).clamp(0.0, 1.0)
}

/// Facet perturbation of crinkled MLI: constant within 4 cm cells.
fn mli_normal(n: &Vector3<f64>, p: &Vector3<f64>) -> Vector3<f64> {
    let c = p / 0.04;
    let h = hash3(
        c.x.floor() as i64,
        c.y.floor() as i64,
        c.z.floor() as i64,
        77,
    );
    let d = Vector3::new(
        unit_hash(h) - 0.5,
        unit_hash(h.rotate_left(21)) - 0.5,
        unit_hash(h.rotate_left(42)) - 0.5,
    ) * 0.18;
    (n + d - n * d.dot(n)).normalize()
}

/// Fraction of the interval `[x − w/2, x + w/2]` covered by gaps of width `g` at the start of each period `p`:
/// a box filter over the pixel footprint, so the cell grid neither aliases into dashes nor vanishes.
fn gap_coverage(x: f64, w: f64, p: f64, g: f64) -> f64 {
    let cum = |x: f64| {
        let k = (x / p).floor();
        k * g + (x - k * p).min(g)
    };
    if w < 1e-9 {
        return if x.rem_euclid(p) < g { 1.0 } else { 0.0 };
    }
    ((cum(x + w / 2.0) - cum(x - w / 2.0)) / w).clamp(0.0, 1.0)
}

/// Optical parameters (diffuse albedo, specular weight, Blinn–Phong exponent, shading normal) at a hit whose
/// pixel footprint on the surface is `footprint` metres.
fn optics(hit: &Hit, props: &ElementProps, footprint: f64) -> (f64, f64, f64, Vector3<f64>) {
    match Tango::material(hit.part) {
        Material::Mli => {
            let rho = 1.0 - props.alpha;
            (
                0.45 * rho,
                0.55 * rho,
                30.0,
                mli_normal(&hit.normal, &hit.point),
            )
        }
        Material::SolarCell => {
            // 6 × 8 cells with 1 cm interconnect gaps, the grid the paper's saliency maps pick up.
            let cx = gap_coverage(hit.point.x + 0.37, footprint, 0.74 / 6.0, 0.01);
            let cy = gap_coverage(hit.point.y + 0.385, footprint, 0.77 / 8.0, 0.01);
            let c = cx + cy - cx * cy;
            (0.04 + (0.25 - 0.04) * c, 0.04 - 0.02 * c, 300.0, hit.normal)
        }
        Material::Aluminium => (0.2, 0.65, 60.0, hit.normal),
    }
}

impl Scene<'_> {
    /// Ray-cast both radiance images.
    pub fn render(&self) -> Radiance {
        let n = self.side;
        let mut vis = vec![0f32; n * n];
        let mut tir = vec![0f32; n * n];
        let mut mask = vec![false; n * n];
        let qi = self.q.inverse();
        let o_b = qi * (-self.t);
        let sun_c = self.q * self.sun_b;
        let earth_c = (self.q * self.nadir_b) * self.orbit_r;
        let r_ic = self.r_ib * qi;
        let l_sun = self.solar / (std::f64::consts::PI * SUN_RADIUS * SUN_RADIUS);
        let cos_sun = SUN_RADIUS.cos();
        let mut earth_px = 0usize;
        // Bounding box of the target's projection: only those pixels need a target intersection.
        let (bc, br) = self.tango.bounding_sphere();
        let bc_c = self.q * bc + self.t;
        let bbox = if bc_c.z > br {
            let rad = self.cam.f * br / (bc_c.z - br) + 2.0;
            let u = self.cam.f * bc_c.x / bc_c.z + self.cam.cx;
            let v = self.cam.f * bc_c.y / bc_c.z + self.cam.cy;
            (u - rad, u + rad, v - rad, v + rad)
        } else {
            (
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
            )
        };
        for row in 0..n {
            for col in 0..n {
                let i = row * n + col;
                let d_c = self.cam.pixel_ray(col, row);
                let (uc, vc) = (col as f64 + 0.5, row as f64 + 0.5);
                let inside = uc >= bbox.0 && uc <= bbox.1 && vc >= bbox.2 && vc <= bbox.3;
                let hit = if inside {
                    self.tango.intersect_body_frame(&o_b, &(qi * d_c), 1e-9)
                } else {
                    None
                };
                if let Some(h) = hit {
                    mask[i] = true;
                    let e = self.tango.element(&h);
                    let pr = &self.props[e];
                    vis[i] = self.shade(&h, &(qi * d_c), pr) as f32;
                    tir[i] = self.tir_radiance(&h, e) as f32;
                    continue;
                }
                // Background: Earth sphere, else the sun disc, else deep space.
                let b = d_c.dot(&earth_c);
                let disc = b * b - (earth_c.norm_squared() - R_EARTH * R_EARTH);
                if disc > 0.0 && b - disc.sqrt() > 0.0 {
                    let p = d_c * (b - disc.sqrt());
                    let m_c = (p - earth_c) / R_EARTH;
                    let cl = clouds(&(r_ic * m_c));
                    let a_loc = 0.08 + 0.62 * cl;
                    vis[i] = (a_loc / std::f64::consts::PI * self.solar * m_c.dot(&sun_c).max(0.0))
                        as f32;
                    tir[i] = self.planck.radiance(288.0 - 60.0 * cl) as f32;
                    earth_px += 1;
                } else if d_c.dot(&sun_c) > cos_sun && self.sun_frac > 0.0 {
                    vis[i] = (l_sun * self.sun_frac) as f32;
                }
            }
        }
        Radiance {
            vis,
            tir,
            mask,
            earth_frac: earth_px as f64 / (n * n) as f64,
        }
    }

    /// 8–14 µm radiance at a hit. On body faces the patch radiances are bilinearly interpolated between patch
    /// centres: the thermal model is per patch, but a real blanket's temperature varies smoothly.
    fn tir_radiance(&self, h: &Hit, e: usize) -> f64 {
        let patch = |k: usize| self.props[k].eps * self.planck.radiance(self.temps[k]);
        let Part::Face(f) = h.part else {
            return patch(e);
        };
        let (s, t) = self.tango.face_uv(f, &h.point);
        let g = FACE_GRID as f64;
        let split = |x: f64| {
            let y = (x * g - 0.5).clamp(0.0, g - 1.0);
            let i = (y.floor() as usize).min(FACE_GRID - 2);
            (i, y - i as f64)
        };
        let ((i, fi), (j, fj)) = (split(s), split(t));
        let base = f * FACE_GRID * FACE_GRID;
        let at = |a: usize, b: usize| patch(base + a * FACE_GRID + b);
        (1.0 - fi) * ((1.0 - fj) * at(i, j) + fj * at(i, j + 1))
            + fi * ((1.0 - fj) * at(i + 1, j) + fj * at(i + 1, j + 1))
    }

    /// Visible radiance at a hit: direct sun (with shadow ray), Earth albedo as an extended diffuse source.
    fn shade(&self, h: &Hit, d_b: &Vector3<f64>, pr: &ElementProps) -> f64 {
        // Pixel footprint on the surface, stretched by obliquity (capped at 5×).
        let footprint = h.dist / self.cam.f / h.normal.dot(d_b).abs().max(0.2);
        let (kd, ks, m, n) = optics(h, pr, footprint);
        let s = &self.sun_b;
        let mut l = 0.0;
        let cos_i = n.dot(s);
        if self.sun_frac > 0.0 && cos_i > 0.0 && h.normal.dot(s) > 0.0 {
            let lit =
                !self
                    .tango
                    .occluded_body_frame(&(h.point + h.normal * 1e-6), s, 1e-6, h.part);
            if lit {
                let e = self.solar * self.sun_frac;
                let hv = (s - d_b).normalize();
                let spec =
                    ks * (m + 8.0) / (8.0 * std::f64::consts::PI) * n.dot(&hv).max(0.0).powf(m);
                l += e * cos_i * (kd / std::f64::consts::PI + spec);
            }
        }
        let f = self.vf.at(n.dot(&self.nadir_b));
        l += kd / std::f64::consts::PI * self.solar * self.albedo * self.albedo_scale * f;
        l
    }
}

/// Apply the visible sensor: exposure `k` (e⁻ per radiance unit), shot noise, column blooming, read noise,
/// 8-bit quantisation with saturation at full well.
pub fn visible_sensor<R: Rng>(rad: &[f32], k: f64, s: &VisibleSensor, rng: &mut R) -> Vec<u8> {
    let fw = s.full_well;
    let mut e: Vec<f64> = rad
        .iter()
        .map(|&l| {
            let mean = k * l as f64;
            if mean > 0.0 {
                let z: f64 = rng.sample(StandardNormal);
                (mean + mean.sqrt() * z).max(0.0)
            } else {
                0.0
            }
        })
        .collect();
    bloom(&mut e, fw, s.bloom_spill);
    let g = s.gain();
    e.iter()
        .map(|&x| {
            let z: f64 = rng.sample(StandardNormal);
            let dn = s.black_dn + (x + s.read_noise * z) / g;
            if x >= fw {
                255
            } else {
                dn.round().clamp(0.0, 255.0) as u8
            }
        })
        .collect()
}

/// The side of a square image of `len` pixels.
fn side_of(len: usize) -> usize {
    let n = (len as f64).sqrt().round() as usize;
    assert_eq!(n * n, len, "images are square");
    n
}

/// Column blooming: of the charge above full well, the fraction `spill` escapes the anti-blooming drain and
/// spreads half up and half down the column into pixels with room; the rest (and what leaves the array) is lost.
pub fn bloom(e: &mut [f64], fw: f64, spill: f64) {
    let n = side_of(e.len());
    let mut excess = vec![0f64; n];
    for col in 0..n {
        excess.fill(0.0);
        let mut any = false;
        for (row, ex) in excess.iter_mut().enumerate() {
            let v = &mut e[row * n + col];
            if *v > fw {
                *ex = (*v - fw) * spill;
                *v = fw;
                any = true;
            }
        }
        if !any {
            continue;
        }
        // The carried charge halves with every pixel it crosses (drained), so spill stays local.
        let mut carry = 0.0;
        for (row, ex) in excess.iter().enumerate() {
            carry = carry * BLOOM_DECAY + ex / 2.0;
            let v = &mut e[row * n + col];
            let take = (fw - *v).min(carry);
            *v += take;
            carry -= take;
        }
        carry = 0.0;
        for row in (0..n).rev() {
            carry = carry * BLOOM_DECAY + excess[row] / 2.0;
            let v = &mut e[row * n + col];
            let take = (fw - *v).min(carry);
            *v += take;
            carry -= take;
        }
    }
}

/// Apply the microbolometer: optical blur (3×3 binomial), NETD noise, 14-bit counts.
pub fn tir_sensor<R: Rng>(rad: &[f32], s: &TirSensor, planck: &PlanckLut, rng: &mut R) -> Vec<u16> {
    let sigma = s.netd_k * (planck.radiance(300.5) - planck.radiance(299.5));
    let gain = (16383.0 - 256.0 - s.offset_counts) / planck.radiance(s.t_max_k);
    let w = [1.0, 2.0, 1.0];
    let n = side_of(rad.len());
    let at = |r: isize, c: isize| {
        let r = r.clamp(0, n as isize - 1) as usize;
        let c = c.clamp(0, n as isize - 1) as usize;
        rad[r * n + c] as f64
    };
    let mut out = vec![0u16; n * n];
    for row in 0..n as isize {
        for col in 0..n as isize {
            let mut acc = 0.0;
            for (dr, wr) in w.iter().enumerate() {
                for (dc, wc) in w.iter().enumerate() {
                    acc += wr * wc * at(row + dr as isize - 1, col + dc as isize - 1);
                }
            }
            let z: f64 = rng.sample(StandardNormal);
            let c = s.offset_counts + gain * (acc / 16.0 + sigma * z);
            out[row as usize * n + col as usize] = c.round().clamp(0.0, 16383.0) as u16;
        }
    }
    out
}

/// Counts per unit radiance and the radiance noise σ of the microbolometer (for tests and docs).
pub fn tir_gain_sigma(s: &TirSensor, planck: &PlanckLut) -> (f64, f64) {
    let sigma = s.netd_k * (planck.radiance(300.5) - planck.radiance(299.5));
    (
        (16383.0 - 256.0 - s.offset_counts) / planck.radiance(s.t_max_k),
        sigma,
    )
}

/// Draw a standard normal (helper shared with the LRF model).
pub fn normal<R: Rng>(rng: &mut R) -> f64 {
    rng.sample(StandardNormal)
}

/// Draw a uniform in `[a, b)`.
pub fn uniform<R: Rng>(rng: &mut R, a: f64, b: f64) -> f64 {
    a + (b - a) * rng.random::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{IMG, NPIX};
    use rand::SeedableRng;

    #[test]
    fn gap_coverage_box_filter() {
        // Sharp sampling inside and outside a gap, mean coverage g/p for a footprint of whole periods.
        assert_eq!(gap_coverage(0.005, 0.0, 0.1, 0.01), 1.0);
        assert_eq!(gap_coverage(0.05, 0.0, 0.1, 0.01), 0.0);
        assert!((gap_coverage(0.37, 0.3, 0.1, 0.01) - 0.1).abs() < 1e-12);
        assert!((gap_coverage(0.005, 0.004, 0.1, 0.01) - 1.0).abs() < 1e-12);
        assert!((gap_coverage(0.01, 0.004, 0.1, 0.01) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn blooming_spills_locally_symmetrically_within_the_column() {
        let mut e = vec![0.0; NPIX];
        e[64 * IMG + 10] = 41.0 * 1000.0;
        bloom(&mut e, 1000.0, 0.1);
        let col: Vec<f64> = (0..IMG).map(|r| e[r * IMG + 10]).collect();
        // 10 % of the 40 000 e⁻ excess spills, halving per pixel: 1000 + 500·(decayed) … stays within a few rows.
        let total: f64 = col.iter().sum();
        assert!(total > 1000.0 && total <= 5000.0 + 1e-9, "total {total}");
        assert_eq!(col[64], 1000.0);
        assert!(col[63] == 1000.0 && col[65] == 1000.0, "{:?}", &col[58..71]);
        assert!(col[54] == 0.0 && col[74] == 0.0);
        // Symmetric spill up and down.
        assert!((col[62] - col[66]).abs() < 1e-9);
        assert!(e
            .iter()
            .enumerate()
            .all(|(i, &v)| i % IMG == 10 || v == 0.0));
    }

    #[test]
    fn bright_field_saturates_at_255_and_scales_linearly() {
        let s = VisibleSensor::new(1361.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let l_half = 0.5 * s.full_well / s.k_nominal;
        let half = visible_sensor(&vec![l_half as f32; NPIX], s.k_nominal, &s, &mut rng);
        let m = half.iter().map(|&v| v as f64).sum::<f64>() / NPIX as f64;
        let want = s.black_dn + 0.5 * (255.0 - s.black_dn);
        assert!((m - want).abs() < 0.2, "half-well mean {m} vs {want}");
        assert!(half.iter().all(|&v| v < 255));
        let over = visible_sensor(
            &vec![(2.0 * l_half) as f32; NPIX],
            s.k_nominal * 1.1,
            &s,
            &mut rng,
        );
        assert!(over.iter().all(|&v| v == 255));
    }

    #[test]
    fn dark_frame_has_read_noise_floor() {
        let s = VisibleSensor::new(1361.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let img = visible_sensor(&vec![0.0; NPIX], s.k_nominal, &s, &mut rng);
        let m = img.iter().map(|&v| v as f64).sum::<f64>() / NPIX as f64;
        let sd = (img.iter().map(|&v| (v as f64 - m).powi(2)).sum::<f64>() / NPIX as f64).sqrt();
        assert!((m - s.black_dn).abs() < 0.05, "mean {m}");
        assert!(
            (sd - s.noise_floor_dn()).abs() < 0.1,
            "sd {sd} vs {}",
            s.noise_floor_dn()
        );
    }
}
