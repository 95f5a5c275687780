//! The pipeline's C ABI (`tmf_pipeline_*`) exercised from Rust through the exported functions, as
//! C calls them: the pipeline's golden tier 2 bit for bit (the 20 fusion tier-1 inputs upsampled
//! 4× to sensor frames, `fixtures/tier2/pipeline-fusion.json`), the int8 pipeline bit for bit
//! against the crate's, the typed errors of a bad pair
//! (which blob, and why), and every caller error, with nothing written on failure.

use std::path::PathBuf;
use tmf_ffi::*;
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::{Tier1, Tier2};
use tmf_status::*;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn read(path: &str) -> AlignedBytes {
    AlignedBytes::read(&root().join(path)).unwrap()
}

fn zeroed() -> (Box<tmf_pipeline>, Box<tmf_pipeline_state>) {
    (Box::new(tmf_pipeline { _opaque: [0; TMF_PIPELINE_BYTES / 8] }), Box::new(tmf_pipeline_state { _opaque: [0; TMF_PIPELINE_STATE_BYTES / 4] }))
}

fn load(p: &mut tmf_pipeline, locator: &[u8], pose: &[u8]) -> (tmf_status, tmf_pipeline_load_detail) {
    let mut d = tmf_pipeline_load_detail { blob: 9, detail: tmf_load_detail { value: 1, stored: 1, tensor: [1; TMF_TENSOR_NAME_BYTES] } };
    // SAFETY: live references and buffers; the blobs outlive every use of the pipeline.
    let s = unsafe { tmf_pipeline_load(p, locator.as_ptr(), locator.len(), pose.as_ptr(), pose.len(), &mut d) };
    (s, d)
}

fn upsample<T: Copy + Default>(img: &[T]) -> Vec<T> {
    (0..TMF_SENSOR_PIXELS).map(|i| img[(i / TMF_SENSOR_SIDE / 4) * TMF_IMAGE_SIDE + (i % TMF_SENSOR_SIDE) / 4]).collect()
}

/// The pipeline tier-2 words (`tests/pipeline.rs` `pipeline_bits`) the C struct carries: the window,
/// the crop distance, the LRF sizing, the locator's 24 words and the pose's 46 (not the crops' CRCs,
/// words 3 and 4, which stay inside the opaque state).
fn words(e: &tmf_pipeline_estimate) -> Vec<u32> {
    let l = &e.locator;
    let f = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let mut w = vec![e.crop_x0 as u32, e.crop_y0 as u32, e.crop_side, e.crop_distance_m.to_bits(), e.range_sized];
    for part in [&l.raw_translation[..], &l.raw_rotation, &l.raw_pointing, &l.translation_m, &l.rotation, &l.pointing, &[l.pointing_error_rad]] {
        w.extend(f(part));
    }
    w.push(l.flags);
    for part in [&e.raw_keypoints[..], &e.raw_tie_break, &e.translation_m, &e.rotation, &e.centroid_m, &e.pointing, &[e.pointing_error_rad, e.rms_px]] {
        w.extend(f(part));
    }
    w.extend([e.symmetry, e.flags]);
    w
}

fn frozen_words(bits: &[String]) -> Vec<u32> {
    let all: Vec<u32> = bits.iter().map(|b| u32::from_str_radix(b.trim_start_matches("0x"), 16).unwrap()).collect();
    all.iter().enumerate().filter(|(i, _)| *i != 3 && *i != 4).map(|(_, w)| *w).collect()
}

#[test]
fn pipeline_tier2_bit_for_bit_through_the_c_abi() {
    let (locator, pose) = (read("fixtures/blobs/fusion-random.f32.postcard"), read("fixtures/blobs/crop-fusion-random.f32.postcard"));
    let (mut p, mut state) = zeroed();
    assert_eq!(load(&mut p, locator.as_bytes(), pose.as_bytes()).0, TMF_OK);
    // SAFETY: live reference.
    assert_eq!(unsafe { tmf_pipeline_state_init(&mut *state) }, TMF_OK);
    let tier1 = Tier1::read(&root().join("fixtures/tier1/fusion.safetensors")).unwrap();
    let tier2: Tier2 = serde_json::from_slice(&std::fs::read(root().join("fixtures/tier2/pipeline-fusion.json")).unwrap()).unwrap();
    assert_eq!(tier1.cases.len(), tier2.cases.len());
    let mut sized = 0;
    for (case, frozen) in tier1.cases.iter().zip(&tier2.cases) {
        let (v, t) = (upsample(&case.visible[..]), upsample(&case.thermal[..]));
        let f = tmf_sensor_frame { visible: v.as_ptr(), thermal: t.as_ptr(), range_m: case.range_m.unwrap_or(0.0), range_present: u32::from(case.range_m.is_some()) };
        let mut out = tmf_pipeline_estimate::default();
        // SAFETY: live references; the frames outlive the call.
        assert_eq!(unsafe { tmf_pipeline_infer(&*p, &mut *state, &f, &mut out) }, TMF_OK);
        assert_eq!(words(&out), frozen_words(&frozen.bits), "{}", case.name);
        // The keypoints in crop pixels are the raw head denormalised.
        for (px, raw) in out.keypoints_px.iter().zip(&out.raw_keypoints) {
            assert!((px - (64.0 + 64.0 * raw)).abs() <= 1e-3 * (1.0 + px.abs()), "{}: {px} vs {raw}", case.name);
        }
        sized += out.range_sized;
    }
    assert!(sized > 0, "no case's crop was sized by the range");
}

#[test]
fn the_int8_pipeline_through_the_c_abi_is_the_crates() {
    use tmf_nostd::pipeline::{Int8Pipeline, Int8PipelineState, SensorFrame};
    let (locator, pose) = (read("weights/tmf-net-s.int8.postcard"), read("fixtures/blobs/crop-fusion-random.int8.postcard"));
    let (mut p, mut state) = zeroed();
    assert_eq!(load(&mut p, locator.as_bytes(), pose.as_bytes()).0, TMF_OK);
    let crate_pipeline = Int8Pipeline::new_checked(locator.as_bytes(), pose.as_bytes()).unwrap();
    let mut crate_state = Box::new(Int8PipelineState::new());
    let tier1 = Tier1::read(&root().join("fixtures/tier1/fusion.safetensors")).unwrap();
    let mut sized = 0;
    for case in &tier1.cases {
        let (v, t) = (upsample(&case.visible[..]), upsample(&case.thermal[..]));
        let f = tmf_sensor_frame { visible: v.as_ptr(), thermal: t.as_ptr(), range_m: case.range_m.unwrap_or(0.0), range_present: u32::from(case.range_m.is_some()) };
        let mut out = tmf_pipeline_estimate::default();
        // SAFETY: live references; the frames outlive the call.
        assert_eq!(unsafe { tmf_pipeline_infer(&*p, &mut *state, &f, &mut out) }, TMF_OK);
        // The same bits as the crate's int8 pipeline (itself bit-exact against the numpy reference,
        // tests/pipeline_reference.rs), which the f32 pipeline does not give.
        let frame = SensorFrame { visible: v.as_slice().try_into().unwrap(), thermal: t.as_slice().try_into().unwrap(), range_m: case.range_m };
        let e = crate_pipeline.infer(&mut crate_state, &frame);
        assert_eq!(out.raw_keypoints.map(f32::to_bits), e.pose.raw.keypoints.map(f32::to_bits), "{}", case.name);
        assert_eq!(out.raw_tie_break.map(f32::to_bits), e.pose.raw.tie_break.map(f32::to_bits), "{}", case.name);
        assert_eq!((out.crop_x0, out.crop_y0, out.crop_side), (e.window.x0(), e.window.y0(), e.window.side()), "{}", case.name);
        assert_eq!(out.locator.raw_translation.map(f32::to_bits), e.locator.raw.translation.map(f32::to_bits), "{}", case.name);
        // Int8 raw outputs are Q16 values: exact multiples of 2^-16.
        assert!(out.raw_keypoints.iter().all(|v| (v * 65536.0).fract() == 0.0), "{}", case.name);
        sized += out.range_sized;
    }
    assert!(sized > 0, "some crops are sized by the range");
    // An f32 pose network beside an int8 locator is the pose blob's precision error.
    let f32_pose = read("fixtures/blobs/crop-fusion-random.f32.postcard");
    let (s, d) = load(&mut p, locator.as_bytes(), f32_pose.as_bytes());
    assert_eq!((s, d.blob), (TMF_ERR_BLOB_WRONG_PRECISION, 2));
}

#[test]
fn a_bad_pair_is_a_typed_error_naming_the_blob_and_changes_nothing() {
    let fusion = read("weights/tmf-net-s.f32.postcard");
    let visual = read("weights/visual-baseline.f32.postcard");
    let pose = read("fixtures/blobs/crop-fusion-random.f32.postcard");
    let int8 = read("fixtures/blobs/fusion-random.int8.postcard");
    let (mut p, _) = zeroed();
    assert_eq!(load(&mut p, fusion.as_bytes(), pose.as_bytes()), (TMF_OK, tmf_pipeline_load_detail { blob: 0, detail: tmf_load_detail { value: 0, stored: 0, tensor: [0; 33] } }));
    let snapshot = p._opaque;
    assert_eq!(load(&mut p, visual.as_bytes(), pose.as_bytes()).0, TMF_ERR_PIPELINE_MISMATCH);
    assert_eq!(load(&mut p, visual.as_bytes(), pose.as_bytes()).1.blob, 0, "the pair, not one blob");
    assert_eq!(load(&mut p, int8.as_bytes(), pose.as_bytes()).0, TMF_ERR_BLOB_WRONG_PRECISION);
    let (s, d) = load(&mut p, pose.as_bytes(), pose.as_bytes());
    assert_eq!((s, d.blob), (TMF_ERR_BLOB_WRONG_STAGE, 1), "a crop blob as the locator");
    let (s, d) = load(&mut p, fusion.as_bytes(), fusion.as_bytes());
    assert_eq!((s, d.blob), (TMF_ERR_BLOB_WRONG_STAGE, 2), "a full-frame blob as the pose network");
    let mut bad = pose.clone();
    let n = bad.as_bytes().len();
    bad.as_bytes_mut()[n - 1] ^= 1;
    let (s, d) = load(&mut p, fusion.as_bytes(), bad.as_bytes());
    assert_eq!((s, d.blob), (TMF_ERR_BLOB_CHECKSUM, 2));
    assert_eq!(d.detail.stored ^ d.detail.value, 1 << 24);
    // SAFETY: NULL pointers are part of the contract.
    unsafe {
        assert_eq!(tmf_pipeline_load(&mut *p, std::ptr::null(), 0, pose.as_bytes().as_ptr(), n, std::ptr::null_mut()), TMF_ERR_NULL_POINTER);
        assert_eq!(tmf_pipeline_load(&mut *p, fusion.as_bytes().as_ptr(), usize::MAX, pose.as_bytes().as_ptr(), n, std::ptr::null_mut()), TMF_ERR_BLOB_TOO_LARGE);
        assert_eq!(tmf_pipeline_load(std::ptr::null_mut(), fusion.as_bytes().as_ptr(), 1, pose.as_bytes().as_ptr(), n, std::ptr::null_mut()), TMF_ERR_NULL_POINTER);
    }
    assert_eq!(p._opaque, snapshot, "no failed load changed the loaded pipeline");
}

#[test]
fn infer_rejects_bad_arguments_without_writing() {
    let (locator, pose) = (read("weights/tmf-net-s.f32.postcard"), read("fixtures/blobs/crop-fusion-random.f32.postcard"));
    let (mut p, mut state) = zeroed();
    let visible = vec![40u8; TMF_SENSOR_PIXELS];
    let thermal = vec![5000u16; TMF_SENSOR_PIXELS + 1];
    let mut f = tmf_sensor_frame { visible: visible.as_ptr(), thermal: thermal.as_ptr(), range_m: 9.0, range_present: 1 };
    let sentinel = tmf_pipeline_estimate { flags: 0xdead, ..Default::default() };
    let mut out = sentinel;
    // SAFETY: every pointer is NULL or from a live reference/buffer of the documented size.
    unsafe {
        assert_eq!(tmf_pipeline_infer(&*p, &mut *state, &f, &mut out), TMF_ERR_NOT_LOADED, "zeroed storage");
        assert_eq!(load(&mut p, locator.as_bytes(), pose.as_bytes()).0, TMF_OK);
        assert_eq!(tmf_pipeline_infer(std::ptr::null(), &mut *state, &f, &mut out), TMF_ERR_NULL_POINTER);
        assert_eq!(tmf_pipeline_infer(&*p, std::ptr::null_mut(), &f, &mut out), TMF_ERR_NULL_POINTER);
        assert_eq!(tmf_pipeline_infer(&*p, &mut *state, std::ptr::null(), &mut out), TMF_ERR_NULL_POINTER);
        assert_eq!(tmf_pipeline_infer(&*p, &mut *state, &f, std::ptr::null_mut()), TMF_ERR_NULL_POINTER);
        f.range_present = 7;
        assert_eq!(tmf_pipeline_infer(&*p, &mut *state, &f, &mut out), TMF_ERR_BAD_RANGE_FLAG);
        f.range_present = 1;
        f.thermal = thermal.as_ptr().cast::<u8>().add(1).cast();
        assert_eq!(tmf_pipeline_infer(&*p, &mut *state, &f, &mut out), TMF_ERR_MISALIGNED);
        f.thermal = thermal.as_ptr();
        let inside = (&mut *state as *mut tmf_pipeline_state).cast::<tmf_pipeline_estimate>();
        assert_eq!(tmf_pipeline_infer(&*p, &mut *state, &f, inside), TMF_ERR_ALIASING);
        f.visible = (&*state as *const tmf_pipeline_state).cast::<u8>().add(128);
        assert_eq!(tmf_pipeline_infer(&*p, &mut *state, &f, &mut out), TMF_ERR_ALIASING);
        f.visible = visible.as_ptr();
        assert_eq!(out, sentinel, "no failed call wrote the estimate");

        assert_eq!(tmf_pipeline_infer(&*p, &mut *state, &f, &mut out), TMF_OK);
        assert!((32..=1024).contains(&out.crop_side));
        // A NaN range is rejected by the locator and never sizes the crop.
        f.range_m = f32::NAN;
        assert_eq!(tmf_pipeline_infer(&*p, &mut *state, &f, &mut out), TMF_OK);
        assert_eq!((out.range_sized, out.locator.flags & TMF_FLAG_RANGE_REJECTED), (0, TMF_FLAG_RANGE_REJECTED));
        assert_eq!(tmf_pipeline_unload(&mut *p), TMF_OK);
        assert_eq!(tmf_pipeline_infer(&*p, &mut *state, &f, &mut out), TMF_ERR_NOT_LOADED);
        assert_eq!(tmf_pipeline_unload(std::ptr::null_mut()), TMF_ERR_NULL_POINTER);
        assert_eq!(tmf_pipeline_state_init(std::ptr::null_mut()), TMF_ERR_NULL_POINTER);
    }
}

#[test]
fn set_views_runs_the_crates_views_and_rejects_a_bad_count() {
    use tmf_nostd::pipeline::{Pipeline, PipelineState, SensorFrame};
    use tmf_nostd::views::Views;
    let (locator, pose) = (read("weights/tmf-net-s.f32.postcard"), read("weights/tmf-net-s-crop.f32.postcard"));
    let (mut p, mut state) = zeroed();
    // SAFETY (every call below): live references; the frames and blobs outlive the calls.
    assert_eq!(unsafe { tmf_pipeline_set_views(&mut *p, 4) }, TMF_ERR_NOT_LOADED);
    assert_eq!(unsafe { tmf_pipeline_set_views(std::ptr::null_mut(), 4) }, TMF_ERR_NULL_POINTER);
    assert_eq!(load(&mut p, locator.as_bytes(), pose.as_bytes()).0, TMF_OK);
    let crate_pipeline = Pipeline::new_checked(locator.as_bytes(), pose.as_bytes()).unwrap();
    let tier1 = Tier1::read(&root().join("fixtures/tier1/fusion.safetensors")).unwrap();
    let case = tier1.cases.iter().find(|c| c.name == "scene-3").unwrap();
    let (v, t) = (upsample(&case.visible[..]), upsample(&case.thermal[..]));
    let f = tmf_sensor_frame { visible: v.as_ptr(), thermal: t.as_ptr(), range_m: case.range_m.unwrap_or(0.0), range_present: u32::from(case.range_m.is_some()) };
    let frame = SensorFrame { visible: v.as_slice().try_into().unwrap(), thermal: t.as_slice().try_into().unwrap(), range_m: case.range_m };
    let run = |p: &tmf_pipeline, state: &mut tmf_pipeline_state| {
        let mut out = tmf_pipeline_estimate::default();
        assert_eq!(unsafe { tmf_pipeline_infer(p, state, &f, &mut out) }, TMF_OK);
        words(&out)
    };
    let one = run(&p, &mut state);
    for (n, views) in [(2, Views::Two), (4, Views::Four), (1, Views::One)] {
        assert_eq!(unsafe { tmf_pipeline_set_views(&mut *p, n) }, TMF_OK);
        let e = crate_pipeline.with_views(views).infer(&mut Box::new(PipelineState::new()), &frame);
        let got = run(&p, &mut state);
        assert_eq!(got[got.len() - 2], u32::from(e.pose.symmetry), "{n}");
        // The pose's translation and rotation words (then centroid 3, pointing 4, two errors, symmetry, flags).
        let at = got.len() - 18;
        assert_eq!(got[at..at + 3], [e.pose.translation_m.x, e.pose.translation_m.y, e.pose.translation_m.z].map(f32::to_bits), "{n}");
        assert_eq!(got[at + 3..at + 7], [e.pose.rotation.w, e.pose.rotation.i, e.pose.rotation.j, e.pose.rotation.k].map(f32::to_bits), "{n}");
        assert_eq!(n == 1, got == one, "{n}");
    }
    // A count other than 1, 2 or 4 changes nothing: the pipeline keeps its views.
    assert_eq!(unsafe { tmf_pipeline_set_views(&mut *p, 4) }, TMF_OK);
    let four = run(&p, &mut state);
    for bad in [0, 3, 8, u32::MAX] {
        assert_eq!(unsafe { tmf_pipeline_set_views(&mut *p, bad) }, TMF_ERR_BAD_VIEWS);
        assert_eq!(run(&p, &mut state), four, "{bad}");
    }
    // A reload binds one view again.
    assert_eq!(load(&mut p, locator.as_bytes(), pose.as_bytes()).0, TMF_OK);
    assert_eq!(run(&p, &mut state), one);
}
