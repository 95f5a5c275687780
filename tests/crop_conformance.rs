//! The crate's sensor binning and crop (`tmf_nostd::crop`) reproduce, bit for bit, the independent numpy
//! reference (`training/crop_ref.py`, written from `docs/crop-spec.md`) on every fixture window: integer
//! windows at the edge cases and windows from float centres (rounding ties, non-finite inputs).

use safetensors::SafeTensors;
use std::path::PathBuf;
use tmf_nostd::crop::{bin4, crop, CropWindow, SENSOR_PIXELS};
use tmf_nostd::PIXELS;

fn fixture() -> Vec<u8> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/crop/crop.safetensors");
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The fixture's frame: xorshift32 (13, 17, 5) seeded `seed · 2654435761 + 1`, as `crop_ref.py` makes it.
fn frame(seed: u32) -> (Vec<u8>, Vec<u16>) {
    let mut x = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
    let raw: Vec<u32> = (0..SENSOR_PIXELS)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x
        })
        .collect();
    (
        raw.iter().map(|&r| (r % 256) as u8).collect(),
        raw.iter().map(|&r| (r % 16384) as u16).collect(),
    )
}

fn u16s(b: &[u8]) -> Vec<u16> {
    b.chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect()
}

fn i32s(b: &[u8]) -> Vec<i32> {
    b.chunks_exact(4)
        .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

#[test]
fn binning_and_crops_bit_exact_against_numpy() {
    let bytes = fixture();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let names: Vec<String> = meta.metadata().as_ref().unwrap()["windows"]
        .split(',')
        .map(String::from)
        .collect();
    assert!(names.len() >= 14, "{} windows", names.len());
    let (vis, tir) = frame(1);
    let vis: &[u8; SENSOR_PIXELS] = vis.as_slice().try_into().unwrap();
    let tir: &[u16; SENSOR_PIXELS] = tir.as_slice().try_into().unwrap();
    let get = |n: &str| st.tensor(n).unwrap().data().to_vec();

    let mut bv = [0u8; PIXELS];
    let mut bt = [0u16; PIXELS];
    bin4(vis, &mut bv);
    bin4(tir, &mut bt);
    assert_eq!(
        bv.as_slice(),
        get("bin4.visible").as_slice(),
        "binning, visible"
    );
    assert_eq!(
        bt.as_slice(),
        u16s(&get("bin4.thermal")).as_slice(),
        "binning, thermal"
    );

    let mut bad = Vec::new();
    for name in &names {
        let want = i32s(&get(&format!("{name}.window")));
        let centre = f32s(&get(&format!("{name}.centre")));
        let w = if centre.iter().all(|c| c.is_nan()) {
            CropWindow::new_checked(want[0], want[1], want[2] as u32).unwrap()
        } else {
            CropWindow::from_centre(centre[0], centre[1], centre[2])
        };
        assert_eq!(
            [w.x0(), w.y0(), w.side() as i32],
            want[..],
            "{name}: window"
        );
        let mut cv = [0u8; PIXELS];
        let mut ct = [0u16; PIXELS];
        crop(vis, &w, &mut cv);
        crop(tir, &w, &mut ct);
        if cv.as_slice() != get(&format!("{name}.visible")).as_slice()
            || ct.as_slice() != u16s(&get(&format!("{name}.thermal"))).as_slice()
        {
            bad.push(name.clone());
        }
    }
    assert!(bad.is_empty(), "crops differ from numpy on {bad:?}");
}

#[test]
fn fixture_covers_the_edge_cases() {
    let bytes = fixture();
    let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let names = meta.metadata().as_ref().unwrap()["windows"].clone();
    for needed in [
        "smallest",
        "largest",
        "leaving",
        "pixel",
        "non_finite",
        "ties",
    ] {
        assert!(names.contains(needed), "no {needed} window in {names}");
    }
}
