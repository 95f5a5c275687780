//! Quarter-turn views of the crop (`tmf_nostd::views`), both precisions, on the crops the shipped
//! pipelines cut from simulator sensor frames: one view is the single pass bit for bit; the crop
//! buffers come back as they went in; and the combined estimate is what an independent f64
//! combination of the single passes on host-turned crops gives.

use nalgebra::{Quaternion, UnitQuaternion};
use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_nostd::crop::CropWindow;
use tmf_nostd::int8::crop::{Int8CropModel, Int8CropRunState};
use tmf_nostd::pipeline::{Int8Pipeline, Int8PipelineState, Pipeline, PipelineState, SensorFrame};
use tmf_nostd::pnp::{solve, PinholeCamera, BODY_Z_SYMMETRY};
use tmf_nostd::views::{CropImages, Views};
use tmf_nostd::{CropEstimate, CropModel, CropRunState, Frame, IMAGE, PIXELS};
use tmf_sim::{CaseSel, Config, Simulator};

fn blob(path: &str) -> AlignedBytes {
    AlignedBytes::read(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(path)).unwrap()
}

/// A crop as the pipeline cut it, its window and the range the pose network was given.
struct Crop {
    visible: Box<[u8; PIXELS]>,
    thermal: Box<[u16; PIXELS]>,
    window: CropWindow,
    range_m: Option<f32>,
}

/// The crops the shipped f32 pipeline cuts from sensor frames of each lighting case.
fn crops() -> Vec<Crop> {
    let (loc, pose) = (blob("weights/tmf-net-s.f32.postcard"), blob("weights/tmf-net-s-crop.f32.postcard"));
    let pipeline = Pipeline::new_checked(loc.as_bytes(), pose.as_bytes()).unwrap();
    let mut out = Vec::new();
    for case in [CaseSel::A, CaseSel::B, CaseSel::C] {
        let sim = Simulator::new(Config::new(case));
        for i in 0..3 {
            let f = sim.sensor_frame(777, i);
            let range_m = f.labels.range_valid.then_some(f.labels.range_m);
            let frame = SensorFrame { visible: f.visible.as_slice().try_into().unwrap(), thermal: f.thermal.as_slice().try_into().unwrap(), range_m };
            let mut state = Box::new(PipelineState::new());
            let e = pipeline.infer(&mut state, &frame);
            let (v, t) = state.crops();
            out.push(Crop { visible: Box::new(*v), thermal: Box::new(*t), window: e.window, range_m: range_m.filter(|_| e.pose.flags.range_used) });
        }
    }
    out
}

/// `torch.rot90(image, turns, (-2, -1))`, written out: row `i`, column `j` of one turn is row `j`,
/// column `IMAGE − 1 − i` of the image.
fn turned<T: Copy>(image: &[T; PIXELS], turns: usize) -> Box<[T; PIXELS]> {
    let mut out = Box::new(*image);
    for _ in 0..turns {
        let prev = out.clone();
        for i in 0..IMAGE {
            for j in 0..IMAGE {
                out[i * IMAGE + j] = prev[j * IMAGE + IMAGE - 1 - i];
            }
        }
    }
    out
}

fn symmetry(k: usize) -> UnitQuaternion<f64> {
    let [w, x, y, z] = BODY_Z_SYMMETRY[k];
    UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z).cast())
}

/// The combination of `views` single-pass estimates (each on the crop turned by its quarter turns,
/// decoded here from its raw heads), in f64: the rotation (in view 0's labelling, the chosen
/// symmetry undone) and the summed tie-break log-probabilities.
fn reference(single: &[(CropEstimate, usize)], camera: &PinholeCamera) -> (UnitQuaternion<f64>, u8, [f64; 4]) {
    let mut solved = Vec::new();
    for (e, turns) in single {
        let mut px = [[0.0f32; 2]; 11];
        for (p, uv) in px.iter_mut().zip(e.raw.keypoints.chunks_exact(2)) {
            // Crop pixels as the crate's decode makes them (f32), so that the solves see the same points.
            let (mut x, mut y) = (64.0f32 + 64.0 * uv[0], 64.0f32 + 64.0 * uv[1]);
            // Undo one turn's (x, y) → (y, 128 − x), `turns` times.
            for _ in 0..*turns {
                (x, y) = (128.0 - y, x);
            }
            *p = [x, y];
        }
        let pose = solve(&px, camera);
        let lse = e.raw.tie_break.iter().map(|&v| f64::from(v).exp()).sum::<f64>().ln();
        solved.push((pose, e.raw.tie_break.map(|v| f64::from(v) - lse)));
    }
    let anchor: UnitQuaternion<f64> = solved.iter().find(|s| s.0.valid).unwrap().0.rotation.cast();
    let (mut sum, mut log_p) = (Quaternion::new(0.0, 0.0, 0.0, 0.0), [0.0f64; 4]);
    for (pose, lp) in solved.iter().filter(|s| s.0.valid) {
        let r: UnitQuaternion<f64> = pose.rotation.cast();
        let m = (0..4).max_by(|&a, &b| (anchor * symmetry(a)).coords.dot(&r.coords).abs().total_cmp(&(anchor * symmetry(b)).coords.dot(&r.coords).abs())).unwrap();
        let aligned = (r * symmetry(m).inverse()).into_inner();
        sum += if aligned.coords.dot(&anchor.coords) < 0.0 { -aligned } else { aligned };
        for (k, o) in log_p.iter_mut().enumerate() {
            *o += lp[(k + m) % 4];
        }
    }
    let k = (0..4).fold(0, |best, k| if log_p[k] > log_p[best] { k } else { best });
    (UnitQuaternion::new_normalize(sum) * symmetry(k).inverse(), k as u8, log_p)
}

/// Check one precision's `infer` (single pass) and `views` (the combined passes) on every crop.
fn check(infer: impl Fn(&Frame<'_>, &CropWindow) -> CropEstimate, views: impl Fn(CropImages<'_>, Option<f32>, &PinholeCamera, Views) -> CropEstimate) {
    let (mut agreed, mut on_hull) = (0, 0);
    let tango = tmf_sim::geometry::Tango::new();
    for c in crops() {
        let camera = PinholeCamera::crop(&c.window, IMAGE as u32);
        let one = infer(&Frame { visible: &c.visible, thermal: &c.thermal, range_m: c.range_m }, &c.window);
        let (mut v, mut t) = (c.visible.clone(), c.thermal.clone());
        assert_eq!(views(CropImages { visible: &mut v, thermal: &mut t }, c.range_m, &camera, Views::One), one, "one view is the single pass");
        for n in [Views::Two, Views::Four] {
            let est = views(CropImages { visible: &mut v, thermal: &mut t }, c.range_m, &camera, n);
            assert!(v == c.visible && t == c.thermal, "{n:?}: the crop comes back as it went in");
            assert!(est.finite_or_flagged());
            let single: Vec<(CropEstimate, usize)> = (0..n.count())
                .map(|i| {
                    let turns = i * 4 / n.count();
                    let (tv, tt) = (turned(&c.visible, turns), turned(&c.thermal, turns));
                    (infer(&Frame { visible: &tv, thermal: &tt, range_m: c.range_m }, &c.window), turns)
                })
                .collect();
            let (rotation, k, log_p) = reference(&single, &camera);
            assert_eq!(est.raw.keypoints, one.raw.keypoints, "view 0's keypoints are the single pass's");
            for (a, b) in est.raw.tie_break.iter().zip(log_p) {
                assert!((f64::from(*a) - b).abs() < 1e-4, "{n:?}: tie-break {:?} vs {log_p:?}", est.raw.tie_break);
            }
            assert_eq!(est.symmetry, k, "{n:?}");
            let angle = est.rotation.cast::<f64>().angle_to(&rotation);
            assert!(angle < 1e-4, "{n:?}: rotation {angle} rad from the reference");
            let depths: Vec<f32> = single.iter().filter_map(|(e, _)| e.raw.depth).collect();
            if let Some(d) = est.raw.depth {
                assert!((d - depths.iter().sum::<f32>() / depths.len() as f32).abs() < 1e-5);
            }
            if let Some(r) = c.range_m {
                // The simulator's own geometry (the body's hull and its appendages) at the estimated
                // pose returns the range along the boresight, or the hull missed there and the
                // depth is the range plus the mean offset.
                let pose = (est.rotation.cast::<f64>(), est.translation_m.cast::<f64>());
                match tango.ray_hit(&nalgebra::Vector3::zeros(), &nalgebra::Vector3::z(), &pose) {
                    Some(h) if (h - f64::from(r)).abs() < 1e-3 * f64::from(r) => on_hull += 1,
                    _ => assert!((est.centroid_m.z - r - tmf_nostd::pipeline_geometry::LRF_CENTROID_OFFSET_M).abs() < 1e-4, "{n:?}: {:?}", est.centroid_m),
                }
            }
            agreed += usize::from(est.symmetry == one.symmetry);
        }
    }
    assert!(agreed > 0 && on_hull > 0, "{agreed} {on_hull}");
}

#[test]
fn f32_views_are_the_single_passes_combined() {
    let pose = blob("weights/tmf-net-s-crop.f32.postcard");
    let model = CropModel::new_checked(pose.as_bytes()).unwrap();
    let mut state = Box::new(CropRunState::new());
    let state = std::cell::RefCell::new(&mut state);
    check(|f, w| model.infer(&mut state.borrow_mut(), f, w), |c, r, cam, n| model.infer_views(&mut state.borrow_mut(), c, r, cam, n));
}

#[test]
fn int8_views_are_the_single_passes_combined() {
    let pose = blob("weights/tmf-net-s-crop.int8.postcard");
    let model = Int8CropModel::new_checked(pose.as_bytes()).unwrap();
    let mut state = Box::new(Int8CropRunState::new());
    let state = std::cell::RefCell::new(&mut state);
    check(|f, w| model.infer(&mut state.borrow_mut(), f, w), |c, r, cam, n| model.infer_views(&mut state.borrow_mut(), c, r, cam, n));
}

#[test]
fn the_pipelines_views_leave_the_crop_and_the_locator_as_one_view() {
    let sim = Simulator::new(Config::new(CaseSel::A));
    let f = sim.sensor_frame(777, 5);
    let frame = SensorFrame { visible: f.visible.as_slice().try_into().unwrap(), thermal: f.thermal.as_slice().try_into().unwrap(), range_m: Some(f.labels.range_m) };
    let (loc, pose) = (blob("weights/tmf-net-s.f32.postcard"), blob("weights/tmf-net-s-crop.f32.postcard"));
    let p = Pipeline::new_checked(loc.as_bytes(), pose.as_bytes()).unwrap();
    assert_eq!(p.views(), Views::One);
    let (mut s1, mut s4) = (Box::new(PipelineState::new()), Box::new(PipelineState::new()));
    let (e1, e4) = (p.infer(&mut s1, &frame), p.with_views(Views::Four).infer(&mut s4, &frame));
    assert_eq!((e1.locator, e1.window, e1.range_sized), (e4.locator, e4.window, e4.range_sized));
    assert!(s1.crops() == s4.crops());
    assert_ne!(e1.pose, e4.pose);
    let (loc, pose) = (blob("weights/tmf-net-s.int8.postcard"), blob("weights/tmf-net-s-crop.int8.postcard"));
    let p = Int8Pipeline::new_checked(loc.as_bytes(), pose.as_bytes()).unwrap().with_views(Views::Two);
    assert_eq!(p.views(), Views::Two);
    let (mut s1, mut s2) = (Box::new(Int8PipelineState::new()), Box::new(Int8PipelineState::new()));
    let (e1, e2) = (p.with_views(Views::One).infer(&mut s1, &frame), p.infer(&mut s2, &frame));
    assert_eq!((e1.locator, e1.window), (e2.locator, e2.window));
    assert!(s1.crops() == s2.crops());
}
