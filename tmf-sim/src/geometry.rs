//! Tango geometry: a convex body (corners 0–7), a solar-cell top face and three thin cylindrical appendages
//! ending at keypoints 8–10, with ray casting in the camera frame.

use nalgebra::{UnitQuaternion, Vector3};

/// The keypoint file, embedded so the data and the generator can never disagree.
pub const KEYPOINTS_CSV: &str = include_str!("../data/tango_keypoints.csv");

/// Radius of the appendage cylinders (m).
pub const APPENDAGE_RADIUS: f64 = 0.015;

/// Number of thermal/texture patches along each edge of a body face.
pub const FACE_GRID: usize = 4;

/// Number of body faces (top, bottom, x−, x+, y−, y+).
pub const N_FACES: usize = 6;

/// Number of appendages.
pub const N_APPENDAGES: usize = 3;

/// Number of surface elements (body patches plus one per appendage).
pub const N_ELEMENTS: usize = N_FACES * FACE_GRID * FACE_GRID + N_APPENDAGES;

/// Index of the top (solar-cell) face.
pub const FACE_TOP: usize = 0;

/// Pose of the target: `p_C = R p_B + t` (rotation body→camera, body origin in the camera frame).
pub type Pose = (UnitQuaternion<f64>, Vector3<f64>);

/// The optical/thermal material class of a surface.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Material {
    /// Multi-layer insulation foil on the body sides and bottom.
    Mli,
    /// Solar cells under cover glass on the top face.
    SolarCell,
    /// Polished aluminium appendages.
    Aluminium,
}

/// Which part of the target a ray hit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    /// Body face `0..6` (see [`FACE_TOP`]).
    Face(usize),
    /// Appendage `0..3`, ending at keypoint `8 + i`.
    Appendage(usize),
}

/// A ray–surface intersection, in the body frame.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Distance along the (unit) ray direction, metres.
    pub dist: f64,
    /// Part hit.
    pub part: Part,
    /// Outward unit normal at the hit point, body frame.
    pub normal: Vector3<f64>,
    /// Hit point, body frame.
    pub point: Vector3<f64>,
}

#[derive(Clone, Debug)]
struct Plane {
    n: Vector3<f64>,
    d: f64,
    /// Patch parametrisation: origin corner and the two edge vectors.
    o: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
}

/// A finite cylinder from `a` (on the body surface) to `b` (keypoint tip).
#[derive(Clone, Debug)]
pub struct Appendage {
    /// Attachment point on the body surface (body frame).
    pub a: Vector3<f64>,
    /// Tip: keypoint 8, 9 or 10 (body frame).
    pub b: Vector3<f64>,
    axis: Vector3<f64>,
    len: f64,
}

/// The Tango target model.
#[derive(Clone, Debug)]
pub struct Tango {
    keypoints: Vec<Vector3<f64>>,
    planes: Vec<Plane>,
    appendages: Vec<Appendage>,
    centroid: Vector3<f64>,
    bound_c: Vector3<f64>,
    bound_r: f64,
}

/// Corner indices of each face, ordered around the face (top, bottom, x−, x+, y−, y+).
const FACES: [[usize; 4]; N_FACES] = [
    [0, 1, 2, 3],
    [4, 5, 6, 7],
    [0, 1, 5, 4],
    [3, 2, 6, 7],
    [0, 3, 7, 4],
    [1, 2, 6, 5],
];

/// Parse the keypoint CSV (comment lines start with `#`, then a header `index,x,y,z`).
pub fn parse_keypoints(csv: &str) -> anyhow::Result<Vec<Vector3<f64>>> {
    let mut pts = Vec::new();
    for line in csv.lines() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with("index") {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        anyhow::ensure!(
            f.len() == 4,
            "keypoint line {line:?} does not have 4 fields"
        );
        let idx: usize = f[0].trim().parse()?;
        anyhow::ensure!(idx == pts.len(), "keypoint index {idx} out of order");
        let v: Vec<f64> = f[1..]
            .iter()
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()?;
        pts.push(Vector3::new(v[0], v[1], v[2]));
    }
    anyhow::ensure!(
        pts.len() == 11,
        "expected 11 keypoints, found {}",
        pts.len()
    );
    Ok(pts)
}

impl Default for Tango {
    fn default() -> Self {
        Self::new()
    }
}

impl Tango {
    /// Build the model from the embedded keypoint file.
    pub fn new() -> Self {
        // The embedded file is part of the crate and covered by tests, so a parse failure is a build defect.
        let kp = parse_keypoints(KEYPOINTS_CSV).expect("embedded keypoint file is valid");
        Self::from_keypoints(kp)
    }

    fn from_keypoints(kp: Vec<Vector3<f64>>) -> Self {
        let interior = kp[..8].iter().sum::<Vector3<f64>>() / 8.0;
        let planes: Vec<Plane> = FACES
            .iter()
            .map(|f| {
                let (p0, p1, p3) = (kp[f[0]], kp[f[1]], kp[f[3]]);
                let mut n = (p1 - p0).cross(&(kp[f[2]] - p0)).normalize();
                if n.dot(&(interior - p0)) > 0.0 {
                    n = -n;
                }
                // Second patch axis orthogonalised against the first, so (s, t) cover the trapezoids evenly.
                let e1 = p1 - p0;
                let e2 = (p3 - p0) - e1 * ((p3 - p0).dot(&e1) / e1.norm_squared());
                Plane {
                    n,
                    d: n.dot(&p0),
                    o: p0,
                    e1,
                    e2,
                }
            })
            .collect();
        let mut tango = Tango {
            keypoints: kp.clone(),
            planes,
            appendages: Vec::new(),
            centroid: Vector3::zeros(),
            bound_c: Vector3::zeros(),
            bound_r: 0.0,
        };
        // Attachment: the body-surface point at the tip's height with x and y clamped into the body's cross-section
        // there, i.e. the appendage leaves the nearest side wall horizontally-ish (the reconstruction has no roots).
        for tip in &kp[8..11] {
            let (ylo, yhi) = tango.y_bounds(tip.z);
            let a = Vector3::new(tip.x.clamp(-0.37, 0.37), tip.y.clamp(ylo, yhi), tip.z);
            let ax = tip - a;
            let len = ax.norm();
            tango.appendages.push(Appendage {
                a,
                b: *tip,
                axis: ax / len,
                len,
            });
        }
        tango.centroid = tango.body_volume_centroid();
        tango.bound_c = tango.centroid;
        let r = kp
            .iter()
            .map(|p| (p - tango.centroid).norm())
            .fold(0.0, f64::max);
        tango.bound_r = r + APPENDAGE_RADIUS + 1e-6;
        tango
    }

    /// Body cross-section in y at height z (the y± side walls are inclined; x walls are vertical at ±0.37 m).
    fn y_bounds(&self, z: f64) -> (f64, f64) {
        let kp = &self.keypoints;
        let h = kp[0].z - kp[4].z;
        let s = ((z - kp[4].z) / h).clamp(0.0, 1.0);
        let ylo = kp[4].y + (kp[0].y - kp[4].y) * s;
        let yhi = kp[5].y + (kp[1].y - kp[5].y) * s;
        (ylo, yhi)
    }

    /// Volume centroid of the body prism, in closed form: the cross-section at height z is a rectangle of
    /// constant x-extent and linearly varying y-extent, so area and mean y are linear in z. The appendages
    /// (≈ 0.1 % of the volume) are excluded; including them would move c_B by well under 1 mm.
    fn body_volume_centroid(&self) -> Vector3<f64> {
        let kp = &self.keypoints;
        let h = kp[0].z - kp[4].z;
        let (ylo0, yhi0) = self.y_bounds(kp[4].z);
        let (ylo1, yhi1) = self.y_bounds(kp[0].z);
        let (w0, w1) = (yhi0 - ylo0, yhi1 - ylo1);
        let (m0, m1) = ((yhi0 + ylo0) / 2.0, (yhi1 + ylo1) / 2.0);
        // ∫ w(s) ds, ∫ s w(s) ds, ∫ w(s) m(s) ds over s ∈ [0,1] with w, m linear.
        let iw = (w0 + w1) / 2.0;
        let isw = w0 / 6.0 + w1 / 3.0;
        let iwm = w0 * m0 / 3.0 + (w0 * m1 + w1 * m0) / 6.0 + w1 * m1 / 3.0;
        let xc = (kp[0].x + kp[3].x) / 2.0;
        Vector3::new(xc, iwm / iw, kp[4].z + h * isw / iw)
    }

    /// Geometric centroid `c_B` (body frame): the volume centroid of the body prism (see README).
    pub fn centroid_body(&self) -> Vector3<f64> {
        self.centroid
    }

    /// The 11 keypoints in the body frame (0–3 top corners, 4–7 bottom corners, 8–10 appendage tips).
    pub fn keypoints_body(&self) -> &[Vector3<f64>] {
        &self.keypoints
    }

    /// The appendage cylinders.
    pub fn appendages(&self) -> &[Appendage] {
        &self.appendages
    }

    /// Outward unit normal of body face `i`.
    pub fn face_normal(&self, i: usize) -> Vector3<f64> {
        self.planes[i].n
    }

    /// Bounding sphere (centre, radius) in the body frame.
    pub fn bounding_sphere(&self) -> (Vector3<f64>, f64) {
        (self.bound_c, self.bound_r)
    }

    /// True when `p` (body frame) is inside the body prism.
    pub fn inside_body(&self, p: &Vector3<f64>) -> bool {
        self.planes.iter().all(|pl| pl.n.dot(p) <= pl.d)
    }

    /// Material of a part.
    pub fn material(part: Part) -> Material {
        match part {
            Part::Face(FACE_TOP) => Material::SolarCell,
            Part::Face(_) => Material::Mli,
            Part::Appendage(_) => Material::Aluminium,
        }
    }

    /// Surface-element index (thermal node / texture patch) of a hit.
    pub fn element(&self, hit: &Hit) -> usize {
        match hit.part {
            Part::Face(f) => {
                let (s, t) = self.face_uv(f, &hit.point);
                let g = FACE_GRID as f64;
                let i = ((s * g) as usize).min(FACE_GRID - 1);
                let j = ((t * g) as usize).min(FACE_GRID - 1);
                f * FACE_GRID * FACE_GRID + i * FACE_GRID + j
            }
            Part::Appendage(k) => N_FACES * FACE_GRID * FACE_GRID + k,
        }
    }

    /// Face-local coordinates in `[0,1]²` along the face's two edges from its first corner.
    pub fn face_uv(&self, f: usize, p: &Vector3<f64>) -> (f64, f64) {
        let pl = &self.planes[f];
        let r = p - pl.o;
        let s = r.dot(&pl.e1) / pl.e1.norm_squared();
        let t = r.dot(&pl.e2) / pl.e2.norm_squared();
        (s.clamp(0.0, 1.0), t.clamp(0.0, 1.0))
    }

    /// Closest intersection of a body-frame ray (unit `d`) with the target, beyond `tmin`.
    pub fn intersect_body_frame(
        &self,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        tmin: f64,
    ) -> Option<Hit> {
        // Cheap bounding-sphere reject first: most background pixels stop here.
        let oc = o - self.bound_c;
        let b = oc.dot(d);
        let c = oc.norm_squared() - self.bound_r * self.bound_r;
        if c > 0.0 && (b > 0.0 || b * b < c) {
            return None;
        }
        let mut best: Option<Hit> = self.intersect_hull(o, d, tmin);
        for k in 0..N_APPENDAGES {
            let lim = best.map_or(f64::INFINITY, |h| h.dist);
            if let Some(h) = self.intersect_appendage(k, o, d, tmin, lim) {
                best = Some(h);
            }
        }
        best
    }

    /// True when anything of the target blocks the ray beyond `tmin` (shadow rays). `from` is the part the ray
    /// starts on: the body is convex, so it cannot shadow its own faces, nor can a cylinder its own lit side.
    pub fn occluded_body_frame(
        &self,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        tmin: f64,
        from: Part,
    ) -> bool {
        let hull = !matches!(from, Part::Face(_)) && self.intersect_hull(o, d, tmin).is_some();
        hull || (0..N_APPENDAGES).any(|k| {
            from != Part::Appendage(k)
                && self
                    .intersect_appendage(k, o, d, tmin, f64::INFINITY)
                    .is_some()
        })
    }

    fn intersect_hull(&self, o: &Vector3<f64>, d: &Vector3<f64>, tmin: f64) -> Option<Hit> {
        let mut t0 = f64::NEG_INFINITY;
        let mut t1 = f64::INFINITY;
        let mut face = 0;
        for (i, pl) in self.planes.iter().enumerate() {
            let den = pl.n.dot(d);
            let num = pl.d - pl.n.dot(o);
            if den.abs() < 1e-15 {
                if num < 0.0 {
                    return None;
                }
                continue;
            }
            let t = num / den;
            if den < 0.0 {
                if t > t0 {
                    t0 = t;
                    face = i;
                }
            } else if t < t1 {
                t1 = t;
            }
            if t0 > t1 {
                return None;
            }
        }
        if t0 <= tmin || t0 > t1 {
            return None;
        }
        let p = o + d * t0;
        Some(Hit {
            dist: t0,
            part: Part::Face(face),
            normal: self.planes[face].n,
            point: p,
        })
    }

    fn intersect_appendage(
        &self,
        k: usize,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        tmin: f64,
        tmax: f64,
    ) -> Option<Hit> {
        let ap = &self.appendages[k];
        let r = APPENDAGE_RADIUS;
        let w = o - ap.a;
        let dax = d.dot(&ap.axis);
        let wax = w.dot(&ap.axis);
        let dp = d - ap.axis * dax;
        let wp = w - ap.axis * wax;
        let a = dp.norm_squared();
        let mut best: Option<Hit> = None;
        if a > 1e-18 {
            let b = dp.dot(&wp);
            let c = wp.norm_squared() - r * r;
            let disc = b * b - a * c;
            if disc >= 0.0 {
                let sq = disc.sqrt();
                for t in [(-b - sq) / a, (-b + sq) / a] {
                    if t > tmin && t < tmax {
                        let s = wax + t * dax;
                        if (0.0..=ap.len).contains(&s) {
                            let p = o + d * t;
                            let n = (wp + dp * t).normalize();
                            best = Some(Hit {
                                dist: t,
                                part: Part::Appendage(k),
                                normal: n,
                                point: p,
                            });
                            break;
                        }
                    }
                }
            }
        }
        // Tip cap (the root cap lies inside the body).
        if dax.abs() > 1e-15 {
            let t = (ap.len - wax) / dax;
            let lim = best.map_or(tmax, |h| h.dist);
            if t > tmin && t < lim {
                let p = o + d * t;
                if (p - ap.b).norm_squared() <= r * r {
                    best = Some(Hit {
                        dist: t,
                        part: Part::Appendage(k),
                        normal: ap.axis,
                        point: p,
                    });
                }
            }
        }
        best
    }

    /// Distance (m) from `origin_c` along `dir_c` (camera frame; need not be unit) to the first surface of the
    /// target at `pose`, or `None` when the ray misses.
    pub fn ray_hit(
        &self,
        origin_c: &Vector3<f64>,
        dir_c: &Vector3<f64>,
        pose: &Pose,
    ) -> Option<f64> {
        let (q, t) = pose;
        let n = dir_c.norm();
        if !(n.is_finite() && n > 0.0) {
            return None;
        }
        let ob = q.inverse_transform_vector(&(origin_c - t));
        let db = q.inverse_transform_vector(&(dir_c / n));
        self.intersect_body_frame(&ob, &db, 1e-9).map(|h| h.dist)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    #[test]
    fn keypoints_parse_and_corners_are_on_hull_faces() {
        let t = Tango::new();
        assert_eq!(t.keypoints_body().len(), 11);
        for (i, f) in FACES.iter().enumerate() {
            for &c in f {
                let p = t.keypoints_body()[c];
                assert!(
                    (t.planes[i].n.dot(&p) - t.planes[i].d).abs() < 1e-9,
                    "corner {c} off face {i}"
                );
            }
        }
        for p in &t.keypoints_body()[..8] {
            assert!(t.planes.iter().all(|pl| pl.n.dot(p) <= pl.d + 1e-9));
        }
        // Top face normal is +z and carries the solar cells.
        assert!((t.face_normal(FACE_TOP) - Vector3::z()).norm() < 1e-12);
        assert_eq!(Tango::material(Part::Face(FACE_TOP)), Material::SolarCell);
    }

    #[test]
    fn centroid_matches_monte_carlo() {
        let t = Tango::new();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut acc = Vector3::zeros();
        let mut n = 0usize;
        for _ in 0..400_000 {
            let p = Vector3::new(
                rng.random_range(-0.37..0.37),
                rng.random_range(-0.385..0.385),
                rng.random_range(0.0..0.3215),
            );
            if t.inside_body(&p) {
                acc += p;
                n += 1;
            }
        }
        let mc = acc / n as f64;
        let c = t.centroid_body();
        assert!((mc - c).norm() < 2e-3, "closed form {c:?} vs MC {mc:?}");
        // Bottom is narrower and shifted towards +y, so the centroid sits above mid-height and at y > 0.
        assert!(c.z > 0.3215 / 2.0 && c.y > 0.0 && c.x.abs() < 1e-12);
    }

    #[test]
    fn ray_hits_top_face_and_appendage_and_misses() {
        let t = Tango::new();
        // Camera 5 m above the top face looking down (-z_B): R maps B→C with +z_C = -z_B.
        let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let tr = Vector3::new(0.0, 0.0, 5.0 + 0.3215);
        let pose = (q, tr);
        let r = t.ray_hit(&Vector3::zeros(), &Vector3::z(), &pose).unwrap();
        assert!((r - 5.0).abs() < 1e-9, "range {r}");
        // A ray through the tip of appendage 0 hits it (just before the tip) rather than missing.
        let tip_c = q * t.keypoints_body()[8] + tr;
        let mid_c = q * ((t.appendages()[0].a + t.appendages()[0].b) / 2.0) + tr;
        let r2 = t.ray_hit(&Vector3::zeros(), &mid_c, &pose).unwrap();
        assert!(
            (r2 - (mid_c.norm() - APPENDAGE_RADIUS)).abs() < 2e-3,
            "{r2} vs {}",
            mid_c.norm()
        );
        assert!(t
            .ray_hit(
                &Vector3::zeros(),
                &(tip_c + Vector3::new(-0.2, -0.2, 0.0)),
                &pose
            )
            .is_none());
        assert!(t
            .ray_hit(&Vector3::zeros(), &Vector3::new(1.0, 0.0, 1.0), &pose)
            .is_none());
    }

    #[test]
    fn elements_cover_all_patches() {
        let t = Tango::new();
        let mut seen = [false; N_ELEMENTS];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        for _ in 0..20_000 {
            let dir = Vector3::new(
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
            )
            .normalize();
            let o = t.centroid_body() + dir * 3.0;
            let aim = Vector3::new(
                rng.random_range(-0.6..0.6),
                rng.random_range(-0.6..0.6),
                rng.random_range(0.0..0.33),
            );
            if let Some(h) = t.intersect_body_frame(&o, &(aim - o).normalize(), 0.0) {
                seen[t.element(&h)] = true;
            }
        }
        let missing: Vec<usize> = (0..N_ELEMENTS).filter(|&e| !seen[e]).collect();
        assert!(missing.is_empty(), "never hit: {missing:?}");
    }
}
