//! Fuzz inference on arbitrary sensor inputs with valid models.
//!
//! Input: byte 0 picks the model (fusion/visual × f32/int8), bytes 1..5 are the range as f32
//! bits (any bits: NaN, ±Inf, subnormals, negatives), byte 5 says whether a range is present,
//! and the rest fills the visible image and then the thermal image (little-endian u16, all
//! 16 bits, so counts above the 14-bit full scale occur), repeating the bytes if short.
//!
//! Properties checked: no panic; every output finite or flagged invalid; a range that is not
//! a usable measurement is flagged and not used; the same input gives the same bits twice.
#![no_main]

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use tmf_nostd::{Frame, Int8Model, Int8RunState, Model, RunState, PIXELS};

const BLOBS: [&[u8]; 4] = [
    include_bytes!("../../fixtures/blobs/fusion-random.f32.postcard"),
    include_bytes!("../../fixtures/blobs/visual-random.f32.postcard"),
    include_bytes!("../../fixtures/blobs/fusion-random.int8.postcard"),
    include_bytes!("../../fixtures/blobs/visual-random.int8.postcard"),
];

#[path = "aligned.rs"]
mod aligned;

/// The blobs copied once into aligned storage.
fn blob(i: usize) -> &'static [u8] {
    static A: OnceLock<[aligned::Aligned; 4]> = OnceLock::new();
    A.get_or_init(|| BLOBS.map(aligned::Aligned::new))[i].bytes()
}


fuzz_target!(|data: &[u8]| {
    if data.len() < 7 {
        return;
    }
    let which = usize::from(data[0] % 4);
    let range = f32::from_le_bytes([data[1], data[2], data[3], data[4]]);
    let range_m = (data[5] & 1 == 1).then_some(range);
    let fill = &data[6..];
    let mut visible = [0u8; PIXELS];
    let mut thermal = [0u16; PIXELS];
    let mut src = fill.iter().copied().cycle();
    for p in visible.iter_mut() {
        *p = src.next().unwrap_or(0);
    }
    for p in thermal.iter_mut() {
        *p = u16::from_le_bytes([src.next().unwrap_or(0), src.next().unwrap_or(0)]);
    }
    let frame = Frame { visible: &visible, thermal: &thermal, range_m };
    let (a, b) = if which < 2 {
        let model = Model::new_checked(blob(which)).expect("fixture blob loads");
        let mut state = Box::new(RunState::new());
        (model.infer(&mut state, &frame), model.infer(&mut state, &frame))
    } else {
        let model = Int8Model::new_checked(blob(which)).expect("fixture blob loads");
        let mut state = Box::new(Int8RunState::new());
        (model.infer(&mut state, &frame), model.infer(&mut state, &frame))
    };
    assert!(a.finite_or_flagged(), "{a:?}");
    assert_eq!(format!("{a:?}"), format!("{b:?}"), "not deterministic");
    let usable = range_m.is_some_and(|r| r.is_finite() && r > 0.0);
    if which % 2 == 0 {
        assert_eq!(a.flags.range_used, usable);
        assert_eq!(a.flags.range_rejected, range_m.is_some() && !usable);
    } else {
        assert!(!a.flags.range_used && !a.flags.range_rejected);
    }
});
