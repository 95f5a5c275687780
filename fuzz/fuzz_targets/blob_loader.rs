//! Fuzz the blob loader: arbitrary bytes into every entry point that accepts a blob.
//!
//! Input: byte 0 picks the mode, the rest is the blob.
//! - mode bit 0 clear: the bytes as given (exercises the magic, length and CRC checks);
//! - mode bit 0 set: the trailing whole-blob CRC is recomputed first, so that mutations of
//!   the header (shapes, offsets, alignment, quantisation parameters) reach the structural
//!   checks behind the checksum instead of all dying at it.
//!
//! Properties checked: no panic; any blob a loader (`Model`, `Int8Model`, `CropModel`) accepts
//! runs one inference to finite or flagged-invalid outputs; a scrubber made from an accepted blob
//! passes a full cycle over the unchanged bytes (the loader and the scrubber agree).
#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "aligned.rs"]
mod aligned;
use tmf_nostd::crop::CropWindow;
use tmf_nostd::{blob::Blob, scrub::Scrubber, CropModel, CropRunState, Frame, Int8Model, Int8RunState, Model, RunState, PIXELS};


fuzz_target!(|data: &[u8]| {
    let Some((&mode, body)) = data.split_first() else { return };
    // The loader needs 16-byte alignment for in-place views: copy into u128 storage, as a
    // flight image would place the blob in flash.
    let mut copy = aligned::Aligned::new(body);
    let bytes = copy.bytes_mut();
    if mode & 1 == 1 && bytes.len() >= 4 {
        let n = bytes.len() - 4;
        let crc = tmf_nostd::blob::CRC32.checksum(&bytes[..n]);
        bytes[n..].copy_from_slice(&crc.to_le_bytes());
    }
    let bytes: &[u8] = bytes;

    if let Ok(blob) = Blob::parse(bytes) {
        let _ = blob.info();
        for entry in blob.entries() {
            let _ = blob.tensor(&entry);
        }
    }
    let visible = [0x80u8; PIXELS];
    let thermal = [8000u16; PIXELS];
    let frame = Frame { visible: &visible, thermal: &thermal, range_m: Some(10.0) };
    let mut accepted = false;
    if let Ok(model) = Model::new_checked(bytes) {
        accepted = true;
        let mut state = Box::new(RunState::new());
        assert!(model.infer(&mut state, &frame).finite_or_flagged());
    }
    if let Ok(model) = Int8Model::new_checked(bytes) {
        accepted = true;
        let mut state = Box::new(Int8RunState::new());
        assert!(model.infer(&mut state, &frame).finite_or_flagged());
    }
    if let Ok(model) = CropModel::new_checked(bytes) {
        accepted = true;
        let mut state = Box::new(CropRunState::new());
        let window = CropWindow::from_centre(256.0, 256.0, 172.0);
        assert!(model.infer(&mut state, &frame, &window).finite_or_flagged());
    }
    match Scrubber::new_checked(bytes) {
        Ok(mut scrub) => assert!(scrub.cycle(bytes).is_ok(), "scrubber rejects the blob it accepted"),
        Err(_) => assert!(!accepted, "a loader accepted a blob the scrubber rejects"),
    }
});
