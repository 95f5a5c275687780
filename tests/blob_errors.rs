//! Every load failure yields its own typed error, and no single-byte corruption of a blob
//! loads silently (docs/blob-format.md; docs/architecture.md, reliability).

use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_host::blob_writer::{assemble, data_section, decode_header, encode, BlobMeta, Tensor};
use tmf_nostd::blob::{Blob, Header};
use tmf_nostd::{config::COMPILED, Error, ModalitySet, Model, Normalisation};

fn fusion_blob() -> Vec<u8> {
    std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/blobs/fusion-random.f32.postcard")).unwrap()
}

fn load(bytes: &[u8]) -> Result<(), Error> {
    Model::new_checked(AlignedBytes::from_bytes(bytes).as_bytes()).map(|_| ())
}

fn parse(bytes: &[u8]) -> Result<(), Error> {
    Blob::parse(AlignedBytes::from_bytes(bytes).as_bytes()).map(|_| ())
}

/// Decode a valid blob's header and data section, let `edit` change the header, re-assemble.
fn with_header(bytes: &[u8], edit: impl FnOnce(&mut Header)) -> Vec<u8> {
    assert_eq!(parse(bytes), Ok(()));
    let mut header = decode_header(bytes).unwrap();
    let data = data_section(bytes, &header).unwrap().to_vec();
    edit(&mut header);
    assemble(header, &data).unwrap()
}

fn name(s: &str) -> tmf_nostd::TensorName {
    s.try_into().unwrap()
}

#[test]
fn the_shipped_fixture_blob_loads() {
    assert_eq!(load(&fusion_blob()), Ok(()));
}

#[test]
fn unaligned_buffer() {
    let blob = fusion_blob();
    let mut shifted = vec![0u8];
    shifted.extend_from_slice(&blob);
    let aligned = AlignedBytes::from_bytes(&shifted);
    assert_eq!(Model::new_checked(&aligned.as_bytes()[1..]).err(), Some(Error::UnalignedBuffer));
}

#[test]
fn truncated() {
    let blob = fusion_blob();
    assert_eq!(load(&blob[..blob.len() - 1]), Err(Error::Truncated));
    assert_eq!(load(&blob[..12]), Err(Error::Truncated));
    assert_eq!(load(&blob[..100]), Err(Error::Truncated));
    assert_eq!(load(&[]), Err(Error::Truncated));
}

#[test]
fn bad_magic() {
    let mut blob = fusion_blob();
    blob[3] ^= 0x20;
    assert_eq!(load(&blob), Err(Error::BadMagic));
}

#[test]
fn unsupported_version() {
    // Versions 1 (no stage in the header) and 2 (no geometry) and a future version 4 are all
    // refused by number.
    for v in [1u32, 2, 4] {
        let mut blob = fusion_blob();
        blob[8..12].copy_from_slice(&v.to_le_bytes());
        assert_eq!(load(&blob), Err(Error::UnsupportedVersion { found: v }));
    }
}

#[test]
fn malformed_header() {
    let mut blob = fusion_blob();
    let len = u32::from_le_bytes(blob[12..16].try_into().unwrap());
    blob[12..16].copy_from_slice(&(len - 1).to_le_bytes());
    assert_eq!(load(&blob), Err(Error::MalformedHeader));
}

#[test]
fn bad_layout() {
    let blob = fusion_blob();
    let header = decode_header(&blob).unwrap();
    let mut moved = header.clone();
    moved.info.data_offset += 8;
    let enc = postcard::to_stdvec(&moved).unwrap();
    let mut out = blob[..12].to_vec();
    out.extend_from_slice(&(enc.len() as u32).to_le_bytes());
    out.extend_from_slice(&enc);
    out.resize(moved.info.data_offset as usize, 0);
    out.extend_from_slice(data_section(&blob, &header).unwrap());
    out.extend_from_slice(&[0; 4]);
    tmf_host::blob_writer::reseal(&mut out);
    assert_eq!(load(&out), Err(Error::BadLayout));
}

#[test]
fn trailing_bytes() {
    let mut blob = fusion_blob();
    blob.push(0);
    assert_eq!(load(&blob), Err(Error::TrailingBytes));
}

#[test]
fn checksum_mismatch() {
    let mut blob = fusion_blob();
    let i = blob.len() / 2;
    blob[i] ^= 0x01;
    assert!(matches!(load(&blob), Err(Error::ChecksumMismatch { .. })));
    let mut blob = fusion_blob();
    let last = blob.len() - 1;
    blob[last] ^= 0x80;
    assert!(matches!(load(&blob), Err(Error::ChecksumMismatch { .. })));
}

#[test]
fn tensor_misaligned() {
    let blob = with_header(&fusion_blob(), |h| h.tensors[3].offset += 4);
    assert_eq!(load(&blob), Err(Error::TensorMisaligned { index: 3 }));
}

#[test]
fn tensor_out_of_bounds() {
    let blob = with_header(&fusion_blob(), |h| h.tensors[5].len += 4);
    assert_eq!(load(&blob), Err(Error::TensorOutOfBounds { index: 5 }));
    let blob = with_header(&fusion_blob(), |h| h.tensors[5].offset = h.info.data_len);
    assert_eq!(load(&blob), Err(Error::TensorOutOfBounds { index: 5 }));
}

#[test]
fn tensor_checksum_mismatch() {
    let blob = with_header(&fusion_blob(), |h| h.tensors[7].crc32 ^= 1);
    assert_eq!(load(&blob), Err(Error::TensorChecksumMismatch { index: 7 }));
}

#[test]
fn tensor_overlap() {
    // Tensor 6 pointed at tensor 5's bytes (its CRC updated so only the layout is wrong).
    let blob = fusion_blob();
    let blob = with_header(&blob.clone(), |h| {
        let (prev, t) = (h.tensors[5].clone(), &mut h.tensors[6]);
        t.offset = prev.offset;
        let data = data_section(&blob, &decode_header(&blob).unwrap()).unwrap().to_vec();
        t.crc32 = tmf_nostd::blob::CRC32.checksum(&data[t.offset as usize..(t.offset + t.len) as usize]);
    });
    assert_eq!(parse(&blob), Err(Error::TensorOverlap { index: 6 }));
}

#[test]
fn non_zero_padding() {
    // `a` (3 floats = 12 bytes) is followed by 4 bytes of alignment padding; a 1 there, with
    // the whole-blob CRC re-sealed, is still refused.
    let blob = small_blob();
    let header = decode_header(&blob).unwrap();
    let mut data = data_section(&blob, &header).unwrap().to_vec();
    data[12] = 1;
    assert_eq!(parse(&assemble(header.clone(), &data).unwrap()), Err(Error::NonZeroPadding { index: 1 }));
    // And after the last tensor, up to the end of the data section.
    let mut data = data_section(&blob, &header).unwrap().to_vec();
    data.extend_from_slice(&[0, 0, 0, 9]);
    assert_eq!(parse(&assemble(header.clone(), &data).unwrap()), Err(Error::NonZeroPadding { index: 3 }));
    data.truncate(data.len() - 4);
    data.extend_from_slice(&[0; 4]);
    assert_eq!(parse(&assemble(header, &data).unwrap()), Ok(()), "zero tail padding is fine");
}

#[test]
fn a_blob_without_tensors_is_refused() {
    let header = decode_header(&small_blob()).unwrap();
    let empty = Header { info: header.info, tensors: Default::default() };
    assert_eq!(parse(&assemble(empty, &[]).unwrap()), Err(Error::MalformedHeader));
}

#[test]
fn config_mismatch() {
    let blob = with_header(&fusion_blob(), |h| h.info.config.layers = 6);
    assert_eq!(load(&blob), Err(Error::ConfigMismatch));
}

#[test]
fn geometry_mismatch() {
    // A network trained for another crop scale or sensor frame is refused, whatever its tensors,
    // in either precision and either stage.
    let crop = std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/blobs/crop-fusion-random.int8.postcard")).unwrap();
    let edits: [fn(&mut Header); 3] = [
        |h| h.info.geometry.crop_extent_m = 2.0,
        |h| h.info.geometry.sensor_px = 1024,
        |h| h.info.geometry.focal_px *= 1.0 + f32::EPSILON,
    ];
    for edit in edits {
        assert_eq!(load(&with_header(&fusion_blob(), edit)), Err(Error::GeometryMismatch));
        let bytes = with_header(&crop, edit);
        let int8 = tmf_nostd::int8::crop::Int8CropModel::new_checked(AlignedBytes::from_bytes(&bytes).as_bytes()).map(|_| ());
        assert_eq!(int8, Err(Error::GeometryMismatch));
    }
    // It is checked after the configuration, as `docs/blob-format.md` orders them.
    let both = with_header(&fusion_blob(), |h| {
        h.info.config.layers = 6;
        h.info.geometry.crop_extent_m = 2.0;
    });
    assert_eq!(load(&both), Err(Error::ConfigMismatch));
}

#[test]
fn bad_normalisation() {
    let blob = with_header(&fusion_blob(), |h| h.info.norm.visible_std = 0.0);
    assert_eq!(load(&blob), Err(Error::BadNormalisation));
    let blob = with_header(&fusion_blob(), |h| h.info.norm.range_scale_m = f32::NAN);
    assert_eq!(load(&blob), Err(Error::BadNormalisation));
}

#[test]
fn missing_tensor() {
    // Drop `cls` from the table and zero its bytes (now padding, which must be zero).
    let blob = fusion_blob();
    let mut header = decode_header(&blob).unwrap();
    let mut data = data_section(&blob, &header).unwrap().to_vec();
    let i = header.tensors.iter().position(|t| t.name == "cls").unwrap();
    let t = header.tensors.remove(i);
    data[t.offset as usize..(t.offset + t.len) as usize].fill(0);
    assert_eq!(load(&assemble(header, &data).unwrap()), Err(Error::MissingTensor { name: name("cls") }));
    // A fusion blob relabelled as visual lacks nothing but has thermal/range tensors to spare
    // and the wrong positional table.
    let blob = with_header(&fusion_blob(), |h| h.info.modalities = ModalitySet::Visual);
    assert_eq!(load(&blob), Err(Error::ShapeMismatch { name: name("pos") }));
}

#[test]
fn shape_mismatch() {
    let blob = with_header(&fusion_blob(), |h| {
        let t = h.tensors.iter_mut().find(|t| t.name == "layers.2.attn.k.w").unwrap();
        t.shape = [32u32, 128].as_slice().try_into().unwrap();
    });
    assert_eq!(load(&blob), Err(Error::ShapeMismatch { name: name("layers.2.attn.k.w") }));
}

#[test]
fn unexpected_tensor() {
    // A copy of tensor 0 under a name the model does not know, stored after the last tensor.
    let blob = fusion_blob();
    let mut header = decode_header(&blob).unwrap();
    let mut data = data_section(&blob, &header).unwrap().to_vec();
    let mut extra = header.tensors[0].clone();
    let bytes = data[extra.offset as usize..(extra.offset + extra.len) as usize].to_vec();
    data.resize(data.len().next_multiple_of(16), 0);
    extra.offset = data.len() as u32;
    extra.name = name("extra.w");
    data.extend_from_slice(&bytes);
    header.tensors.push(extra).unwrap();
    let n = header.tensors.len() as u16;
    assert_eq!(load(&assemble(header, &data).unwrap()), Err(Error::UnexpectedTensor { index: n - 1 }));
}

#[test]
fn bad_input_changes_nothing() {
    // A failed load leaves the caller's buffer and any earlier model untouched.
    let good = AlignedBytes::from_bytes(&fusion_blob());
    let model = Model::new_checked(good.as_bytes()).unwrap();
    let mut bad = fusion_blob();
    bad[40] ^= 0xff;
    let bad_aligned = AlignedBytes::from_bytes(&bad);
    assert!(Model::new_checked(bad_aligned.as_bytes()).is_err());
    assert_eq!(bad_aligned.as_bytes(), &bad[..]);
    assert_eq!(model.modalities(), ModalitySet::Fusion);
}

/// A small blob (three tensors) so that every byte can be flipped in every way cheaply.
fn small_blob() -> Vec<u8> {
    let meta = BlobMeta { config: COMPILED, modalities: ModalitySet::Visual, stage: tmf_nostd::config::Stage::FullFrame, geometry: tmf_nostd::config::COMPILED_GEOMETRY, norm: Normalisation::IDENTITY };
    let tensors = vec![
        Tensor { name: "a".into(), shape: vec![3], data: vec![1.0, -2.0, 3.5] },
        Tensor { name: "layers.0.attn.q.w".into(), shape: vec![2, 5], data: (0..10).map(|i| i as f32 * 0.25).collect() },
        Tensor { name: "c".into(), shape: vec![1, 1, 4], data: vec![f32::MIN_POSITIVE, 0.0, -0.0, 7.0] },
    ];
    encode(&meta, &tensors).unwrap()
}

#[test]
fn every_single_byte_corruption_of_a_small_blob_is_rejected() {
    let blob = small_blob();
    assert_eq!(parse(&blob), Ok(()));
    let mut rejected = 0;
    for i in 0..blob.len() {
        for flip in [0x01u8, 0x80, 0xff, 0x5a] {
            let mut bad = blob.clone();
            bad[i] ^= flip;
            assert!(parse(&bad).is_err(), "byte {i} ^ {flip:#04x} loaded");
            rejected += 1;
        }
    }
    assert_eq!(rejected, 4 * blob.len());
}

#[test]
fn every_header_byte_and_a_stride_of_data_bytes_of_the_full_blob_is_rejected() {
    let blob = fusion_blob();
    let data_offset = decode_header(&blob).unwrap().info.data_offset as usize;
    let mut positions: Vec<usize> = (0..data_offset).collect();
    positions.extend((data_offset..blob.len()).step_by(4093));
    positions.extend(blob.len() - 4..blob.len());
    let mut bad = AlignedBytes::from_bytes(&blob);
    for i in positions {
        bad.as_bytes_mut()[i] ^= 0xa5;
        assert!(Model::new_checked(bad.as_bytes()).is_err(), "byte {i} loaded");
        bad.as_bytes_mut()[i] ^= 0xa5;
    }
    assert!(Model::new_checked(bad.as_bytes()).is_ok());
}
