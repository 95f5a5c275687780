//! The C ABI exercised from Rust through the exported `extern "C"` functions, exactly as C
//! calls them: golden tier 2 bit-for-bit for both shipped f32 blobs, tier 3 bit-for-bit for
//! both shipped int8 blobs (through the same `tmf_model_load` / `tmf_infer` and run state), and
//! every caller error.

use std::ffi::CStr;
use std::path::PathBuf;
use tmf_ffi::*;
use tmf_host::aligned::AlignedBytes;
use tmf_host::fixtures::{Tier1, Tier2};
use tmf_status::*;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn blob(set: &str) -> AlignedBytes {
    AlignedBytes::read(&root().join(format!("fixtures/blobs/{set}-random.f32.postcard"))).unwrap()
}

fn int8_blob(set: &str) -> AlignedBytes {
    AlignedBytes::read(&root().join(format!("fixtures/blobs/{set}-random.int8.postcard"))).unwrap()
}

fn info_of(model: &tmf_model) -> (tmf_status, tmf_model_info) {
    let mut info = tmf_model_info {
        modalities: tmf_modalities::TMF_MODALITIES_UNKNOWN,
        precision: tmf_precision::TMF_PRECISION_F32,
        tokens: 0,
        parameters: 0,
        macs: 0,
    };
    // SAFETY: live references.
    let s = unsafe { tmf_model_get_info(model, &mut info) };
    (s, info)
}

/// One case of `fixtures/tier3/SET.safetensors` (docs/conformance.md).
use tmf_host::fixtures::Tier3Case;

fn tier3(set: &str) -> (Vec<Tier3Case>, String) {
    let t = tmf_host::fixtures::Tier3::read(&root().join(format!("fixtures/tier3/{set}.safetensors"))).unwrap();
    (t.cases, t.blob_sha256)
}

fn zeroed_model() -> Box<tmf_model> {
    Box::new(tmf_model { _opaque: [0; TMF_MODEL_BYTES / 8] })
}

fn zeroed_state() -> Box<tmf_run_state> {
    Box::new(tmf_run_state { _opaque: [0; TMF_RUN_STATE_BYTES / 4] })
}

fn load(model: &mut tmf_model, bytes: &[u8]) -> (tmf_status, tmf_load_detail) {
    let mut d = tmf_load_detail { value: 1, stored: 1, tensor: [1; TMF_TENSOR_NAME_BYTES] };
    // SAFETY: all pointers come from live references of the right types; the blob outlives
    // every use of the model in each test.
    let s = unsafe { tmf_model_load(model, bytes.as_ptr(), bytes.len(), &mut d) };
    (s, d)
}

/// The tier-2 word order of `tmf_host::fixtures::bits`, read from the C struct.
fn words(e: &tmf_estimate) -> Vec<String> {
    e.raw_translation
        .iter()
        .chain(&e.raw_rotation)
        .chain(&e.raw_pointing)
        .chain(&e.translation_m)
        .chain(&e.rotation)
        .chain(&e.pointing)
        .chain(std::iter::once(&e.pointing_error_rad))
        .map(|v| v.to_bits())
        .chain(std::iter::once(e.flags))
        .map(|b| format!("{b:#010x}"))
        .collect()
}

fn frame(case: &tmf_host::fixtures::Case) -> tmf_frame {
    tmf_frame {
        visible: case.visible.as_ptr(),
        thermal: case.thermal.as_ptr(),
        range_m: case.range_m.unwrap_or(0.0),
        range_present: u32::from(case.range_m.is_some()),
    }
}

#[test]
fn golden_tier2_bit_for_bit_through_the_c_abi() {
    for set in ["fusion", "visual"] {
        let bytes = blob(set);
        let tier1 = Tier1::read(&root().join(format!("fixtures/tier1/{set}.safetensors"))).unwrap();
        let tier2: Tier2 =
            serde_json::from_str(&std::fs::read_to_string(root().join(format!("fixtures/tier2/{set}.json"))).unwrap())
                .unwrap();
        let mut model = zeroed_model();
        assert_eq!(load(&mut model, bytes.as_bytes()).0, TMF_OK);
        let (s, info) = info_of(&model);
        assert_eq!(s, TMF_OK);
        assert_eq!(info.precision, tmf_precision::TMF_PRECISION_F32);
        let expect = if set == "fusion" { tmf_modalities::TMF_MODALITIES_FUSION } else { tmf_modalities::TMF_MODALITIES_VISUAL };
        assert_eq!(info.modalities, expect);
        assert_eq!(info.tokens, if set == "fusion" { 130 } else { 65 });
        let mut state = zeroed_state();
        // SAFETY: live reference.
        assert_eq!(unsafe { tmf_run_state_init(&mut *state) }, TMF_OK);
        assert_eq!(tier1.cases.len(), tier2.cases.len());
        for (case, frozen) in tier1.cases.iter().zip(&tier2.cases) {
            let mut out = tmf_estimate::default();
            // SAFETY: live references; the images outlive the call.
            let s = unsafe { tmf_infer(&*model, &mut *state, &frame(case), &mut out) };
            assert_eq!(s, TMF_OK);
            assert_eq!(words(&out), frozen.bits, "{set}/{}", case.name);
        }
    }
}

#[test]
fn golden_tier3_int8_bit_for_bit_through_the_c_abi() {
    for set in ["fusion", "visual"] {
        let bytes = int8_blob(set);
        let (cases, sha) = tier3(set);
        assert_eq!(sha, tmf_host::fixtures::sha256_hex(bytes.as_bytes()), "{set}: tier 3 was made for another blob");
        assert!(cases.len() >= 20, "{set}: {} cases", cases.len());
        let mut model = zeroed_model();
        assert_eq!(load(&mut model, bytes.as_bytes()), (TMF_OK, tmf_load_detail { value: 0, stored: 0, tensor: [0; 33] }));
        let (s, info) = info_of(&model);
        assert_eq!(s, TMF_OK);
        assert_eq!(info.precision, tmf_precision::TMF_PRECISION_INT8, "{set}: precision detected");
        let expect = if set == "fusion" { tmf_modalities::TMF_MODALITIES_FUSION } else { tmf_modalities::TMF_MODALITIES_VISUAL };
        assert_eq!(info.modalities, expect);
        assert_eq!(info.tokens, if set == "fusion" { 130 } else { 65 });
        // The caller's one run-state type, sized for f32, on a dirty (all-NaN) history.
        let mut state = Box::new(tmf_run_state { _opaque: [0x7fc0_0000; TMF_RUN_STATE_BYTES / 4] });
        let mut bad = Vec::new();
        for c in &cases {
            let f = tmf_frame {
                visible: c.visible.as_ptr(),
                thermal: c.thermal.as_ptr(),
                range_m: c.range_m.unwrap_or(0.0),
                range_present: u32::from(c.range_m.is_some()),
            };
            let mut out = tmf_estimate::default();
            // SAFETY: live references; the images hold TMF_PIXELS elements and outlive the call.
            assert_eq!(unsafe { tmf_infer(&*model, &mut *state, &f, &mut out) }, TMF_OK);
            let raw: Vec<u32> = words(&out)[..11].iter().map(|w| u32::from_str_radix(&w[2..], 16).unwrap()).collect();
            let q16_exact = out
                .raw_translation
                .iter()
                .chain(&out.raw_rotation)
                .chain(&out.raw_pointing)
                .zip(&c.q16)
                .all(|(&r, &q)| r == q as f32 / 65536.0);
            let used = out.flags & TMF_FLAG_RANGE_USED != 0;
            if raw != c.raw_bits || !q16_exact || used != c.range_used || out.flags & TMF_FLAGS_VALID != TMF_FLAGS_VALID {
                bad.push(c.name.clone());
            }
        }
        assert!(bad.is_empty(), "{set}: int8 bits differ from tier 3 on {bad:?}");
    }
}

#[test]
fn one_model_storage_and_run_state_switch_between_precisions() {
    let (f32_blob, int8) = (blob("fusion"), int8_blob("fusion"));
    let mut model = zeroed_model();
    let mut state = zeroed_state();
    let visible: Vec<u8> = (0..TMF_PIXELS).map(|i| (i * 7 % 251) as u8).collect();
    let thermal: Vec<u16> = (0..TMF_PIXELS).map(|i| (i * 13 % 16384) as u16).collect();
    let f = tmf_frame { visible: visible.as_ptr(), thermal: thermal.as_ptr(), range_m: 9.5, range_present: 1 };
    let run = |model: &tmf_model, state: &mut tmf_run_state| {
        let mut out = tmf_estimate::default();
        // SAFETY: live references and buffers of TMF_PIXELS elements.
        assert_eq!(unsafe { tmf_infer(model, state, &f, &mut out) }, TMF_OK);
        words(&out)
    };
    assert_eq!(load(&mut model, int8.as_bytes()).0, TMF_OK);
    let a8 = run(&model, &mut state);
    assert_eq!(load(&mut model, f32_blob.as_bytes()).0, TMF_OK, "reload over an int8 model");
    assert_eq!(info_of(&model).1.precision, tmf_precision::TMF_PRECISION_F32);
    let a32 = run(&model, &mut state);
    assert_eq!(load(&mut model, int8.as_bytes()).0, TMF_OK);
    assert_eq!(info_of(&model).1.precision, tmf_precision::TMF_PRECISION_INT8);
    assert_eq!(run(&model, &mut state), a8, "an f32 pass in the run state does not disturb int8");
    assert_ne!(a8, a32, "the two precisions are really different passes");
    // A corrupted int8 blob is refused with the same structural codes, and the model survives.
    let mut bad = int8.clone();
    let n = bad.as_bytes().len();
    bad.as_bytes_mut()[n / 2] ^= 0x10;
    assert_eq!(load(&mut model, bad.as_bytes()).0, TMF_ERR_BLOB_CHECKSUM);
    assert_eq!(load(&mut model, &int8.as_bytes()[..n - 1]).0, TMF_ERR_BLOB_TRUNCATED);
    assert_eq!(info_of(&model).1.precision, tmf_precision::TMF_PRECISION_INT8);
    assert_eq!(run(&model, &mut state), a8);
}

#[test]
fn an_out_of_range_quantisation_parameter_has_its_own_code() {
    use tmf_host::blob_writer::{assemble, data_section, decode_header};
    use tmf_nostd::blob::CRC32;
    // Set a requantisation shift to 63 (> 62, docs/int8-spec.md §3), fixing both CRCs.
    let (name, at, value) = ("layers.1.attn.q.rq", 2 * 64, 63i32);
    let good = int8_blob("fusion");
    let mut header = decode_header(good.as_bytes()).unwrap();
    let mut data = data_section(good.as_bytes(), &header).unwrap().to_vec();
    let e = header.tensors.iter_mut().find(|t| t.name == name).unwrap();
    let pos = e.offset as usize + 4 * at;
    data[pos..pos + 4].copy_from_slice(&value.to_le_bytes());
    e.crc32 = CRC32.checksum(&data[e.offset as usize..(e.offset + e.len) as usize]);
    let edited = AlignedBytes::from_bytes(&assemble(header, &data).unwrap());
    let mut model = zeroed_model();
    let (s, d) = load(&mut model, edited.as_bytes());
    assert_eq!(s, TMF_ERR_BLOB_BAD_QUANTISATION);
    let tensor: Vec<u8> = d.tensor.iter().take_while(|&&c| c != 0).map(|&c| c as u8).collect();
    assert_eq!(tensor, name.as_bytes(), "detail names the tensor");
    assert!((200..300).contains(&(s as i32)));
    assert_eq!(info_of(&model).0, TMF_ERR_NOT_LOADED, "a failed load leaves the model as it was");
}

#[test]
fn a_blob_for_another_crop_scale_has_its_own_code() {
    let good = blob("fusion");
    let mut header = tmf_host::blob_writer::decode_header(good.as_bytes()).unwrap();
    let data = tmf_host::blob_writer::data_section(good.as_bytes(), &header).unwrap().to_vec();
    header.info.geometry.crop_extent_m = 2.0;
    let bad = AlignedBytes::from_bytes(&tmf_host::blob_writer::assemble(header, &data).unwrap());
    let mut model = zeroed_model();
    let (s, _) = load(&mut model, bad.as_bytes());
    assert_eq!(s, TMF_ERR_BLOB_GEOMETRY_MISMATCH);
    assert_eq!(info_of(&model).0, TMF_ERR_NOT_LOADED, "a failed load leaves the model as it was");
}

#[test]
fn a_crop_pose_network_blob_has_its_own_code() {
    let crop = AlignedBytes::read(&root().join("fixtures/blobs/crop-fusion-random.f32.postcard")).unwrap();
    let mut model = zeroed_model();
    let (s, _) = load(&mut model, crop.as_bytes());
    assert_eq!(s, TMF_ERR_BLOB_WRONG_STAGE);
    assert!((200..300).contains(&(s as i32)));
    assert_eq!(info_of(&model).0, TMF_ERR_NOT_LOADED, "a failed load leaves the model as it was");
}

#[test]
fn load_reports_typed_errors_and_leaves_the_model_untouched() {
    let good = blob("fusion");
    let mut model = zeroed_model();
    assert_eq!(load(&mut model, good.as_bytes()), (TMF_OK, tmf_load_detail { value: 0, stored: 0, tensor: [0; 33] }));
    let snapshot = model._opaque;

    let mut bad = good.clone();
    bad.as_bytes_mut()[3] ^= 0x20;
    assert_eq!(load(&mut model, bad.as_bytes()).0, TMF_ERR_BLOB_BAD_MAGIC);
    let n = good.as_bytes().len();
    assert_eq!(load(&mut model, &good.as_bytes()[..n - 1]).0, TMF_ERR_BLOB_TRUNCATED);
    let mut bad = good.clone();
    bad.as_bytes_mut()[n - 1] ^= 1;
    let (s, d) = load(&mut model, bad.as_bytes());
    assert_eq!(s, TMF_ERR_BLOB_CHECKSUM);
    assert_eq!(d.stored ^ d.value, 1 << 24, "stored vs computed CRC in the detail");
    let shifted = AlignedBytes::from_bytes(&[&[0u8][..], good.as_bytes()].concat());
    assert_eq!(load(&mut model, &shifted.as_bytes()[1..]).0, TMF_ERR_BLOB_UNALIGNED);
    assert_eq!(model._opaque, snapshot, "a failed load changes nothing");

    // SAFETY: NULL pointers are part of the contract; a zero length is a valid slice.
    unsafe {
        assert_eq!(tmf_model_load(std::ptr::null_mut(), good.as_bytes().as_ptr(), n, std::ptr::null_mut()), TMF_ERR_NULL_POINTER);
        assert_eq!(tmf_model_load(&mut *model, std::ptr::null(), n, std::ptr::null_mut()), TMF_ERR_NULL_POINTER);
        assert_eq!(tmf_model_load(&mut *model, good.as_bytes().as_ptr(), usize::MAX, std::ptr::null_mut()), TMF_ERR_BLOB_TOO_LARGE);
    }
    assert_eq!(model._opaque, snapshot);
}

#[test]
fn infer_rejects_bad_arguments_without_writing() {
    let bytes = blob("fusion");
    let mut model = zeroed_model();
    let mut state = zeroed_state();
    let visible = vec![0u8; TMF_PIXELS];
    let thermal = vec![0u16; TMF_PIXELS + 1];
    let mut f = tmf_frame { visible: visible.as_ptr(), thermal: thermal.as_ptr(), range_m: 8.0, range_present: 1 };
    let sentinel = tmf_estimate { flags: 0xdead, ..Default::default() };
    let mut out = sentinel;
    let null_model: *const tmf_model = std::ptr::null();
    // SAFETY: every pointer is NULL or from a live reference/buffer of the documented size.
    unsafe {
        assert_eq!(tmf_infer(&*model, &mut *state, &f, &mut out), TMF_ERR_NOT_LOADED, "zeroed model");
        assert_eq!(tmf_infer(null_model, &mut *state, &f, &mut out), TMF_ERR_NULL_POINTER);
        assert_eq!(load(&mut model, bytes.as_bytes()).0, TMF_OK);
        assert_eq!(tmf_infer(&*model, std::ptr::null_mut(), &f, &mut out), TMF_ERR_NULL_POINTER);
        assert_eq!(tmf_infer(&*model, &mut *state, std::ptr::null(), &mut out), TMF_ERR_NULL_POINTER);
        assert_eq!(tmf_infer(&*model, &mut *state, &f, std::ptr::null_mut()), TMF_ERR_NULL_POINTER);
        f.range_present = 2;
        assert_eq!(tmf_infer(&*model, &mut *state, &f, &mut out), TMF_ERR_BAD_RANGE_FLAG);
        f.range_present = 1;
        f.visible = std::ptr::null();
        assert_eq!(tmf_infer(&*model, &mut *state, &f, &mut out), TMF_ERR_NULL_POINTER);
        f.visible = visible.as_ptr();
        f.thermal = thermal.as_ptr().cast::<u8>().add(1).cast();
        assert_eq!(tmf_infer(&*model, &mut *state, &f, &mut out), TMF_ERR_MISALIGNED);
        f.thermal = thermal.as_ptr();
        let misaligned_state = (&mut *state as *mut tmf_run_state).cast::<u8>().add(2).cast::<tmf_run_state>();
        assert_eq!(tmf_infer(&*model, misaligned_state, &f, &mut out), TMF_ERR_MISALIGNED);
        // The estimate written into the run state's own memory.
        let inside = (&mut *state as *mut tmf_run_state).cast::<tmf_estimate>();
        assert_eq!(tmf_infer(&*model, &mut *state, &f, inside), TMF_ERR_ALIASING);
        // An image that is part of the run state.
        f.visible = (&*state as *const tmf_run_state).cast::<u8>().add(64);
        assert_eq!(tmf_infer(&*model, &mut *state, &f, &mut out), TMF_ERR_ALIASING);
        f.visible = visible.as_ptr();
        assert_eq!(out, sentinel, "no failed call wrote the estimate");

        assert_eq!(tmf_infer(&*model, &mut *state, &f, &mut out), TMF_OK);
        assert_eq!(out.flags & TMF_FLAG_RANGE_USED, TMF_FLAG_RANGE_USED);
        f.range_m = f32::NAN;
        assert_eq!(tmf_infer(&*model, &mut *state, &f, &mut out), TMF_OK);
        assert_eq!(out.flags & (TMF_FLAG_RANGE_USED | TMF_FLAG_RANGE_REJECTED), TMF_FLAG_RANGE_REJECTED);

        assert_eq!(tmf_model_unload(&mut *model), TMF_OK);
        assert_eq!(tmf_infer(&*model, &mut *state, &f, &mut out), TMF_ERR_NOT_LOADED);
        assert_eq!(tmf_model_unload(std::ptr::null_mut()), TMF_ERR_NULL_POINTER);
        assert_eq!(tmf_run_state_init(std::ptr::null_mut()), TMF_ERR_NULL_POINTER);
    }
}

#[test]
fn a_model_copy_and_a_run_state_on_any_history_give_the_same_bits() {
    let bytes = blob("fusion");
    let mut model = zeroed_model();
    assert_eq!(load(&mut model, bytes.as_bytes()).0, TMF_OK);
    let copy = Box::new(tmf_model { _opaque: model._opaque });
    let visible: Vec<u8> = (0..TMF_PIXELS).map(|i| (i * 7 % 251) as u8).collect();
    let thermal: Vec<u16> = (0..TMF_PIXELS).map(|i| (i * 13 % 16384) as u16).collect();
    let f = tmf_frame { visible: visible.as_ptr(), thermal: thermal.as_ptr(), range_m: 9.5, range_present: 1 };
    let mut fresh = zeroed_state();
    let mut dirty = Box::new(tmf_run_state { _opaque: [0x7fc0_0000; TMF_RUN_STATE_BYTES / 4] }); // all NaN
    let (mut a, mut b) = (tmf_estimate::default(), tmf_estimate::default());
    // SAFETY: live references and buffers of TMF_PIXELS elements.
    unsafe {
        assert_eq!(tmf_infer(&*model, &mut *fresh, &f, &mut a), TMF_OK);
        assert_eq!(tmf_infer(&*copy, &mut *dirty, &f, &mut b), TMF_OK);
    }
    assert_eq!(words(&a), words(&b));
    assert_eq!(a.flags & TMF_FLAGS_VALID, TMF_FLAGS_VALID);
    // SAFETY: live reference.
    assert_eq!(unsafe { tmf_run_state_init(&mut *dirty) }, TMF_OK);
    assert!(dirty._opaque.iter().all(|&w| w == 0), "init zeroes the state");
}

#[test]
fn versions_and_status_names() {
    // SAFETY: tmf_version returns a static NUL-terminated string.
    let v = unsafe { CStr::from_ptr(tmf_version()) };
    assert_eq!(v.to_str().unwrap(), env!("CARGO_PKG_VERSION"));
    assert_eq!(tmf_abi_version(), TMF_ABI_VERSION);
    let mut names = Vec::new();
    for s in all_statuses() {
        let p = tmf_status_name(s as i32);
        assert!(!p.is_null());
        // SAFETY: non-null names are static NUL-terminated strings.
        let name = unsafe { CStr::from_ptr(p) }.to_str().unwrap().to_owned();
        assert_eq!(name, format!("{s:?}"), "the name is the C enumerator");
        assert!(!names.contains(&name));
        names.push(name);
    }
    assert_eq!(names.len(), 33);
    for code in [-1, 10, 99, 117, 205, 299, 300, i32::MAX, i32::MIN] {
        assert!(tmf_status_name(code).is_null(), "{code}");
    }
}

#[test]
fn the_header_declares_every_status() {
    let header = std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("include/tmf.h")).unwrap();
    for s in all_statuses() {
        assert!(header.contains(&format!("  {s:?} = {},", s as i32)), "{s:?}");
    }
}
