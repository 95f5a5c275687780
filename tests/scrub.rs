//! SEU scrubbing (docs/architecture.md, reliability): a clean blob scrubs clean, every single-bit flip is found
//! within one cycle and the failing tensor is named.

use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_host::blob_writer::{decode_header, encode, BlobMeta, Tensor};
use tmf_nostd::scrub::{ScrubError, Scrubber};
use tmf_nostd::{config::COMPILED, ModalitySet, Normalisation};

fn read(path: &str) -> AlignedBytes {
    AlignedBytes::read(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(path)).unwrap()
}

#[test]
fn a_clean_blob_scrubs_clean_and_cycles() {
    for path in ["fixtures/blobs/fusion-random.f32.postcard", "fixtures/blobs/fusion-random.int8.postcard"] {
        let blob = read(path);
        let mut s = Scrubber::new_checked(blob.as_bytes()).unwrap();
        let n = decode_header(blob.as_bytes()).unwrap().tensors.len() as u16;
        assert_eq!(s.steps(), n + 2, "{path}");
        for i in 0..s.steps() {
            let p = s.step(blob.as_bytes()).unwrap();
            assert_eq!(p.step, i);
            assert_eq!(p.cycles, u32::from(i + 1 == s.steps()));
        }
        assert_eq!(s.cycle(blob.as_bytes()), Ok(()));
        assert_eq!(s.step(blob.as_bytes()).unwrap().cycles, 2);
    }
}

#[test]
fn every_bit_of_a_small_blob_is_covered() {
    let meta = BlobMeta { config: COMPILED, modalities: ModalitySet::Visual, stage: tmf_nostd::config::Stage::FullFrame, geometry: tmf_nostd::config::COMPILED_GEOMETRY, norm: Normalisation::IDENTITY };
    let tensors = vec![
        // 12 bytes each for "a": 4 bytes of alignment padding follow it, which must be covered too.
        Tensor { name: "a".into(), shape: vec![3], data: vec![1.0, -2.0, 3.5] },
        Tensor { name: "b".into(), shape: vec![2, 5], data: (0..10).map(|i| i as f32 * 0.25).collect() },
        Tensor { name: "c".into(), shape: vec![1, 1, 4], data: vec![f32::MIN_POSITIVE, 0.0, -0.0, 7.0] },
    ];
    let mut blob = AlignedBytes::from_bytes(&encode(&meta, &tensors).unwrap());
    let reference = Scrubber::new_checked(blob.as_bytes()).unwrap();
    for bit in 0..blob.as_bytes().len() * 8 {
        blob.as_bytes_mut()[bit / 8] ^= 1 << (bit % 8);
        assert!(reference.clone().cycle(blob.as_bytes()).is_err(), "bit {bit} not detected");
        blob.as_bytes_mut()[bit / 8] ^= 1 << (bit % 8);
    }
    assert_eq!(reference.clone().cycle(blob.as_bytes()), Ok(()));
}

#[test]
fn flips_in_the_real_blob_are_found_and_named() {
    let mut blob = read("fixtures/blobs/fusion-random.int8.postcard");
    let header = decode_header(blob.as_bytes()).unwrap();
    let reference = Scrubber::new_checked(blob.as_bytes()).unwrap();
    let len = blob.as_bytes().len();
    // Every header byte (one bit each), the trailer, and a stride of the data section.
    let data_offset = header.info.data_offset as usize;
    let positions = (0..data_offset).chain((data_offset..len).step_by(97)).chain(len - 4..len);
    for (i, at) in positions.enumerate() {
        let mask = 1u8 << (i % 8);
        blob.as_bytes_mut()[at] ^= mask;
        assert!(reference.clone().cycle(blob.as_bytes()).is_err(), "byte {at} not detected");
        blob.as_bytes_mut()[at] ^= mask;
    }
    // A flip inside a weight tensor names it.
    let t = header.tensors.iter().find(|t| t.name == "layers.2.mlp.fc1.wt").unwrap();
    let at = data_offset + t.offset as usize + 123;
    blob.as_bytes_mut()[at] ^= 0x10;
    assert_eq!(reference.clone().cycle(blob.as_bytes()), Err(ScrubError::Tensor { name: t.name.clone() }));
    blob.as_bytes_mut()[at] ^= 0x10;
    assert_eq!(reference.clone().cycle(blob.as_bytes()), Ok(()));
    // Memory of another size is refused.
    assert_eq!(reference.clone().step(&blob.as_bytes()[..len - 16]), Err(ScrubError::Length));
}

#[test]
fn the_campaign_detects_every_flip() {
    let blob = read("fixtures/blobs/visual-random.int8.postcard");
    let c = tmf_host::faults::campaign(blob.as_bytes(), 400, 7).unwrap();
    assert_eq!((c.flips, c.detected), (400, 400));
    assert_eq!(c.detection_rate, 1.0);
    assert!(c.by_verdict["tensor"] > 300);
}
