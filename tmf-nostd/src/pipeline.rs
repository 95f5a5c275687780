//! Locate → crop → estimate on 512×512 sensor frames, in f32 ([`Pipeline`]) or int8
//! ([`Int8Pipeline`]): the frames binned 4×4 for the locator
//! (the full-frame network, [`Model`] or [`Int8Model`], behind the contention guard), whose translation head is read
//! as the target centroid; the crop window sized `f · 1.8 m / d` around its projection, `d` the LRF
//! range when the guard admitted it, else the locator's own distance; both modalities cropped
//! (integer-only, [`crate::crop`]); the crop pose network ([`CropModel`] or [`Int8CropModel`]) on the
//! crop, with the admitted range (on one view of the crop or several, [`crate::views`]); its
//! keypoints solved into the camera-frame pose. Both precisions
//! run the same schedule (`run`); only the networks and their working memory differ.
//!
//! The two stages run one after the other in one [`PipelineState`]: the locator's encoder memory is
//! the pose network's, and the binned images' buffers receive the crops.
//!
//! Below: `model`, `crop_model`, `crop`, `pipeline_geometry`, `guard`.

use crate::config::{ModalitySet, IMAGE, PIXELS};
use crate::crop::{bin4, crop, CropWindow, SENSOR_PIXELS};
use crate::crop_model::CropModel;
use crate::error::Error;
use crate::guard::RangeGuard;
use crate::int8::crop::{Int8CropModel, Int8CropRunState};
use crate::int8::Int8Model;
use crate::model::Model;
use crate::output::{CropEstimate, Estimate};
use crate::pipeline_geometry::crop_for;
use crate::pnp::PinholeCamera;
use crate::state::CropRunState;
use crate::views::{CropImages, Views};
use crate::walk::Frame;

/// A visible sensor frame: 8-bit grey, row-major, 512×512.
pub type SensorVisible = [u8; SENSOR_PIXELS];
/// A thermal sensor frame: 14-bit counts, row-major, 512×512.
pub type SensorThermal = [u16; SENSOR_PIXELS];

/// One set of sensor readings at the sensor's resolution (the caller's memory).
#[derive(Clone, Copy, Debug)]
pub struct SensorFrame<'f> {
    /// Visible frame.
    pub visible: &'f SensorVisible,
    /// Thermal frame (ignored by the visual baseline).
    pub thermal: &'f SensorThermal,
    /// LRF range in metres, `None` for a null return.
    pub range_m: Option<f32>,
}

/// The two networks of one modality set, bound and checked for each other.
#[derive(Clone, Copy, Debug)]
pub struct Pipeline<'a> {
    locator: Model<'a>,
    pose: CropModel<'a>,
    guard: RangeGuard,
    views: Views,
}

/// All mutable memory of one pipeline pass ([`PipelineState::BYTES`] bytes).
#[derive(Clone)]
pub struct PipelineState {
    /// `[128×128]` the binned visible frame, then its crop.
    visible: [u8; PIXELS],
    /// `[128×128]` the binned thermal frame, then its crop.
    thermal: [u16; PIXELS],
    /// Encoder and stem memory (the locator uses the encoder part).
    run: CropRunState,
}

impl PipelineState {
    /// Size in bytes.
    pub const BYTES: usize = core::mem::size_of::<PipelineState>();

    /// A zeroed state (`const`, so it can initialise a `static`).
    pub const fn new() -> Self {
        PipelineState { visible: [0; PIXELS], thermal: [0; PIXELS], run: CropRunState::new() }
    }

    /// The crop the pose network last read (visible, thermal).
    pub fn crops(&self) -> (&[u8; PIXELS], &[u16; PIXELS]) {
        (&self.visible, &self.thermal)
    }
}

impl Default for PipelineState {
    fn default() -> Self {
        Self::new()
    }
}

/// What one pipeline pass found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PipelineEstimate {
    /// The pose (the crop pose network's, solved from its keypoints).
    pub pose: CropEstimate,
    /// The locator's estimate on the binned frame (its translation is the centroid the crop is centred on).
    pub locator: Estimate,
    /// The crop window in the sensor frame.
    pub window: CropWindow,
    /// The distance (m) the crop was asked to be sized for (before the window's rounding and clamping).
    pub crop_distance_m: f32,
    /// Whether that distance is the LRF range (admitted by the guard), not the locator's.
    pub range_sized: bool,
}

impl<'a> Pipeline<'a> {
    /// Bind a locator and a pose network ([`Error::PipelineMismatch`] unless both consume the same
    /// modality set).
    pub fn new(locator: Model<'a>, pose: CropModel<'a>, guard: RangeGuard) -> Result<Self, Error> {
        if locator.modalities() != pose.modalities() {
            return Err(Error::PipelineMismatch);
        }
        Ok(Pipeline { locator, pose, guard, views: Views::One })
    }

    /// Validate both blobs and bind them (see [`Model::new_checked`], [`CropModel::new_checked`]),
    /// with the default contention guard.
    ///
    /// ```
    /// use tmf_nostd::crop::SENSOR_PIXELS;
    /// use tmf_nostd::pipeline::{Pipeline, PipelineState, SensorFrame};
    /// #[repr(C, align(16))]
    /// struct Aligned<T: ?Sized>(T);
    /// static LOCATOR: &Aligned<[u8]> =
    ///     &Aligned(*include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/blobs/fusion-random.f32.postcard")));
    /// static POSE: &Aligned<[u8]> =
    ///     &Aligned(*include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/blobs/crop-fusion-random.f32.postcard")));
    /// let pipeline = Pipeline::new_checked(&LOCATOR.0, &POSE.0)?;
    /// let mut state = Box::new(PipelineState::new());
    /// let (visible, thermal) = (vec![40u8; SENSOR_PIXELS], vec![3000u16; SENSOR_PIXELS]);
    /// let frame = SensorFrame { visible: visible.as_slice().try_into()?, thermal: thermal.as_slice().try_into()?, range_m: Some(9.0) };
    /// let est = pipeline.infer(&mut state, &frame);
    /// assert!(est.window.side() >= 32);
    /// // The pair must be of one modality set.
    /// static VISUAL: &Aligned<[u8]> =
    ///     &Aligned(*include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/blobs/visual-random.f32.postcard")));
    /// assert_eq!(Pipeline::new_checked(&VISUAL.0, &POSE.0).err(), Some(tmf_nostd::Error::PipelineMismatch));
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn new_checked(locator_blob: &'a [u8], pose_blob: &'a [u8]) -> Result<Self, Error> {
        Self::new(Model::new_checked(locator_blob)?, CropModel::new_checked(pose_blob)?, RangeGuard::DEFAULT)
    }

    /// Which sensors both networks consume.
    pub fn modalities(&self) -> ModalitySet {
        self.pose.modalities()
    }

    /// The same pipeline with the pose network run on `views` of the crop ([`crate::views`];
    /// `Views::One`, one pass, unless set).
    pub fn with_views(self, views: Views) -> Self {
        Pipeline { views, ..self }
    }

    /// How many views of the crop the pose network sees.
    pub fn views(&self) -> Views {
        self.views
    }

    /// Run both stages on `frame`.
    pub fn infer(&self, state: &mut PipelineState, frame: &SensorFrame<'_>) -> PipelineEstimate {
        let PipelineState { visible, thermal, run } = state;
        run_stages(frame, visible, thermal, run, |run, f| self.locator.infer_guarded(&mut run.enc, f, &self.guard), |run, crop, range, w| {
            self.pose.infer_views(run, crop, range, &PinholeCamera::crop(w, IMAGE as u32), self.views)
        })
    }
}

/// The int8 networks of one modality set, bound and checked for each other: [`Pipeline`] with
/// [`Int8Model`] as locator and [`Int8CropModel`] as pose network.
#[derive(Clone, Copy, Debug)]
pub struct Int8Pipeline<'a> {
    locator: Int8Model<'a>,
    pose: Int8CropModel<'a>,
    guard: RangeGuard,
    views: Views,
}

/// All mutable memory of one int8 pipeline pass ([`Int8PipelineState::BYTES`] bytes).
#[derive(Clone)]
pub struct Int8PipelineState {
    /// `[128×128]` the binned visible frame, then its crop.
    visible: [u8; PIXELS],
    /// `[128×128]` the binned thermal frame, then its crop.
    thermal: [u16; PIXELS],
    /// Integer encoder and stem memory (the locator uses the encoder part).
    run: Int8CropRunState,
}

impl Int8PipelineState {
    /// Size in bytes.
    pub const BYTES: usize = core::mem::size_of::<Int8PipelineState>();

    /// A zeroed state (`const`, so it can initialise a `static`).
    pub const fn new() -> Self {
        Int8PipelineState { visible: [0; PIXELS], thermal: [0; PIXELS], run: Int8CropRunState::new() }
    }

    /// The crop the pose network last read (visible, thermal).
    pub fn crops(&self) -> (&[u8; PIXELS], &[u16; PIXELS]) {
        (&self.visible, &self.thermal)
    }
}

impl Default for Int8PipelineState {
    fn default() -> Self {
        Self::new()
    }
}

impl<'a> Int8Pipeline<'a> {
    /// Bind an int8 locator and an int8 pose network ([`Error::PipelineMismatch`] unless both consume
    /// the same modality set).
    pub fn new(locator: Int8Model<'a>, pose: Int8CropModel<'a>, guard: RangeGuard) -> Result<Self, Error> {
        if locator.modalities() != pose.modalities() {
            return Err(Error::PipelineMismatch);
        }
        Ok(Int8Pipeline { locator, pose, guard, views: Views::One })
    }

    /// Validate both int8 blobs and bind them, with the default contention guard.
    ///
    /// ```
    /// use tmf_nostd::crop::SENSOR_PIXELS;
    /// use tmf_nostd::pipeline::{Int8Pipeline, Int8PipelineState, SensorFrame};
    /// #[repr(C, align(16))]
    /// struct Aligned<T: ?Sized>(T);
    /// static LOCATOR: &Aligned<[u8]> =
    ///     &Aligned(*include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/blobs/fusion-random.int8.postcard")));
    /// static POSE: &Aligned<[u8]> =
    ///     &Aligned(*include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/blobs/crop-fusion-random.int8.postcard")));
    /// let pipeline = Int8Pipeline::new_checked(&LOCATOR.0, &POSE.0)?;
    /// let mut state = Box::new(Int8PipelineState::new());
    /// let (visible, thermal) = (vec![40u8; SENSOR_PIXELS], vec![3000u16; SENSOR_PIXELS]);
    /// let frame = SensorFrame { visible: visible.as_slice().try_into()?, thermal: thermal.as_slice().try_into()?, range_m: Some(9.0) };
    /// let est = pipeline.infer(&mut state, &frame);
    /// assert!(est.window.side() >= 32);
    /// // An f32 pose network does not pair with an int8 locator.
    /// static F32: &Aligned<[u8]> =
    ///     &Aligned(*include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/blobs/crop-fusion-random.f32.postcard")));
    /// assert_eq!(Int8Pipeline::new_checked(&LOCATOR.0, &F32.0).err(), Some(tmf_nostd::Error::WrongPrecision));
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn new_checked(locator_blob: &'a [u8], pose_blob: &'a [u8]) -> Result<Self, Error> {
        Self::new(Int8Model::new_checked(locator_blob)?, Int8CropModel::new_checked(pose_blob)?, RangeGuard::DEFAULT)
    }

    /// Which sensors both networks consume.
    pub fn modalities(&self) -> ModalitySet {
        self.pose.modalities()
    }

    /// The same pipeline with the pose network run on `views` of the crop ([`crate::views`];
    /// `Views::One`, one pass, unless set).
    pub fn with_views(self, views: Views) -> Self {
        Int8Pipeline { views, ..self }
    }

    /// How many views of the crop the pose network sees.
    pub fn views(&self) -> Views {
        self.views
    }

    /// Run both stages on `frame`.
    pub fn infer(&self, state: &mut Int8PipelineState, frame: &SensorFrame<'_>) -> PipelineEstimate {
        let Int8PipelineState { visible, thermal, run } = state;
        run_stages(frame, visible, thermal, run, |run, f| self.locator.infer_guarded(run.encoder(), f, &self.guard), |run, crop, range, w| {
            self.pose.infer_views(run, crop, range, &PinholeCamera::crop(w, IMAGE as u32), self.views)
        })
    }
}

/// The schedule of one pass, for either precision: bin, `locate` on the binned frame, size and cut
/// the crop, `pose` on the crop. `visible` and `thermal` hold the binned frame, then the crop.
fn run_stages<R>(
    frame: &SensorFrame<'_>,
    visible: &mut [u8; PIXELS],
    thermal: &mut [u16; PIXELS],
    run: &mut R,
    locate: impl FnOnce(&mut R, &Frame<'_>) -> Estimate,
    pose: impl FnOnce(&mut R, CropImages<'_>, Option<f32>, &CropWindow) -> CropEstimate,
) -> PipelineEstimate {
    bin4(frame.visible, visible);
    bin4(frame.thermal, thermal);
    let binned = Frame { visible: &*visible, thermal: &*thermal, range_m: frame.range_m };
    let locator = locate(run, &binned);
    let centroid = locator.translation_m;
    // The flags say whether the guard admitted a usable range (the visual baseline never uses one).
    let admitted = locator.flags.range_used.then_some(frame.range_m).flatten();
    let (distance, range_sized) = match admitted {
        Some(r) => (r, true),
        None => (centroid.norm(), false),
    };
    let window = crop_for(&centroid, distance);
    crop(frame.visible, &window, visible);
    crop(frame.thermal, &window, thermal);
    let pose = pose(run, CropImages { visible, thermal }, admitted, &window);
    PipelineEstimate { pose, locator, window, crop_distance_m: distance, range_sized }
}
