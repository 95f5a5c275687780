//! The int8 crop pose network (`docs/int8-spec.md` §11): the f32 [`crate::CropModel`] in the
//! integers of the int8 path. The convolutional stem streams row by row on the schedule both
//! precisions share (`crate::stem`), each output pixel a linear layer over its gathered 3×3 taps;
//! thermal and range tokens, the encoder and the heads are the full-frame int8 network's. The
//! Q16 head outputs are dequantised exactly and decoded by the f32 path's code (keypoints, PnP,
//! symmetry, range depth), so both precisions give a [`CropEstimate`] the same way.

use super::arith::{requant, sat8};
use super::kernels::{gelu, layer_norm, linear_i8, linear_i8_pair, linear_residual, PreparedLinear};
use super::weights::{Int8CropWeights, QConv, QStem, STEM_TAPS};
use super::{embed_fusion, encoder_layer, head, Int8RunState, VISIBLE_ZERO};
use crate::blob::{Blob, Normalisation};
use crate::config::*;
use crate::crop::CropWindow;
use crate::crop_model::forward_crop;
use crate::error::Error;
use crate::output::{CropEstimate, KeypointHeads};
use crate::pnp::PinholeCamera;
use crate::stem::{stream, taps, StemRows, S0, S1, S2, S3, S4};
use crate::probe::Probe;
use crate::views::{forward_views, CropImages, Views};
use crate::walk::{Frame, VisibleImage, Walk};

/// Q16 outputs of the two heads: keypoints, then tie-break.
pub const CROP_HEAD_OUTPUTS: usize = KEYPOINT_OUT + TIE_BREAK_OUT;

/// The int8 stem's rings (`crate::stem`): three rows of each layer's input, as codes.
#[derive(Clone)]
struct QStemState {
    /// `[3, IMAGE, 1]` image rows as `pixel − 128`.
    input: [[[i8; 1]; S0]; 3],
    /// `[3, 64, STEM_C1]` rows of the first layer's GELU output.
    l1: [[[i8; STEM_C1]; S1]; 3],
    /// `[3, 32, STEM_C2]` the second's.
    l2: [[[i8; STEM_C2]; S2]; 3],
    /// `[3, 16, STEM_C3]` the third's.
    l3: [[[i8; STEM_C3]; S3]; 3],
    /// `[9 · STEM_C3]` one output pixel's gathered taps (the widest layer's).
    taps: [i8; STEM_TAPS[3]],
}

/// All working memory of one int8 crop pose network pass ([`Int8CropModel`]): the int8 encoder's
/// [`Int8RunState`], the stem's rows and the Q16 head outputs. Its size is [`Int8CropRunState::BYTES`].
///
/// ```
/// let state = tmf_nostd::int8::crop::Int8CropRunState::new();
/// assert_eq!(core::mem::size_of_val(&state), tmf_nostd::int8::crop::Int8CropRunState::BYTES);
/// assert!(tmf_nostd::int8::crop::Int8CropRunState::BYTES < tmf_nostd::Int8RunState::BYTES + 12 * 1024);
/// ```
#[derive(Clone)]
pub struct Int8CropRunState {
    enc: Int8RunState,
    stem: QStemState,
    heads: [i32; CROP_HEAD_OUTPUTS],
    depth: [i32; DEPTH_OUT],
}

impl Int8CropRunState {
    /// Size in bytes.
    pub const BYTES: usize = core::mem::size_of::<Int8CropRunState>();

    /// A zeroed run state (`const`, so it can initialise a `static`).
    pub const fn new() -> Self {
        Int8CropRunState {
            enc: Int8RunState::new(),
            stem: QStemState {
                input: [[[0; 1]; S0]; 3],
                l1: [[[0; STEM_C1]; S1]; 3],
                l2: [[[0; STEM_C2]; S2]; 3],
                l3: [[[0; STEM_C3]; S3]; 3],
                taps: [0; STEM_TAPS[3]],
            },
            heads: [0; CROP_HEAD_OUTPUTS],
            depth: [0; DEPTH_OUT],
        }
    }

    /// The integer encoder's memory (the int8 pipeline's locator runs in it).
    pub(crate) fn encoder(&mut self) -> &mut Int8RunState {
        &mut self.enc
    }

    /// The integer (Q16) head outputs of the last pass: the 22 keypoint coordinates, then the 4
    /// tie-break logits. What tier 3 compares bit for bit.
    pub fn head_q16(&self) -> [i32; CROP_HEAD_OUTPUTS] {
        self.heads
    }

    /// The depth head's Q16 output of the last pass (0 for a network without one).
    pub fn depth_q16(&self) -> i32 {
        self.depth[0]
    }
}

impl Default for Int8CropRunState {
    fn default() -> Self {
        Self::new()
    }
}

/// A loaded int8 crop pose network. Construction validates the blob completely; after that,
/// inference cannot fail or panic.
///
/// ```
/// use tmf_nostd::crop::CropWindow;
/// use tmf_nostd::int8::crop::{Int8CropModel, Int8CropRunState};
/// use tmf_nostd::{Error, Frame};
/// #[repr(C, align(16))] // tensors are viewed in place: the blob must be 16-byte aligned
/// struct Aligned<T: ?Sized>(T);
/// static BLOB: &Aligned<[u8]> =
///     &Aligned(*include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/blobs/crop-fusion-random.int8.postcard")));
///
/// let model = Int8CropModel::new_checked(&BLOB.0)?;
/// let mut state = Box::new(Int8CropRunState::new());
/// let (visible, thermal) = ([90u8; tmf_nostd::PIXELS], [5000u16; tmf_nostd::PIXELS]);
/// let window = CropWindow::new_checked(170, 170, 172)?;
/// let est = model.infer(&mut state, &Frame { visible: &visible, thermal: &thermal, range_m: Some(10.0) }, &window);
/// assert!(est.flags.range_used && est.symmetry < 4);
/// assert_eq!(state.head_q16().len(), 26);
/// // The f32 crop pose network is not an int8 one.
/// static F32: &Aligned<[u8]> =
///     &Aligned(*include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/blobs/crop-fusion-random.f32.postcard")));
/// assert_eq!(Int8CropModel::new_checked(&F32.0).err(), Some(Error::WrongPrecision));
/// # Ok::<(), Error>(())
/// ```
#[derive(Clone, Copy, Debug)]
pub struct Int8CropModel<'a> {
    weights: Int8CropWeights<'a>,
    modalities: ModalitySet,
    input_norm: Normalisation,
}

impl<'a> Int8CropModel<'a> {
    /// Validate an int8 crop pose network `blob` and bind it (16-byte aligned; read in place).
    pub fn new_checked(blob: &'a [u8]) -> Result<Self, Error> {
        Self::from_blob(&Blob::parse(blob)?)
    }

    /// Bind an already parsed blob.
    pub fn from_blob(blob: &Blob<'a>) -> Result<Self, Error> {
        let weights = Int8CropWeights::bind(blob)?;
        let header = blob.info();
        Ok(Int8CropModel { weights, modalities: header.modalities, input_norm: header.norm })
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
    pub fn weights(&self) -> &Int8CropWeights<'a> {
        &self.weights
    }

    /// Run the network on `frame`, a crop cut from the sensor frame at `window`, and solve the pose.
    pub fn infer(&self, state: &mut Int8CropRunState, frame: &Frame<'_>, window: &CropWindow) -> CropEstimate {
        self.infer_probed(state, frame, &PinholeCamera::crop(window, IMAGE as u32), &mut ())
    }

    /// Run the network on a 128×128 view whose pinhole camera is `camera`, reporting every
    /// stage and attention row to `probe` (as [`crate::CropModel::infer_probed`]; the int8 networks
    /// report no activations).
    pub fn infer_probed<P: Probe>(&self, state: &mut Int8CropRunState, frame: &Frame<'_>, camera: &PinholeCamera, probe: &mut P) -> CropEstimate {
        forward_crop(self, state, frame, camera, probe)
    }

    /// Run the network on each of `views` of `crop` and combine them (as
    /// [`crate::CropModel::infer_views`]).
    pub fn infer_views(&self, state: &mut Int8CropRunState, crop: CropImages<'_>, range_m: Option<f32>, camera: &PinholeCamera, views: Views) -> CropEstimate {
        forward_views(self, state, crop, range_m, camera, views)
    }
}

impl Walk for Int8CropModel<'_> {
    type State = Int8CropRunState;
    type Heads = KeypointHeads;

    fn modalities(&self) -> ModalitySet {
        self.modalities
    }

    fn range_scale_m(&self) -> f32 {
        self.input_norm.range_scale_m
    }

    fn embed<P: Probe>(&self, s: &mut Int8CropRunState, frame: &Frame<'_>, range: Option<f32>, _probe: &mut P) {
        let w = &self.weights;
        let x = &mut s.enc.x;
        if let (Some(x0), Some(e)) = (x.first_mut(), w.embed.first()) {
            for ((xo, c), a) in x0.iter_mut().zip(w.cls.iter()).zip(e.iter()) {
                *xo = c.saturating_add(*a);
            }
        }
        // The visible tokens start as their embeddings; the stem's last layer adds into them.
        for (xt, e) in x.iter_mut().zip(w.embed.iter()).skip(1).take(PATCHES) {
            *xt = *e;
        }
        if let Some(Ok(tokens)) = s.enc.x.get_mut(1..1 + PATCHES).map(<&mut [[i16; DIM]; PATCHES]>::try_from) {
            let c4 = PreparedLinear::new(&w.stem.c4.lin);
            stream(&mut Int8Stem { stem: &w.stem, c4: &c4, image: frame.visible, st: &mut s.stem, acc: &mut s.enc.acc, tokens });
        }
        if let Some(fusion) = &w.fusion {
            embed_fusion(fusion, &mut s.enc, w.embed, frame, range);
        }
    }

    fn layer<P: Probe>(&self, s: &mut Int8CropRunState, l: usize, tokens: usize, queries: usize, probe: &mut P) {
        if let Some(layer) = self.weights.layers.get(l) {
            encoder_layer(&mut s.enc, layer, self.weights.exp2, l, tokens, queries, probe);
        }
    }

    fn heads<P: Probe>(&self, s: &mut Int8CropRunState, _probe: &mut P) -> KeypointHeads {
        let w = &self.weights;
        let Int8RunState { x, h, small, acc, .. } = &mut s.enc;
        if let Some(cls) = x.first() {
            layer_norm(&w.norm, cls, h);
        }
        let (k, t) = s.heads.split_at_mut(KEYPOINT_OUT);
        let depth = match &w.depth {
            Some(d) => head(d, h, small, acc, &mut s.depth).first().copied(),
            None => {
                s.depth = [0; DEPTH_OUT];
                None
            }
        };
        KeypointHeads { keypoints: head(&w.keypoints, h, small, acc, k), tie_break: head(&w.tie_break, h, small, acc, t), depth }
    }
}

/// The int8 stem's rows for the shared schedule.
struct Int8Stem<'s, 'w, 'p> {
    stem: &'s QStem<'w>,
    c4: &'s PreparedLinear<'p, 'w, { STEM_TAPS[3] }, DIM>,
    image: &'s VisibleImage,
    st: &'s mut QStemState,
    acc: &'s mut [i32],
    tokens: &'s mut [[i16; DIM]; PATCHES],
}

impl StemRows for Int8Stem<'_, '_, '_> {
    fn input(&mut self, r: usize) {
        if let (Some(dst), Some(src)) = (self.st.input.get_mut(r % 3), self.image.chunks_exact(S0).nth(r)) {
            for (d, &p) in dst.iter_mut().zip(src) {
                // pixel − 128 ∈ [−128, 127]: exact in i8.
                *d = [(p as i16 - VISIBLE_ZERO) as i8];
            }
        }
    }

    fn hidden(&mut self, layer: usize, r: usize) {
        let QStemState { input, l1, l2, l3, taps: col } = &mut *self.st;
        let [g1, g2, g3] = self.stem.gelu;
        match layer {
            0 => {
                if let Some(out) = l1.get_mut(r % 3) {
                    for (c, o) in out.iter_mut().enumerate() {
                        let Ok(t) = <&mut [i8; STEM_TAPS[0]]>::try_from(gather(&self.stem.c1, taps(input, r, S0), c, col)) else { continue };
                        first_layer(&self.stem.c1, t, o);
                    }
                    gelu(g1, out.as_flattened_mut());
                }
            }
            1 => hidden_row(&self.stem.c2, g2, taps(l1, r, S1), col, self.acc, l2.get_mut(r % 3)),
            _ => hidden_row(&self.stem.c3, g3, taps(l2, r, S2), col, self.acc, l3.get_mut(r % 3)),
        }
    }

    fn output(&mut self, r: usize) {
        let rows = taps(&self.st.l3, r, S3);
        for (c, xt) in self.tokens.iter_mut().skip(r * S4).take(S4).enumerate() {
            if let Ok(t) = <&mut [i8; STEM_TAPS[3]]>::try_from(gather(&self.stem.c4, rows, c, &mut self.st.taps)) {
                linear_residual(self.c4, t, self.acc, xt);
            }
        }
    }
}

/// Gather output column `c`'s 3×3 taps from `rows` into the front of `col` in `[ky, kx, in]`
/// order, `conv.pad` where a tap falls outside the input; returns the `9·I` gathered codes.
fn gather<'c, const I: usize, const W: usize, const K: usize, const O: usize>(
    conv: &QConv<'_, K, O>,
    rows: [Option<&[[i8; I]; W]>; 3],
    c: usize,
    col: &'c mut [i8; STEM_TAPS[3]],
) -> &'c mut [i8] {
    let mut chunks = col.chunks_exact_mut(I);
    for row in rows {
        for kx in 0..3 {
            let Some(dst) = chunks.next() else { continue };
            match (2 * c + kx).checked_sub(1).and_then(|x| row.and_then(|r| r.get(x))) {
                Some(px) => dst.copy_from_slice(px),
                None => dst.fill(conv.pad),
            }
        }
    }
    col.get_mut(..9 * I).unwrap_or(&mut [])
}

/// One row of a hidden layer after the first: each output pixel a linear layer over its taps,
/// then the GELU table.
fn hidden_row<const I: usize, const W: usize, const K: usize, const O: usize, const WO: usize>(
    conv: &QConv<'_, K, O>,
    table: &[i8; super::weights::GELU_TABLE],
    rows: [Option<&[[i8; I]; W]>; 3],
    col: &mut [i8; STEM_TAPS[3]],
    acc: &mut [i32],
    out: Option<&mut [[i8; O]; WO]>,
) {
    let Some(out) = out else { return };
    let lin = PreparedLinear::new(&conv.lin);
    // Two output pixels at a time through the linear kernel (`linear_i8_pair`); the second
    // pixel's taps on the stack.
    let mut col_b = [0i8; STEM_TAPS[3]];
    let (pairs, rest) = out.as_chunks_mut::<2>();
    for (p, [oa, ob]) in pairs.iter_mut().enumerate() {
        let ta = <&mut [i8; K]>::try_from(gather(conv, rows, 2 * p, col));
        let tb = <&mut [i8; K]>::try_from(gather(conv, rows, 2 * p + 1, &mut col_b));
        if let (Ok(ta), Ok(tb)) = (ta, tb) {
            linear_i8_pair(&lin, [ta, tb], acc, [oa, ob]);
        }
    }
    for (c, o) in rest.iter_mut().enumerate() {
        if let Ok(t) = <&mut [i8; K]>::try_from(gather(conv, rows, 2 * pairs.len() + c, col)) {
            linear_i8(&lin, t, acc, o);
        }
    }
    gelu(table, out.as_flattened_mut());
}

/// The first layer (one input channel, nine taps): too narrow for the vector kernels' blocks,
/// so a plain dot product per output, with the same integers (`docs/int8-spec.md` §2).
fn first_layer(conv: &QConv<'_, { STEM_TAPS[0] }, STEM_C1>, t: &[i8; STEM_TAPS[0]], out: &mut [i8; STEM_C1]) {
    let [bias, m, s] = conv.lin.rq;
    for ((((o, w), b), m), s) in out.iter_mut().zip(conv.lin.w.iter()).zip(bias.iter()).zip(m.iter()).zip(s.iter()) {
        let acc = t.iter().zip(w.iter()).fold(*b, |a, (&x, &w)| a.wrapping_add(i32::from(x) * i32::from(w)));
        *o = sat8(requant(acc, *m, *s));
    }
}
