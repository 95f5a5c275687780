//! Fuzz locate → crop → estimate: arbitrary 512×512 sensor frames through the shipped pipelines,
//! and arbitrary bytes as either blob of a pipeline.
//!
//! Input: byte 0 picks the mode.
//! - bit 1 clear (inference): bit 0 picks the pipeline (fusion / visual, the shipped weights),
//!   bytes 1..5 are the range as f32 bits (NaN, ±Inf, subnormals, negatives), byte 5 says whether
//!   a range is present, and the rest fills the visible frame and then the thermal frame
//!   (little-endian u16, all 16 bits), repeating the bytes if short.
//! - bit 1 set (loader): the rest is a blob, bound as the pose network beside the shipped fusion
//!   locator and as the locator beside the shipped fusion pose network.
//!
//! Properties checked: no panic; the pose and the locator's estimate finite or flagged invalid;
//! the crop window inside the crop's side limits; a range that is not a usable measurement never
//! sizes the crop; the same frame gives the same bits twice; any pair that binds runs.
#![no_main]

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use tmf_nostd::crop::{SENSOR_PIXELS, SIDE_MAX, SIDE_MIN};
use tmf_nostd::pipeline::{Pipeline, PipelineState, SensorFrame};

/// `[fusion locator, fusion pose, visual locator, visual pose]`.
const BLOBS: [&[u8]; 4] = [
    include_bytes!("../../weights/tmf-net-s.f32.postcard"),
    include_bytes!("../../weights/tmf-net-s-crop.f32.postcard"),
    include_bytes!("../../weights/visual-baseline.f32.postcard"),
    include_bytes!("../../weights/visual-baseline-crop.f32.postcard"),
];

#[path = "aligned.rs"]
mod aligned;

/// The blobs copied once into aligned storage.
fn blob(i: usize) -> &'static [u8] {
    static A: OnceLock<[aligned::Aligned; 4]> = OnceLock::new();
    A.get_or_init(|| BLOBS.map(aligned::Aligned::new))[i].bytes()
}

/// Run one frame twice through `p`, checking the output contract.
fn check(p: &Pipeline<'_>, frame: &SensorFrame<'_>) {
    let mut state = Box::new(PipelineState::new());
    let a = p.infer(&mut state, frame);
    let b = p.infer(&mut state, frame);
    assert!(a.pose.finite_or_flagged(), "{a:?}");
    assert!(a.locator.finite_or_flagged(), "{a:?}");
    assert!((SIDE_MIN..=SIDE_MAX).contains(&a.window.side()), "{:?}", a.window);
    assert_eq!(format!("{a:?}"), format!("{b:?}"), "not deterministic");
    let usable = frame.range_m.is_some_and(|r| r.is_finite() && r > 0.0);
    assert!(usable || !a.range_sized, "an unusable range sized the crop: {a:?}");
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, body)) = data.split_first() else { return };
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
        if let Ok(p) = Pipeline::new_checked(blob(0), bytes) {
            check(&p, &frame);
        }
        if let Ok(p) = Pipeline::new_checked(bytes, blob(1)) {
            check(&p, &frame);
        }
        return;
    }
    if body.len() < 6 {
        return;
    }
    let which = usize::from(mode & 1) * 2;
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
    let p = Pipeline::new_checked(blob(which), blob(which + 1)).expect("shipped pipeline binds");
    check(&p, &frame);
});
