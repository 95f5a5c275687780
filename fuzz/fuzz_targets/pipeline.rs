//! Fuzz locate → crop → estimate: arbitrary 512×512 sensor frames through the shipped pipelines,
//! and arbitrary bytes as either blob of a pipeline.
//!
//! Input: byte 0 picks the mode.
//! - bit 2 picks the precision (f32 / int8: `Pipeline` / `Int8Pipeline`, the shipped blobs).
//! - bit 1 clear (inference): bit 0 picks the pipeline (fusion / visual, the shipped weights),
//!   bytes 1..5 are the range as f32 bits (NaN, ±Inf, subnormals, negatives), byte 5 says whether
//!   a range is present, and the rest fills the visible frame and then the thermal frame
//!   (little-endian u16, all 16 bits), repeating the bytes if short.
//! - bit 1 set (loader): the rest is a blob, bound as the pose network beside the shipped fusion
//!   locator and as the locator beside the shipped fusion pose network, of the precision bit 2 picks.
//!
//! Properties checked: no panic; the pose and the locator's estimate finite or flagged invalid;
//! the crop window inside the crop's side limits; a range that is not a usable measurement never
//! sizes the crop; the same frame gives the same bits twice; any pair that binds runs.
#![no_main]

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use tmf_nostd::crop::{SENSOR_PIXELS, SIDE_MAX, SIDE_MIN};
use tmf_nostd::pipeline::{Int8Pipeline, Int8PipelineState, Pipeline, PipelineEstimate, PipelineState, SensorFrame};

/// `[fusion locator, fusion pose, visual locator, visual pose]` in f32, then the same in int8.
const BLOBS: [&[u8]; 8] = [
    include_bytes!("../../weights/tmf-net-s.f32.postcard"),
    include_bytes!("../../weights/tmf-net-s-crop.f32.postcard"),
    include_bytes!("../../weights/visual-baseline.f32.postcard"),
    include_bytes!("../../weights/visual-baseline-crop.f32.postcard"),
    include_bytes!("../../weights/tmf-net-s.int8.postcard"),
    include_bytes!("../../weights/tmf-net-s-crop.int8.postcard"),
    include_bytes!("../../weights/visual-baseline.int8.postcard"),
    include_bytes!("../../weights/visual-baseline-crop.int8.postcard"),
];

#[path = "aligned.rs"]
mod aligned;

/// The blobs copied once into aligned storage.
fn blob(i: usize) -> &'static [u8] {
    static A: OnceLock<[aligned::Aligned; 8]> = OnceLock::new();
    A.get_or_init(|| BLOBS.map(aligned::Aligned::new))[i].bytes()
}

/// A bound pipeline of either precision.
enum Any<'a> {
    F32(Pipeline<'a>),
    Int8(Int8Pipeline<'a>),
}

impl Any<'_> {
    fn infer(&self, frame: &SensorFrame<'_>) -> PipelineEstimate {
        match self {
            Any::F32(p) => p.infer(&mut Box::new(PipelineState::new()), frame),
            Any::Int8(p) => p.infer(&mut Box::new(Int8PipelineState::new()), frame),
        }
    }
}

/// Bind a pair in the precision `int8` says.
fn bind<'a>(int8: bool, locator: &'a [u8], pose: &'a [u8]) -> Option<Any<'a>> {
    if int8 {
        Int8Pipeline::new_checked(locator, pose).ok().map(Any::Int8)
    } else {
        Pipeline::new_checked(locator, pose).ok().map(Any::F32)
    }
}

/// Run one frame twice through `p`, checking the output contract.
fn check(p: &Any<'_>, frame: &SensorFrame<'_>) {
    let a = p.infer(frame);
    let b = p.infer(frame);
    assert!(a.pose.finite_or_flagged(), "{a:?}");
    assert!(a.locator.finite_or_flagged(), "{a:?}");
    assert!((SIDE_MIN..=SIDE_MAX).contains(&a.window.side()), "{:?}", a.window);
    assert_eq!(format!("{a:?}"), format!("{b:?}"), "not deterministic");
    let usable = frame.range_m.is_some_and(|r| r.is_finite() && r > 0.0);
    assert!(usable || !a.range_sized, "an unusable range sized the crop: {a:?}");
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, body)) = data.split_first() else { return };
    let int8 = mode & 4 == 4;
    let base = if int8 { 4 } else { 0 };
    if mode & 2 == 2 {
        let copy = aligned::Aligned::new(body);
        let bytes = copy.bytes();
        let visible = vec![0x60u8; SENSOR_PIXELS];
        let thermal = vec![6000u16; SENSOR_PIXELS];
        let frame = SensorFrame {
            visible: visible.as_slice().try_into().unwrap(),
            thermal: thermal.as_slice().try_into().unwrap(),
            range_m: Some(9.0),
        };
        if let Some(p) = bind(int8, blob(base), bytes) {
            check(&p, &frame);
        }
        if let Some(p) = bind(int8, bytes, blob(base + 1)) {
            check(&p, &frame);
        }
        return;
    }
    if body.len() < 6 {
        return;
    }
    let which = base + usize::from(mode & 1) * 2;
    let range = f32::from_le_bytes([body[0], body[1], body[2], body[3]]);
    let range_m = (body[4] & 1 == 1).then_some(range);
    let mut src = body[5..].iter().copied().cycle();
    let visible: Vec<u8> = (0..SENSOR_PIXELS).map(|_| src.next().unwrap_or(0)).collect();
    let thermal: Vec<u16> =
        (0..SENSOR_PIXELS).map(|_| u16::from_le_bytes([src.next().unwrap_or(0), src.next().unwrap_or(0)])).collect();
    let frame = SensorFrame {
        visible: visible.as_slice().try_into().unwrap(),
        thermal: thermal.as_slice().try_into().unwrap(),
        range_m,
    };
    let p = bind(int8, blob(which), blob(which + 1)).expect("shipped pipeline binds");
    check(&p, &frame);
});
