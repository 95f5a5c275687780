//! The f32 crop pose network (stage 2 of locate → crop → estimate): on a 128×128 crop, the visible
//! tokens from a streaming convolutional stem, the thermal and range tokens as in the full-frame
//! network, the same encoder, and two heads on CLS — the 11 keypoints in crop pixels and the 4-way
//! symmetry tie-break. The pose is then solved from the keypoints on the crop's camera
//! ([`crate::pnp`]) and the chosen symmetry undone.
//!
//! Below: `model` (the shared embeddings, encoder layer and heads), `pnp`, `pipeline_geometry`.

use crate::blob::{Blob, Normalisation};
use crate::config::*;
use crate::crop::CropWindow;
use crate::error::Error;
use crate::kernels::{add_assign, conv3x3_s2_row, gelu};
use crate::lrf::{centroid_distance_at_range, RANGE_OUTLIER_FRAC};
use crate::model::{embed_cls, embed_fusion, encoder_layer, final_norm, head, report_residual};
use crate::output::{CropEstimate, Flags, KeypointHeads};
use crate::pipeline_geometry::{shortest_arc_from_z, CENTROID_BODY_M, CROP_EXTENT_M, LRF_CENTROID_OFFSET_M};
use crate::pnp::{solve, KeypointPose, PinholeCamera};
use crate::state::{CropRunState, RunState, StemState};
use crate::stem::{stream, taps, StemRows, S0, S1, S2, S3, S4};
use crate::probe::{self, HeadId, LinearId, Probe, Site, Stage};
use crate::views::{forward_views, CropImages, Views};
use crate::walk::{encode, Frame, VisibleImage, Walk};
use crate::weights::{Conv3x3, ConvStem, CropWeights};
use nalgebra::Vector3;

/// A loaded crop pose network. Construction validates the blob completely; after that, inference
/// cannot fail or panic.
///
/// ```
/// use tmf_nostd::crop::CropWindow;
/// use tmf_nostd::{CropModel, CropRunState, Error, Frame};
/// #[repr(C, align(16))] // tensors are viewed in place: the blob must be 16-byte aligned
/// struct Aligned<T: ?Sized>(T);
/// static BLOB: &Aligned<[u8]> =
///     &Aligned(*include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/blobs/crop-fusion-random.f32.postcard")));
///
/// let model = CropModel::new_checked(&BLOB.0)?;
/// let mut state = Box::new(CropRunState::new());
/// let (visible, thermal) = ([90u8; tmf_nostd::PIXELS], [5000u16; tmf_nostd::PIXELS]);
/// let window = CropWindow::new_checked(170, 170, 172)?; // the crop the frame was cut from
/// let est = model.infer(&mut state, &Frame { visible: &visible, thermal: &thermal, range_m: Some(10.0) }, &window);
/// assert!(est.flags.range_used && est.symmetry < 4);
/// // A full-frame blob is not a crop pose network: its header says so.
/// static FULL: &Aligned<[u8]> =
///     &Aligned(*include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/blobs/fusion-random.f32.postcard")));
/// assert_eq!(CropModel::new_checked(&FULL.0).err(), Some(Error::WrongStage));
/// # Ok::<(), Error>(())
/// ```
#[derive(Clone, Copy, Debug)]
pub struct CropModel<'a> {
    weights: CropWeights<'a>,
    modalities: ModalitySet,
    input_norm: Normalisation,
}

impl<'a> CropModel<'a> {
    /// Validate `blob` (structure, checksums, configuration, every tensor) and bind it.
    pub fn new_checked(blob: &'a [u8]) -> Result<Self, Error> {
        Self::from_blob(&Blob::parse(blob)?)
    }

    /// Bind an already parsed blob.
    pub fn from_blob(blob: &Blob<'a>) -> Result<Self, Error> {
        let weights = CropWeights::bind(blob)?;
        let header = blob.info();
        Ok(CropModel { weights, modalities: header.modalities, input_norm: header.norm })
    }

    /// Which sensors this model consumes.
    pub fn modalities(&self) -> ModalitySet {
        self.modalities
    }

    /// `(parameters, multiply-accumulates)` of this network, its depth head included where it has one.
    pub fn cost(&self) -> (usize, usize) {
        crop_cost(self.modalities, self.weights.depth.is_some())
    }

    /// The bound weights.
    pub fn weights(&self) -> &CropWeights<'a> {
        &self.weights
    }

    /// Run the network on `frame`, a crop cut from the sensor frame at `window`, and solve the pose.
    pub fn infer(&self, state: &mut CropRunState, frame: &Frame<'_>, window: &CropWindow) -> CropEstimate {
        self.infer_probed(state, frame, &PinholeCamera::crop(window, IMAGE as u32), &mut ())
    }

    /// Run the network on `frame`, a 128×128 view whose pinhole camera is `camera` (for crops not cut
    /// by [`crate::crop::crop`], such as the simulator's directly rendered windows), reporting every
    /// stage, attention row and (where the probe reads them) activation to `probe`.
    pub fn infer_probed<P: Probe>(&self, state: &mut CropRunState, frame: &Frame<'_>, camera: &PinholeCamera, probe: &mut P) -> CropEstimate {
        forward_crop(self, state, frame, camera, probe)
    }

    /// Run the network on each of `views` of `crop` (turned in place, and back as it came when this
    /// returns), a 128×128 view whose pinhole camera is `camera`, and combine them ([`crate::views`]).
    /// `Views::One` is [`CropModel::infer_probed`] without a probe.
    pub fn infer_views(&self, state: &mut CropRunState, crop: CropImages<'_>, range_m: Option<f32>, camera: &PinholeCamera, views: Views) -> CropEstimate {
        forward_views(self, state, crop, range_m, camera, views)
    }
}

impl Walk for CropModel<'_> {
    type State = CropRunState;
    type Heads = KeypointHeads;

    fn modalities(&self) -> ModalitySet {
        self.modalities
    }

    fn range_scale_m(&self) -> f32 {
        self.input_norm.range_scale_m
    }

    fn embed<P: Probe>(&self, s: &mut CropRunState, frame: &Frame<'_>, range: Option<f32>, probe: &mut P) {
        let w = &self.weights;
        let e = &w.encoder;
        let n = &self.input_norm;
        embed_cls(e.cls, e.pos, e.modality, &mut s.enc);
        let visible = |p: u8| (p as f32 / 255.0 - n.visible_mean) / n.visible_std;
        if let Some(Ok(tokens)) = s.enc.x.get_mut(1..1 + PATCHES).map(<&mut [[f32; DIM]; PATCHES]>::try_from) {
            stream(&mut F32Stem { stem: &w.stem, image: frame.visible, pixel: visible, st: &mut s.stem, tokens, probe });
            let pos = e.pos.get(1..1 + PATCHES).unwrap_or(&[]);
            for (t, p) in tokens.iter_mut().zip(pos) {
                add_assign(t, p);
                if let Some(m) = e.modality.get(1) {
                    add_assign(t, m);
                }
            }
        }
        if let Some(fusion) = &w.fusion {
            embed_fusion(fusion, n, e.pos, e.modality, &mut s.enc, frame, range, probe);
        }
        report_residual(&s.enc, self.modalities.tokens(), probe);
    }

    fn layer<P: Probe>(&self, s: &mut CropRunState, l: usize, tokens: usize, queries: usize, probe: &mut P) {
        if let Some(layer) = self.weights.encoder.layers.get(l) {
            encoder_layer(layer, self.input_norm.layernorm_eps, &mut s.enc, l, tokens, queries, probe);
        }
    }

    fn heads<P: Probe>(&self, s: &mut CropRunState, probe: &mut P) -> KeypointHeads {
        let w = &self.weights;
        final_norm(&w.encoder.norm, self.input_norm.layernorm_eps, &mut s.enc, probe);
        let RunState { h: [h, ..], small, .. } = &mut s.enc;
        let depth = w.depth.as_ref().and_then(|d| head(d, HeadId::Depth, h, small, probe).first().copied());
        KeypointHeads {
            keypoints: head(&w.keypoints, HeadId::Keypoints, h, small, probe),
            tie_break: head(&w.tie_break, HeadId::TieBreak, h, small, probe),
            depth,
        }
    }
}

/// Run a crop pose network `w` (either precision) on `frame`, whose pinhole camera is `camera`, and
/// decode its heads into the estimate (the crop networks' [`crate::walk::forward`]).
pub(crate) fn forward_crop<W: Walk<Heads = KeypointHeads>, P: Probe>(w: &W, state: &mut W::State, frame: &Frame<'_>, camera: &PinholeCamera, probe: &mut P) -> CropEstimate {
    let (raw, flags) = encode(w, state, frame, probe);
    probe.stage(Stage::Decode);
    let est = decode(raw, flags, camera, frame.range_m.filter(|_| flags.range_used));
    probe.stage(Stage::End);
    est
}

/// The pose from the raw heads: keypoints to crop pixels, PnP on the crop's camera, the tie-break's
/// symmetry undone, the centroid and pointing correction from the pose. The depth is the direction a
/// PnP on noisy keypoints constrains worst, so the centroid is kept on the PnP's ray at a distance
/// measured otherwise where there is one: with a range the network used, the distance at which the
/// boresight enters the body's hull at the range ([`crate::lrf`]; the range plus
/// [`LRF_CENTROID_OFFSET_M`] where it misses the hull); without one, and with a depth head, its
/// distance from the camera is `d_crop · exp(depth)`, `d_crop = f_crop · CROP_EXTENT_M / 128` (the
/// distance the crop is sized for, from the camera's focal length). A range that puts the centroid
/// more than [`RANGE_OUTLIER_FRAC`] nearer than the depth head does is taken for a short outlier:
/// the head's distance is kept and `range_contended` set.
pub(crate) fn decode(raw: KeypointHeads, flags: Flags, camera: &PinholeCamera, range_m: Option<f32>) -> CropEstimate {
    let keypoints_px = keypoints_px(&raw.keypoints);
    let symmetry = first_max(&raw.tie_break);
    let pose = solve(&keypoints_px, camera).undo_symmetry(usize::from(symmetry));
    place(pose, raw, symmetry, keypoints_px, flags, camera, range_m)
}

/// The raw keypoint outputs, `(px − 64) / 64`, as crop pixels.
pub(crate) fn keypoints_px(raw: &[f32; KEYPOINT_OUT]) -> [[f32; 2]; KEYPOINT_COUNT] {
    let half = (IMAGE / 2) as f32;
    let mut keypoints_px = [[0.0f32; 2]; KEYPOINT_COUNT];
    for (p, uv) in keypoints_px.iter_mut().zip(raw.chunks_exact(2)) {
        for (o, &v) in p.iter_mut().zip(uv) {
            *o = half + half * v;
        }
    }
    keypoints_px
}

/// The tie-break's choice: the first maximum. NaN logits never win a comparison, so the choice
/// stays in `0..4`.
pub(crate) fn first_max(logits: &[f32; TIE_BREAK_OUT]) -> u8 {
    let mut symmetry = 0u8;
    let mut best = f32::NEG_INFINITY;
    for (k, &logit) in (0u8..).zip(logits.iter()) {
        if logit > best {
            (best, symmetry) = (logit, k);
        }
    }
    symmetry
}

/// The estimate from a solved pose (its symmetry undone): the centroid kept on the pose's ray at
/// the range plus [`LRF_CENTROID_OFFSET_M`], or at the distance `raw.depth` gives, as [`decode`]
/// says; the pointing correction from the centroid.
pub(crate) fn place(
    pose: KeypointPose,
    raw: KeypointHeads,
    symmetry: u8,
    keypoints_px: [[f32; 2]; KEYPOINT_COUNT],
    mut flags: Flags,
    camera: &PinholeCamera,
    range_m: Option<f32>,
) -> CropEstimate {
    let c_b = Vector3::from(CENTROID_BODY_M);
    let mut centroid = pose.translation_m + pose.rotation * c_b;
    let mut translation = pose.translation_m;
    if pose.valid && centroid.z > 0.0 {
        let head = raw.depth.map(|ln_ratio| camera.focal_px * CROP_EXTENT_M / IMAGE as f32 * libm::expf(ln_ratio) / libm::sqrtf(centroid.norm_squared()));
        let scale = match (range_m, head) {
            (Some(r), _) => {
                let distance = libm::sqrtf(centroid.norm_squared());
                let ranged = centroid_distance_at_range(&pose.rotation, &(centroid / distance), r).map_or((r + LRF_CENTROID_OFFSET_M) / centroid.z, |d| d / distance);
                // A return far short of the depth head's distance is a short outlier (multipath,
                // debris): the head's distance is kept instead.
                match head.filter(|h| ranged < (1.0 - RANGE_OUTLIER_FRAC) * h) {
                    Some(h) => {
                        flags.range_contended = true;
                        Some(h)
                    }
                    None => Some(ranged),
                }
            }
            (None, h) => h,
        };
        if let Some(k) = scale.filter(|k| k.is_finite() && *k > 0.0) {
            centroid *= k;
            translation = centroid - pose.rotation * c_b;
        }
    }
    let pointing = shortest_arc_from_z(&centroid);
    flags.translation_valid = pose.valid;
    flags.rotation_valid = pose.valid;
    flags.pointing_valid = pose.valid;
    CropEstimate {
        translation_m: translation,
        rotation: pose.rotation,
        centroid_m: centroid,
        pointing,
        pointing_error_rad: 2.0 * libm::acosf(pointing.w.clamp(-1.0, 1.0)),
        keypoints_px,
        symmetry,
        rms_px: pose.rms_px,
        raw,
        flags,
    }
}

/// The f32 stem's rows for the shared schedule ([`crate::stem`]): the normalised image, three
/// hidden layers with GELU, and the `GRID × GRID` visible tokens (without embeddings).
struct F32Stem<'s, 'w, F, P> {
    stem: &'s ConvStem<'w>,
    image: &'s VisibleImage,
    pixel: F,
    st: &'s mut StemState,
    tokens: &'s mut [[f32; DIM]; PATCHES],
    probe: &'s mut P,
}

impl<F: Fn(u8) -> f32, P: Probe> StemRows for F32Stem<'_, '_, F, P> {
    fn input(&mut self, r: usize) {
        if let (Some(dst), Some(src)) = (self.st.input.get_mut(r % 3), self.image.chunks_exact(S0).nth(r)) {
            for (d, &p) in dst.iter_mut().zip(src) {
                *d = [(self.pixel)(p)];
            }
        }
    }

    fn hidden(&mut self, layer: usize, r: usize) {
        let StemState { input, l1, l2, l3 } = &mut *self.st;
        match layer {
            0 => gelu_row((&self.stem.c1, 0), input, l1, r, S0, self.probe),
            1 => gelu_row((&self.stem.c2, 1), l1, l2, r, S1, self.probe),
            _ => gelu_row((&self.stem.c3, 2), l2, l3, r, S2, self.probe),
        }
    }

    fn output(&mut self, r: usize) {
        if let Some(Ok(out)) = self.tokens.chunks_exact_mut(S4).nth(r).map(<&mut [[f32; DIM]; S4]>::try_from) {
            let rows = taps(&self.st.l3, r, S3);
            report_taps(self.probe, 3, rows, S4);
            conv3x3_s2_row(&self.stem.c4, rows, out);
            probe::rows(self.probe, Site::Output(LinearId::Stem(3)), out);
        }
    }
}

/// The most taps a stem pixel gathers: 3×3 of the widest input (the last convolution's).
const STEM_TAPS_MAX: usize = 9 * STEM_C3;

/// Report the gathered `[ky, kx, in]` taps of each of the `width` output pixels of stem
/// convolution `l` on `rows` (zero outside the map), as the convolution reads them.
fn report_taps<P: Probe, const I: usize, const WI: usize>(probe: &mut P, l: usize, rows: [Option<&[[f32; I]; WI]>; 3], width: usize) {
    if !P::ACTIVATIONS {
        return;
    }
    let mut buf = [0.0f32; STEM_TAPS_MAX];
    for x in 0..width {
        let mut slots = buf.iter_mut();
        for row in rows {
            for kx in 0..3 {
                let px = row.and_then(|row| (2 * x + kx).checked_sub(1).and_then(|col| row.get(col)));
                for c in 0..I {
                    if let Some(slot) = slots.next() {
                        *slot = px.and_then(|p| p.get(c)).copied().unwrap_or(0.0);
                    }
                }
            }
        }
        probe.activation(Site::Input(LinearId::Stem(l)), buf.get(..9 * I).unwrap_or(&[]));
    }
}

/// Output row `r` of one hidden stem layer into its ring: the convolution over the three input
/// rows it reads (of an input `height` rows high), then GELU.
fn gelu_row<const I: usize, const O: usize, const WI: usize, const WO: usize, P: Probe>(
    (conv, l): (&Conv3x3<'_, I, O>, usize),
    input: &[[[f32; I]; WI]; 3],
    output: &mut [[[f32; O]; WO]; 3],
    r: usize,
    height: usize,
    probe: &mut P,
) {
    if let Some(out) = output.get_mut(r % 3) {
        let rows = taps(input, r, height);
        report_taps(probe, l, rows, WO);
        conv3x3_s2_row(conv, rows, out);
        probe::rows(probe, Site::Output(LinearId::Stem(l)), out);
        gelu(out.as_flattened_mut());
    }
}

#[cfg(test)]
#[allow(clippy::indexing_slicing, clippy::unwrap_used)] // a test may panic: that is how it fails
mod tests {
    use super::*;
    use crate::pnp::TANGO_KEYPOINTS_M;
    use nalgebra::UnitQuaternion;

    /// Raw heads for the exact keypoints of a pose (`q`, centroid `c`) on `camera`, tie-break on
    /// symmetry 0, with the depth head's `depth`.
    fn heads(q: &UnitQuaternion<f32>, c: &Vector3<f32>, camera: &PinholeCamera, depth: Option<f32>) -> KeypointHeads {
        let t = c - q * Vector3::from(CENTROID_BODY_M);
        let mut keypoints = [0.0; KEYPOINT_OUT];
        for (uv, x) in keypoints.chunks_exact_mut(2).zip(TANGO_KEYPOINTS_M) {
            let p = camera.project(&(q * Vector3::from(x) + t));
            uv[0] = (p[0] - 64.0) / 64.0;
            uv[1] = (p[1] - 64.0) / 64.0;
        }
        KeypointHeads { keypoints, tie_break: [1.0, 0.0, 0.0, 0.0], depth }
    }

    #[test]
    fn without_a_range_the_depth_head_sets_the_centroid_distance_on_the_pnp_ray() {
        // A crop of side 172 px (sized for 10.0 m) whose target's centroid lies 11 m away.
        let window = CropWindow::new_checked(170, 170, 172).unwrap();
        let camera = PinholeCamera::crop(&window, IMAGE as u32);
        let q = UnitQuaternion::from_euler_angles(0.4, -0.3, 1.1);
        let c = Vector3::new(0.3, -0.2, 11.0);
        let d_crop = camera.focal_px * CROP_EXTENT_M / IMAGE as f32;
        // The PnP alone recovers the exact pose; a depth head that says 12 m moves the centroid to
        // 12 m along the same ray, and a range overrides it.
        let pnp = decode(heads(&q, &c, &camera, None), Flags::default(), &camera, None);
        assert!((pnp.centroid_m - c).norm() < 1e-3, "{:?}", pnp.centroid_m);
        let ln_ratio = libm::logf(12.0 / d_crop);
        let est = decode(heads(&q, &c, &camera, Some(ln_ratio)), Flags::default(), &camera, None);
        assert!((est.centroid_m.norm() - 12.0).abs() < 1e-4, "{}", est.centroid_m.norm());
        assert!(est.centroid_m.normalize().dot(&c.normalize()) > 1.0 - 1e-6);
        assert!((est.translation_m - (est.centroid_m - est.rotation * Vector3::from(CENTROID_BODY_M))).norm() < 1e-5);
        assert!(est.flags.translation_valid && est.rotation.angle_to(&q) < 1e-3);
        // A range places the body on the PnP's ray where the boresight enters its hull at the range
        // (a centroid near the boresight, 11 m out: the beam on the body).
        let near = Vector3::new(0.05, -0.04, 11.0);
        let r = crate::lrf::boresight_entry(&q, &(near - q * Vector3::from(CENTROID_BODY_M))).unwrap().0;
        let ranged = decode(heads(&q, &near, &camera, Some(ln_ratio)), Flags::default(), &camera, Some(r - 0.3));
        let (h, _) = crate::lrf::boresight_entry(&ranged.rotation, &ranged.translation_m).unwrap();
        assert!((h - (r - 0.3)).abs() < 1e-3 && ranged.centroid_m.normalize().dot(&near.normalize()) > 1.0 - 1e-6, "{h} {:?}", ranged.centroid_m);
        assert!(ranged.centroid_m.norm() < near.norm() - 0.25, "{:?}", ranged.centroid_m);
        // A return far short of the depth head's distance is a short outlier: the head's distance
        // is kept and the range flagged; one a little short is the range's.
        let head_says = |d: f32| heads(&q, &near, &camera, Some(libm::logf(d / d_crop)));
        let short = decode(head_says(11.0), Flags::default(), &camera, Some(7.0));
        assert!(short.flags.range_contended && (short.centroid_m.norm() - 11.0).abs() < 1e-4, "{:?}", short.centroid_m);
        let near_enough = decode(head_says(11.0), Flags::default(), &camera, Some(r - 0.3));
        assert!(!near_enough.flags.range_contended && near_enough.centroid_m == ranged.centroid_m);
        // A beam beside the body (the centroid 2 m off the boresight): the range plus the mean offset.
        let off = Vector3::new(2.0, 0.0, 11.0);
        let aside = decode(heads(&q, &off, &camera, None), Flags::default(), &camera, Some(10.8));
        assert!((aside.centroid_m.z - (10.8 + LRF_CENTROID_OFFSET_M)).abs() < 1e-4, "{:?}", aside.centroid_m);
        // A non-finite depth output leaves the PnP's depth.
        let nan = decode(heads(&q, &c, &camera, Some(f32::NAN)), Flags::default(), &camera, None);
        assert_eq!(nan.centroid_m, pnp.centroid_m);
    }
}
