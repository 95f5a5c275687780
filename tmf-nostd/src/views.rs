//! Several views of one crop: the crop pose network run on the crop turned in its plane by quarter
//! turns, and the answers combined into one estimate. The networks are trained with the crop and
//! its keypoint labels turned by random quarter turns, so each view is an answer of its own; their
//! errors are partly independent, so the combination is better than any one of them (measured in
//! `training/README.md`, "Quarter-turn views"), at the cost of one network pass per view.
//!
//! The crop is turned in place, in the caller's buffers, and is back as it came when the views are
//! done (the views' quarter turns add up to a whole turn).
//!
//! Combination, in view 0's labelling (each view's keypoints are turned back into the unturned
//! crop and solved on its camera alone):
//! - each view's rotation `R_v` is brought to the first valid view's, `R_a`, by the body symmetry
//!   `S_m` nearest to `R_aᵀ R_v`, and the aligned quaternions are averaged (sign-aligned, normalised);
//! - the tie-break's log-probabilities are summed over the views, each view's shifted by its `m`
//!   (its answer `R_v S_kᵀ = R_a S_(k−m)ᵀ` votes for `k − m`);
//! - the body origin is the mean of the views' (a labelling does not move it), the depth head's
//!   output their mean; the centroid's distance is then set as for one view
//!   ([`crate::CropModel::infer`]).
//!
//! Below: `crop_model` (one view's decode), `walk`, `pnp`. Above: `pipeline`, `track`.

use crate::config::{IMAGE, KEYPOINT_COUNT, KEYPOINT_OUT, PIXELS, TIE_BREAK_OUT};
use crate::crop_model::{first_max, forward_crop, keypoints_px, place};
use crate::output::{CropEstimate, Flags, KeypointHeads};
use crate::pnp::{body_symmetry, solve, KeypointPose, PinholeCamera};
use crate::walk::{encode, Frame, ThermalImage, VisibleImage, Walk};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// How many views of the crop the pose network sees: the crop itself, and turned by quarter turns.
///
/// ```
/// use tmf_nostd::views::Views;
/// assert_eq!(Views::default(), Views::One);
/// assert_eq!(Views::from_count(4), Some(Views::Four));
/// assert_eq!(Views::Four.count(), 4);
/// assert_eq!(Views::from_count(3), None);
/// ```
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Views {
    /// The crop as it is: one network pass.
    #[default]
    One,
    /// The crop and the crop turned by a half turn: two passes.
    Two,
    /// The crop turned by 0, 1, 2 and 3 quarter turns: four passes.
    Four,
}

impl Views {
    /// The number of network passes.
    pub const fn count(self) -> usize {
        match self {
            Views::One => 1,
            Views::Two => 2,
            Views::Four => 4,
        }
    }

    /// The views for a pass count of 1, 2 or 4; `None` otherwise.
    pub const fn from_count(n: usize) -> Option<Views> {
        match n {
            1 => Some(Views::One),
            2 => Some(Views::Two),
            4 => Some(Views::Four),
            _ => None,
        }
    }

    /// Quarter turns from one view to the next (the views' turns add up to a whole turn).
    const fn step(self) -> usize {
        4 / self.count()
    }
}

/// The crop a pose network reads, in buffers the views may turn (the caller's memory).
pub struct CropImages<'c> {
    /// The visible crop.
    pub visible: &'c mut VisibleImage,
    /// The thermal crop.
    pub thermal: &'c mut ThermalImage,
}

/// Turn a square `IMAGE × IMAGE` image by one quarter turn in place, as
/// `torch.rot90(image, 1, (-2, -1))` does: the pixel at row `i`, column `j` becomes the one that
/// was at row `j`, column `IMAGE − 1 − i`.
///
/// ```
/// use tmf_nostd::views::quarter_turn;
/// use tmf_nostd::{IMAGE, PIXELS};
/// let mut image = [0u8; PIXELS];
/// image[IMAGE - 1] = 1; // row 0, the last column
/// quarter_turn(&mut image);
/// assert_eq!(image[0], 1); // row 0, column 0
/// ```
pub fn quarter_turn<T: Copy>(image: &mut [T; PIXELS]) {
    const N: usize = IMAGE;
    let at = |r: usize, c: usize| r * N + c;
    for i in 0..N / 2 {
        for j in i..N - 1 - i {
            // One 4-cycle of positions: each receives the next one's pixel.
            let p = [
                at(i, j),
                at(j, N - 1 - i),
                at(N - 1 - i, N - 1 - j),
                at(N - 1 - j, i),
            ];
            for w in p.windows(2) {
                if let [a, b] = *w {
                    if a < PIXELS && b < PIXELS {
                        image.swap(a, b);
                    }
                }
            }
        }
    }
}

/// A crop-pixel point of a view turned by `turns` quarter turns back into the unturned crop (the
/// inverse of one turn's `(x, y) → (y, 128 − x)`, as the training's label turn).
fn unturn_px(p: [f32; 2], turns: usize) -> [f32; 2] {
    let n = IMAGE as f32;
    let mut p = p;
    for _ in 0..turns % 4 {
        p = [n - p[1], p[0]];
    }
    p
}

/// Run the crop pose network `w` (either precision) on the views of `crop`, whose pinhole camera is
/// `camera`, and combine them. `Views::One` is exactly the one-pass estimate.
pub(crate) fn forward_views<W: Walk<Heads = KeypointHeads>>(
    w: &W,
    state: &mut W::State,
    crop: CropImages<'_>,
    range_m: Option<f32>,
    camera: &PinholeCamera,
    views: Views,
) -> CropEstimate {
    let CropImages { visible, thermal } = crop;
    if views == Views::One {
        return forward_crop(
            w,
            state,
            &Frame {
                visible: &*visible,
                thermal: &*thermal,
                range_m,
            },
            camera,
            &mut (),
        );
    }
    several_views(w, state, visible, thermal, range_m, camera, views)
}

/// [`forward_views`] for two or four views. Out of line, so that the one-view path compiles as the
/// single pass does (on the Cortex-M7 the inlined form cost the one-view pipeline ~0.2 % more
/// instructions).
#[inline(never)]
fn several_views<W: Walk<Heads = KeypointHeads>>(
    w: &W,
    state: &mut W::State,
    visible: &mut VisibleImage,
    thermal: &mut ThermalImage,
    range_m: Option<f32>,
    camera: &PinholeCamera,
    views: Views,
) -> CropEstimate {
    let mut heads = [(NO_HEADS, 0usize); 4];
    let mut flags = None;
    let step = views.step();
    for (v, slot) in heads.iter_mut().take(views.count()).enumerate() {
        let (raw, f) = encode(
            w,
            state,
            &Frame {
                visible: &*visible,
                thermal: &*thermal,
                range_m,
            },
            &mut (),
        );
        flags.get_or_insert(f);
        *slot = (raw, v * step);
        for _ in 0..step {
            quarter_turn(visible);
            quarter_turn(thermal);
        }
    }
    let flags = flags.unwrap_or_default();
    combine(
        heads.get(..views.count()).unwrap_or(&[]),
        flags,
        camera,
        range_m.filter(|_| flags.range_used),
    )
}

/// `x − log Σ exp x`, with the maximum subtracted first (the tie-break's log-probabilities; the
/// tracker reads them too).
pub(crate) fn log_softmax(x: &[f32; TIE_BREAK_OUT]) -> [f32; TIE_BREAK_OUT] {
    let m = x.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
    let lse = m + libm::logf(x.iter().map(|&v| libm::expf(v - m)).sum::<f32>());
    x.map(|v| v - lse)
}

/// Heads before any view has run.
const NO_HEADS: KeypointHeads = KeypointHeads {
    keypoints: [0.0; KEYPOINT_OUT],
    tie_break: [0.0; TIE_BREAK_OUT],
    depth: None,
};

/// One view's solve, in the unturned crop.
struct Solved {
    keypoints_px: [[f32; 2]; KEYPOINT_COUNT],
    pose: KeypointPose,
    log_p: [f32; TIE_BREAK_OUT],
}

/// Combine the views' raw heads (each with the quarter turns its crop had) as the module says.
fn combine(
    heads: &[(KeypointHeads, usize)],
    flags: Flags,
    camera: &PinholeCamera,
    range_m: Option<f32>,
) -> CropEstimate {
    let solved = |(raw, turns): &(KeypointHeads, usize)| {
        let keypoints_px = keypoints_px(&raw.keypoints).map(|p| unturn_px(p, *turns));
        Solved {
            keypoints_px,
            pose: solve(&keypoints_px, camera),
            log_p: log_softmax(&raw.tie_break),
        }
    };
    let all: [Option<Solved>; 4] = core::array::from_fn(|i| heads.get(i).map(solved));
    let first = heads.first().map_or(NO_HEADS, |h| h.0);
    let Some(anchor) = all.iter().flatten().find(|s| s.pose.valid) else {
        // No view solved: the first view's estimate (its flags say the pose is invalid).
        return crate::crop_model::decode(first, flags, camera, range_m);
    };
    let q_a = anchor.pose.rotation;
    let (mut q_sum, mut t_sum, mut rms_sum) = (
        Quaternion::new(0.0, 0.0, 0.0, 0.0),
        Vector3::zeros(),
        0.0f32,
    );
    let (mut log_p, mut depth_sum, mut depths, mut n) =
        ([0.0f32; TIE_BREAK_OUT], 0.0f32, 0u32, 0u32);
    for (s, (raw, _)) in all.iter().zip(heads) {
        let Some(s) = s.as_ref().filter(|s| s.pose.valid) else {
            continue;
        };
        // The symmetry m with R_v ≈ R_a S_m.
        let mut m = 0usize;
        let mut best = f32::NEG_INFINITY;
        for k in 0..TIE_BREAK_OUT {
            let d = libm::fabsf((q_a * body_symmetry(k)).coords.dot(&s.pose.rotation.coords));
            if d > best {
                (best, m) = (d, k);
            }
        }
        let aligned = (s.pose.rotation * body_symmetry(m).inverse()).into_inner();
        q_sum += if aligned.coords.dot(&q_a.coords) < 0.0 {
            -aligned
        } else {
            aligned
        };
        for (k, o) in log_p.iter_mut().enumerate() {
            *o += s.log_p.get((k + m) % TIE_BREAK_OUT).copied().unwrap_or(0.0);
        }
        t_sum += s.pose.translation_m;
        rms_sum += s.pose.rms_px;
        if let Some(d) = raw.depth {
            depth_sum += d;
            depths += 1;
        }
        n += 1;
    }
    let nf = n.max(1) as f32;
    let rotation = UnitQuaternion::new_normalize(q_sum);
    let symmetry_k = first_max(&log_p);
    let pose = KeypointPose {
        rotation,
        translation_m: t_sum / nf,
        rms_px: rms_sum / nf,
        valid: true,
    }
    .undo_symmetry(usize::from(symmetry_k));
    let raw = KeypointHeads {
        keypoints: first.keypoints,
        tie_break: log_p,
        depth: (depths > 0).then(|| depth_sum / depths as f32),
    };
    let valid = pose
        .rotation
        .coords
        .iter()
        .chain(pose.translation_m.iter())
        .all(|v| v.is_finite());
    place(
        KeypointPose { valid, ..pose },
        raw,
        symmetry_k,
        anchor.keypoints_px,
        flags,
        camera,
        range_m,
    )
}

#[cfg(test)]
#[allow(clippy::indexing_slicing, clippy::unwrap_used)] // a test may panic: that is how it fails
mod tests {
    use super::*;

    #[test]
    fn four_quarter_turns_are_the_identity_and_one_is_rot90() {
        let mut image = [0u16; PIXELS];
        for (i, p) in image.iter_mut().enumerate() {
            *p = i as u16;
        }
        let orig = image;
        quarter_turn(&mut image);
        for i in 0..IMAGE {
            for j in 0..IMAGE {
                assert_eq!(
                    image[i * IMAGE + j],
                    orig[j * IMAGE + IMAGE - 1 - i],
                    "({i}, {j})"
                );
            }
        }
        for _ in 0..3 {
            quarter_turn(&mut image);
        }
        assert_eq!(image, orig);
    }

    use crate::crop::CropWindow;
    use crate::pipeline_geometry::CENTROID_BODY_M;
    use crate::pnp::TANGO_KEYPOINTS_M;

    /// Raw heads of a view turned by `turns` quarter turns whose keypoints are the exact ones of the
    /// body turned by `S_m` at pose (`q`, centroid `c`), and whose tie-break favours `vote` by `lead`.
    fn view(
        q: &UnitQuaternion<f32>,
        c: &Vector3<f32>,
        camera: &PinholeCamera,
        m: usize,
        turns: usize,
        vote: usize,
        lead: f32,
    ) -> (KeypointHeads, usize) {
        let qm = q * body_symmetry(m);
        let t = c - q * Vector3::from(CENTROID_BODY_M);
        let mut keypoints = [0.0; KEYPOINT_OUT];
        for (uv, x) in keypoints.chunks_exact_mut(2).zip(TANGO_KEYPOINTS_M) {
            let mut p = camera.project(&(qm * Vector3::from(x) + t));
            for _ in 0..turns {
                p = [p[1], IMAGE as f32 - p[0]];
            }
            uv[0] = (p[0] - 64.0) / 64.0;
            uv[1] = (p[1] - 64.0) / 64.0;
        }
        let mut tie_break = [0.0; TIE_BREAK_OUT];
        tie_break[vote] = lead;
        (
            KeypointHeads {
                keypoints,
                tie_break,
                depth: Some(0.1),
            },
            turns,
        )
    }

    #[test]
    fn views_labelled_by_different_symmetries_combine_into_the_pose() {
        let window = CropWindow::new_checked(200, 230, 160).unwrap();
        let camera = PinholeCamera::crop(&window, IMAGE as u32);
        let q = UnitQuaternion::from_euler_angles(0.5, -0.4, 2.1);
        let c = Vector3::new(0.9, 1.2, 10.0);
        // Each view labels the body by another symmetry S_m, and its tie-break names that m (its
        // answer R_v S_mᵀ is the pose). View 0 leans to a wrong symmetry, the other three outvote it
        // only if their votes are shifted into view 0's labelling.
        let heads = [
            view(&q, &c, &camera, 1, 0, 3, 2.0),
            view(&q, &c, &camera, 2, 1, 2, 1.5),
            view(&q, &c, &camera, 0, 2, 0, 1.5),
            view(&q, &c, &camera, 3, 3, 3, 1.5),
        ];
        let est = combine(&heads, Flags::default(), &camera, None);
        assert!(est.flags.rotation_valid);
        assert!(
            est.rotation.angle_to(&q) < 1e-3,
            "{}",
            est.rotation.angle_to(&q)
        );
        // In view 0's labelling (S_1) the pose is R_0 S_1ᵀ: symmetry 1.
        assert_eq!(est.symmetry, 1);
        assert!(
            (est.centroid_m.normalize() - c.normalize()).norm() < 1e-4,
            "{:?}",
            est.centroid_m
        );
        assert_eq!(est.raw.depth, Some(0.1));
        // With view 0 alone, its wrong lean wins.
        let alone = combine(&heads[..1], Flags::default(), &camera, None);
        assert!(alone.rotation.angle_to(&q) > 1.0);
        // A range sets the centroid's depth as for one view.
        let ranged = combine(&heads, Flags::default(), &camera, Some(9.5));
        assert!(
            (ranged.centroid_m.z - (9.5 + crate::pipeline_geometry::LRF_CENTROID_OFFSET_M)).abs()
                < 1e-4
        );
        // A view whose keypoints are not finite is left out; none solvable: the pose is invalid.
        let mut bad = heads;
        bad[2].0.keypoints[5] = f32::NAN;
        assert!(
            combine(&bad, Flags::default(), &camera, None)
                .rotation
                .angle_to(&q)
                < 1e-3
        );
        for h in bad.iter_mut() {
            h.0.keypoints[0] = f32::NAN;
        }
        let none = combine(&bad, Flags::default(), &camera, None);
        assert!(!none.flags.rotation_valid && none.finite_or_flagged());
    }

    #[test]
    fn a_marked_pixel_and_its_point_turn_alike() {
        // A pixel's centre turned with the image lands on the turned pixel's centre.
        let (r, c) = (10usize, 100usize);
        let mut image = [0u8; PIXELS];
        image[r * IMAGE + c] = 1;
        let mut p = [c as f32 + 0.5, r as f32 + 0.5];
        for turns in 1..4 {
            quarter_turn(&mut image);
            // One turn maps (x, y) to (y, 128 − x).
            p = [p[1], IMAGE as f32 - p[0]];
            let at = image.iter().position(|&v| v == 1).unwrap();
            assert_eq!(
                [(at % IMAGE) as f32 + 0.5, (at / IMAGE) as f32 + 0.5],
                p,
                "turn {turns}"
            );
            let back = unturn_px(p, turns);
            assert!(
                (back[0] - (c as f32 + 0.5)).abs() < 1e-4
                    && (back[1] - (r as f32 + 0.5)).abs() < 1e-4,
                "{back:?}"
            );
        }
    }
}
