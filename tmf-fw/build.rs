//! Host step of the firmware build: turns the project's golden fixtures into flash data.
//!
//! Reads, for the variant chosen by `TMF_FW_VARIANT` (see [`VARIANTS`]):
//! - the weight blob (embedded as is, 16-byte aligned, in section `.tmf_weights`);
//! - the tier-1 inputs (`visible` U8 [n,128,128], `thermal` U16 [n,128,128], `range_m` F32 [n],
//!   `range_present` U8 [n], case names in the `cases` metadata);
//! - the frozen output bits (tier-2 JSON: 24 hex words per case),
//!
//! and writes `$OUT_DIR/fixtures.rs` plus one raw file per image, which `src/fixtures.rs`
//! includes. Nothing is hand-copied: a re-frozen fixture rebuilds the firmware.
//!
//! Flash budget: a fusion blob (1.05 MB) plus 20 inputs × 48 KiB (0.98 MB) plus code leaves
//! under 7 KiB of the 2 MiB, so `TMF_FW_PART=k/n` selects the k-th of n contiguous slices of
//! the cases; one image per slice, each holding the whole blob. `report.sh` runs every slice.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One model × precision the firmware can be built for: name, blob, inputs, expected bits.
/// The int8 path adds one entry (with its tier-3 expectations) and one `tmf_precision` arm
/// in `src/main.rs`.
struct Variant {
    name: &'static str,
    precision: &'static str,
    /// `full-frame` or `crop` (the crop pose network; int8 only so far).
    network: &'static str,
    blob: &'static str,
    inputs: &'static str,
    expected: &'static str,
}

/// Words per case in the expected bits. f32 (tier 2 JSON): 23 f32 outputs + the flags word
/// (`tmf-host/src/fixtures.rs::bits`). int8 (tier 3 safetensors, what `tests/int8_conformance.rs`
/// and `tests/int8_crop_conformance.rs` compare): the Q16 head outputs, their raw f32 bit
/// patterns, the range_used word.
fn words(v: &Variant) -> usize {
    if v.precision == "int8" {
        2 * heads(v) + 1
    } else {
        WORDS
    }
}

/// Head outputs: translation 3, rotation 4, pointing 4; the crop pose network's keypoints 22 and
/// tie-break 4.
fn heads(v: &Variant) -> usize {
    if v.network == "crop" {
        26
    } else {
        11
    }
}

const VARIANTS: &[Variant] = &[
    Variant {
        name: "fusion-f32",
        precision: "f32",
        network: "full-frame",
        blob: "fixtures/blobs/fusion-random.f32.postcard",
        inputs: "fixtures/tier1/fusion.safetensors",
        expected: "fixtures/tier2/fusion.json",
    },
    Variant {
        name: "visual-f32",
        precision: "f32",
        network: "full-frame",
        blob: "fixtures/blobs/visual-random.f32.postcard",
        inputs: "fixtures/tier1/visual.safetensors",
        expected: "fixtures/tier2/visual.json",
    },
    // int8: tier 3 holds its own inputs and expectations in one file (tier 3, docs/architecture.md).
    Variant {
        name: "fusion-int8",
        precision: "int8",
        network: "full-frame",
        blob: "fixtures/blobs/fusion-random.int8.postcard",
        inputs: "fixtures/tier3/fusion.safetensors",
        expected: "fixtures/tier3/fusion.safetensors",
    },
    Variant {
        name: "visual-int8",
        precision: "int8",
        network: "full-frame",
        blob: "fixtures/blobs/visual-random.int8.postcard",
        inputs: "fixtures/tier3/visual.safetensors",
        expected: "fixtures/tier3/visual.safetensors",
    },
    // The int8 crop pose networks on their tier-3 crops (26 Q16 outputs per case).
    Variant {
        name: "crop-fusion-int8",
        precision: "int8",
        network: "crop",
        blob: "fixtures/blobs/crop-fusion-random.int8.postcard",
        inputs: "fixtures/tier3/crop-fusion.safetensors",
        expected: "fixtures/tier3/crop-fusion.safetensors",
    },
    Variant {
        name: "crop-visual-int8",
        precision: "int8",
        network: "crop",
        blob: "fixtures/blobs/crop-visual-random.int8.postcard",
        inputs: "fixtures/tier3/crop-visual.safetensors",
        expected: "fixtures/tier3/crop-visual.safetensors",
    },
];

/// The int8 locate → crop → estimate pipeline on full sensor frames (tier 3 of the pipeline,
/// `fixtures/tier3/pipeline-*.safetensors`). Its frames are not stored in the repository: the
/// fixture names them by simulator seed and index with their SHA-256, and `report.sh` renders
/// them with `tmf simulate --image sensor` into the file `TMF_FW_FRAMES` names; this script
/// checks every frame's SHA-256 against the fixture. A frame is 768 KiB (512×512 visible bytes
/// and thermal counts), so an image holds one: `TMF_FW_PART=k/n` selects the k-th of the n
/// frames that have cases (n must be that count).
struct Pipeline {
    name: &'static str,
    locator: &'static str,
    pose: &'static str,
    expected: &'static str,
}

const PIPELINES: &[Pipeline] = &[
    Pipeline {
        name: "pipeline-fusion-int8",
        locator: "weights/tmf-net-s.int8.postcard",
        pose: "fixtures/blobs/crop-fusion-random.int8.postcard",
        expected: "fixtures/tier3/pipeline-fusion.safetensors",
    },
    Pipeline {
        name: "pipeline-visual-int8",
        locator: "weights/visual-baseline.int8.postcard",
        pose: "fixtures/blobs/crop-visual-random.int8.postcard",
        expected: "fixtures/tier3/pipeline-visual.safetensors",
    },
];

/// Words per pipeline case: the locator's raw heads (translation 3, rotation 4, pointing 4) and
/// the pose network's (keypoints 22, tie-break 4) as f32 bit patterns, the crop window (x0, y0,
/// side), the locator's and the pose network's range_used.
const PIPELINE_WORDS: usize = 11 + 26 + 3 + 2;
/// Sensor frame side.
const SENSOR: usize = 512;
/// Cases within this margin (px, m) of a rounding boundary of the window or the guard are left
/// out, as `tests/pipeline_reference.rs` leaves them uncompared: there the reference's float64
/// and the crate's f32 arithmetic may round either way.
const MARGIN: f64 = 1e-3;

const PIXELS: usize = 128 * 128;
/// Words per case in the expected bits: 23 f32 outputs + the flags word (`tmf-host/src/fixtures.rs::bits`).
const WORDS: usize = 24;

type Result<T> = std::result::Result<T, String>;

fn main() {
    if let Err(e) = run() {
        // A build script's stderr is shown on failure; keep the message on one clear line.
        eprintln!("tmf-fw build.rs: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<()> {
    let manifest = PathBuf::from(env("CARGO_MANIFEST_DIR")?);
    let root = manifest.parent().ok_or("tmf-fw has no parent directory")?.to_path_buf();
    let out = PathBuf::from(env("OUT_DIR")?);
    println!("cargo:rerun-if-env-changed=TMF_FW_VARIANT");
    println!("cargo:rerun-if-env-changed=TMF_FW_PART");
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo::rustc-check-cfg=cfg(tmf_precision, values(\"f32\", \"int8\"))");
    println!("cargo::rustc-check-cfg=cfg(tmf_network, values(\"full-frame\", \"crop\", \"pipeline\"))");
    println!("cargo:rerun-if-env-changed=TMF_FW_FRAMES");

    // cortex-m-rt's link.x includes `memory.x` from the linker search path.
    std::fs::copy(manifest.join("memory.x"), out.join("memory.x")).map_err(|e| format!("copy memory.x: {e}"))?;
    println!("cargo:rustc-link-search={}", out.display());

    let name = std::env::var("TMF_FW_VARIANT").unwrap_or_else(|_| "fusion-f32".into());
    let (part, parts) = parse_part(&std::env::var("TMF_FW_PART").unwrap_or_else(|_| "1/1".into()))?;
    if let Some(p) = PIPELINES.iter().find(|p| p.name == name) {
        return pipeline(p, &root, &out, part, parts);
    }
    let variant = VARIANTS.iter().find(|v| v.name == name).ok_or_else(|| {
        let known: Vec<_> = VARIANTS.iter().map(|v| v.name).chain(PIPELINES.iter().map(|p| p.name)).collect();
        format!("unknown TMF_FW_VARIANT `{name}` (known: {})", known.join(", "))
    })?;
    println!("cargo:rustc-cfg=tmf_precision=\"{}\"", variant.precision);
    println!("cargo:rustc-cfg=tmf_network=\"{}\"", variant.network);

    let blob = root.join(variant.blob);
    let inputs = root.join(variant.inputs);
    let expected = root.join(variant.expected);
    for p in [&blob, &inputs, &expected] {
        println!("cargo:rerun-if-changed={}", p.display());
    }
    let blob_len = std::fs::metadata(&blob).map_err(|e| format!("{}: {e}", blob.display()))?.len();

    let cases = read_inputs(&inputs)?;
    let frozen = if variant.precision == "int8" { read_tier3(&expected, heads(variant))? } else { read_expected(&expected)? };
    if frozen.len() != cases.len() {
        return Err(format!("{} has {} cases but {} has {}", expected.display(), frozen.len(), inputs.display(), cases.len()));
    }
    for (c, (name, _)) in cases.iter().zip(&frozen) {
        if &c.name != name {
            return Err(format!("case order differs: inputs `{}`, expected `{name}`", c.name));
        }
    }

    // Contiguous slice k of n: cases [k*len/n, (k+1)*len/n).
    let total = cases.len();
    let (lo, hi) = ((part - 1) * total / parts, part * total / parts);

    let mut src = String::new();
    let w = &mut src;
    writeln!(w, "// Generated by tmf-fw/build.rs from {} — do not edit.", variant.name).ok();
    writeln!(w, "pub const VARIANT: &str = {:?};", variant.name).ok();
    writeln!(w, "pub const PART: usize = {part};\npub const PARTS: usize = {parts};").ok();
    writeln!(w, "pub const FIXTURE_CASES: usize = {total};").ok();
    writeln!(w, "/// Words per case compiled into this image (see build.rs `words`).").ok();
    writeln!(w, "pub const WORDS: usize = {};", words(variant)).ok();
    writeln!(w, "#[link_section = \".tmf_weights\"]").ok();
    writeln!(w, "pub static BLOB: Aligned16<[u8; {blob_len}]> = Aligned16(*include_bytes!({:?}));", path_str(&blob)?).ok();
    for (i, c) in cases.iter().enumerate().take(hi).skip(lo) {
        let vis = out.join(format!("case{i}.visible"));
        let tir = out.join(format!("case{i}.thermal"));
        write_if_changed(&vis, &c.visible)?;
        write_if_changed(&tir, &c.thermal)?;
        writeln!(w, "#[link_section = \".tmf_fixtures\"]").ok();
        writeln!(w, "static VIS{i}: VisibleImage = *include_bytes!({:?});", path_str(&vis)?).ok();
        writeln!(w, "#[link_section = \".tmf_fixtures\"]").ok();
        writeln!(w, "static TIR{i}: ThermalImage = thermal_from_le(include_bytes!({:?}));", path_str(&tir)?).ok();
    }
    writeln!(w, "#[link_section = \".tmf_fixtures\"]").ok();
    writeln!(w, "pub static CASES: [Case; {}] = [", hi - lo).ok();
    for (i, c) in cases.iter().enumerate().take(hi).skip(lo) {
        let range = match c.range {
            Some(r) => format!("Some(f32::from_bits({:#010x}))", r.to_bits()),
            None => "None".into(),
        };
        let bits: Vec<String> = frozen[i].1.iter().map(|b| format!("{b:#010x}")).collect();
        writeln!(
            w,
            "    Case {{ index: {i}, name: {:?}, visible: &VIS{i}, thermal: &TIR{i}, range_m: {range}, expected: [{}] }},",
            c.name,
            bits.join(", ")
        )
        .ok();
    }
    writeln!(w, "];").ok();
    write_if_changed(&out.join("fixtures.rs"), src.as_bytes())
}

/// The fixtures of a pipeline image: both blobs, the one sensor frame of part `part`, and its
/// cases with their expected words.
fn pipeline(p: &Pipeline, root: &Path, out: &Path, part: usize, parts: usize) -> Result<()> {
    use safetensors::{Dtype, SafeTensors};
    use sha2::{Digest, Sha256};
    println!("cargo:rustc-cfg=tmf_precision=\"int8\"");
    println!("cargo:rustc-cfg=tmf_network=\"pipeline\"");
    let (locator, pose, expected) = (root.join(p.locator), root.join(p.pose), root.join(p.expected));
    let frames_path = PathBuf::from(std::env::var("TMF_FW_FRAMES").map_err(|_| {
        "TMF_FW_FRAMES is not set: the pipeline images need the fixture's sensor frames (tmf-fw/report.sh renders them with `tmf simulate --image sensor`)".to_string()
    })?);
    for f in [&locator, &pose, &expected, &frames_path] {
        println!("cargo:rerun-if-changed={}", f.display());
    }
    let bytes = std::fs::read(&expected).map_err(|e| format!("{}: {e}", expected.display()))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| format!("{}: {e}", expected.display()))?;
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| format!("{}: {e}", expected.display()))?;
    let meta = meta.metadata().clone().ok_or_else(|| format!("{}: no metadata", expected.display()))?;
    let cases: Vec<serde_json::Value> =
        serde_json::from_str(meta.get("cases").ok_or("pipeline fixture without `cases`")?).map_err(|e| format!("`cases`: {e}"))?;
    let n = cases.len();
    let f64s = |name: &str, width: usize| -> Result<Vec<f64>> {
        let t = st.tensor(name).map_err(|e| format!("{}: `{name}`: {e}", expected.display()))?;
        if t.dtype() != Dtype::F64 || t.shape() != [n, width].as_slice() && !(width == 1 && t.shape() == [n]) {
            return Err(format!("{}: `{name}` is {:?} {:?}", expected.display(), t.dtype(), t.shape()));
        }
        Ok(t.data().chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap_or([0; 8]))).collect())
    };
    let bytes_of = |name: &str| -> Result<Vec<u8>> { Ok(st.tensor(name).map_err(|e| format!("{}: `{name}`: {e}", expected.display()))?.data().to_vec()) };
    let (lt, lq, lp) = (f64s("locator.raw.translation", 3)?, f64s("locator.raw.rotation", 4)?, f64s("locator.raw.pointing", 4)?);
    let (kp, tie) = (f64s("pose.raw.keypoints", 22)?, f64s("pose.raw.tie_break", 4)?);
    let (wm, gm) = (f64s("window_margin_px", 1)?, f64s("guard_margin_m", 1)?);
    let (used, pose_used, window) = (bytes_of("range_used")?, bytes_of("pose_range_used")?, bytes_of("window")?);
    if used.len() != n || pose_used.len() != n || window.len() != 12 * n {
        return Err(format!("{}: range_used, pose_range_used or window has the wrong length", expected.display()));
    }
    // The cases an image can run: the frame as rendered (no shift) and away from rounding boundaries.
    let eligible: Vec<usize> = (0..n).filter(|&i| cases[i]["shift"].as_u64() == Some(0) && wm[i] > MARGIN && gm[i] > MARGIN).collect();
    let mut frames: Vec<u64> = eligible.iter().filter_map(|&i| cases[i]["frame_index"].as_u64()).collect();
    frames.dedup();
    if parts != frames.len() {
        return Err(format!("{}: its cases use {} frames, one per image: build with TMF_FW_PART=k/{} (got k/{parts})", p.name, frames.len(), frames.len()));
    }
    let frame = frames[part - 1];
    let in_image: Vec<usize> = eligible.iter().copied().filter(|&i| cases[i]["frame_index"].as_u64() == Some(frame)).collect();

    // The frame, from the rendered shard, checked against the fixture's SHA-256.
    let fb = std::fs::read(&frames_path).map_err(|e| format!("{}: {e}", frames_path.display()))?;
    let fs = SafeTensors::deserialize(&fb).map_err(|e| format!("{}: {e}", frames_path.display()))?;
    let tensor = |name: &str| fs.tensor(name).map_err(|e| format!("{}: `{name}`: {e}", frames_path.display()));
    let (vis, tir, idx) = (tensor("visible")?, tensor("thermal")?, tensor("frame_index")?);
    let indices: Vec<u64> = idx.data().chunks_exact(8).map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8]))).collect();
    let k = indices.iter().position(|&v| v == frame).ok_or_else(|| format!("{}: no frame {frame}", frames_path.display()))?;
    let px = SENSOR * SENSOR;
    if vis.dtype() != Dtype::U8 || tir.dtype() != Dtype::U16 || vis.data().len() < (k + 1) * px || tir.data().len() < 2 * (k + 1) * px {
        return Err(format!("{}: expected 512×512 sensor frames (visible U8, thermal U16)", frames_path.display()));
    }
    let (v, t) = (&vis.data()[k * px..(k + 1) * px], &tir.data()[2 * k * px..2 * (k + 1) * px]);
    let sha: String = Sha256::new().chain_update(v).chain_update(t).finalize().iter().map(|b| format!("{b:02x}")).collect();
    let want = cases[in_image[0]]["frame_sha256"].as_str().unwrap_or("");
    if sha != want {
        return Err(format!("{}: frame {frame} has SHA-256 {sha}, the fixture was made on {want} (another simulator or seed)", frames_path.display()));
    }
    let (vis_file, tir_file) = (out.join("frame.visible"), out.join("frame.thermal"));
    write_if_changed(&vis_file, v)?;
    write_if_changed(&tir_file, t)?;

    let f32_bits = |v: f64, what: &str| -> Result<u32> {
        let f = v as f32;
        if f as f64 != v {
            return Err(format!("{}: {what} = {v} is not an f32 value (the int8 heads are Q16)", expected.display()));
        }
        Ok(f.to_bits())
    };
    let blob_len = |f: &Path| std::fs::metadata(f).map(|m| m.len()).map_err(|e| format!("{}: {e}", f.display()));
    let mut src = String::new();
    let w = &mut src;
    writeln!(w, "// Generated by tmf-fw/build.rs from {} — do not edit.", p.name).ok();
    writeln!(w, "pub const VARIANT: &str = {:?};", p.name).ok();
    writeln!(w, "pub const PART: usize = {part};\npub const PARTS: usize = {parts};").ok();
    writeln!(w, "pub const FIXTURE_CASES: usize = {};", eligible.len()).ok();
    writeln!(w, "pub const WORDS: usize = {PIPELINE_WORDS};").ok();
    writeln!(w, "#[link_section = \".tmf_weights\"]").ok();
    writeln!(w, "pub static BLOB: Aligned16<[u8; {}]> = Aligned16(*include_bytes!({:?}));", blob_len(&locator)?, path_str(&locator)?).ok();
    writeln!(w, "#[link_section = \".tmf_weights\"]").ok();
    writeln!(w, "pub static POSE_BLOB: Aligned16<[u8; {}]> = Aligned16(*include_bytes!({:?}));", blob_len(&pose)?, path_str(&pose)?).ok();
    writeln!(w, "#[link_section = \".tmf_fixtures\"]").ok();
    writeln!(w, "pub static FRAME_VISIBLE: Aligned16<[u8; {px}]> = Aligned16(*include_bytes!({:?}));", path_str(&vis_file)?).ok();
    writeln!(w, "#[link_section = \".tmf_fixtures\"]").ok();
    writeln!(w, "pub static FRAME_THERMAL_LE: Aligned16<[u8; {}]> = Aligned16(*include_bytes!({:?}));", 2 * px, path_str(&tir_file)?).ok();
    writeln!(w, "#[link_section = \".tmf_fixtures\"]").ok();
    writeln!(w, "pub static CASES: [Case; {}] = [", in_image.len()).ok();
    for &i in &in_image {
        let c = &cases[i];
        let name = c["name"].as_str().ok_or("case without name")?;
        let range = match (c["range_present"].as_bool(), c["range_m"].as_f64()) {
            (Some(true), Some(r)) => format!("Some(f32::from_bits({:#010x}))", (r as f32).to_bits()),
            _ => "None".into(),
        };
        let mut bits = Vec::with_capacity(PIPELINE_WORDS);
        for (what, values) in [("locator translation", &lt[3 * i..3 * i + 3]), ("locator rotation", &lq[4 * i..4 * i + 4]), ("locator pointing", &lp[4 * i..4 * i + 4]), ("keypoints", &kp[22 * i..22 * i + 22]), ("tie-break", &tie[4 * i..4 * i + 4])] {
            for &v in values {
                bits.push(f32_bits(v, what)?);
            }
        }
        for k in 0..3 {
            bits.push(u32::from_le_bytes(window[12 * i + 4 * k..12 * i + 4 * k + 4].try_into().unwrap_or([0; 4])));
        }
        bits.push(u32::from(used[i] != 0));
        bits.push(u32::from(pose_used[i] != 0));
        let bits: Vec<String> = bits.iter().map(|b| format!("{b:#010x}")).collect();
        writeln!(w, "    Case {{ index: {i}, name: {name:?}, range_m: {range}, expected: [{}] }},", bits.join(", ")).ok();
    }
    writeln!(w, "];").ok();
    write_if_changed(&out.join("fixtures.rs"), src.as_bytes())
}

fn env(key: &str) -> Result<String> {
    std::env::var(key).map_err(|_| format!("{key} is not set (run through cargo)"))
}

fn path_str(p: &Path) -> Result<&str> {
    p.to_str().ok_or_else(|| format!("path {} is not UTF-8", p.display()))
}

fn parse_part(s: &str) -> Result<(usize, usize)> {
    let bad = || format!("TMF_FW_PART must be `k/n` with 1 <= k <= n, got `{s}`");
    let (k, n) = s.split_once('/').ok_or_else(bad)?;
    let (k, n): (usize, usize) = (k.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
    if k == 0 || k > n {
        return Err(bad());
    }
    Ok((k, n))
}

/// Avoid touching unchanged files, so cargo does not recompile the firmware needlessly.
fn write_if_changed(path: &Path, bytes: &[u8]) -> Result<()> {
    if std::fs::read(path).ok().as_deref() == Some(bytes) {
        return Ok(());
    }
    std::fs::write(path, bytes).map_err(|e| format!("write {}: {e}", path.display()))
}

struct Inputs {
    name: String,
    visible: Vec<u8>,
    /// Little-endian u16 counts (the firmware decodes them at compile time).
    thermal: Vec<u8>,
    range: Option<f32>,
}

fn read_inputs(path: &Path) -> Result<Vec<Inputs>> {
    use safetensors::{Dtype, SafeTensors};
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| format!("{}: not safetensors: {e}", path.display()))?;
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
    let names: Vec<String> = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get("cases"))
        .ok_or_else(|| format!("{}: no `cases` metadata", path.display()))
        .and_then(|s| serde_json::from_str(s).map_err(|e| format!("{}: `cases` metadata: {e}", path.display())))?;
    let n = names.len();
    let get = |name: &str, dtype: Dtype, shape: &[usize]| -> Result<Vec<u8>> {
        let t = st.tensor(name).map_err(|e| format!("{}: tensor `{name}`: {e}", path.display()))?;
        if t.dtype() != dtype || t.shape() != shape {
            return Err(format!("{}: tensor `{name}` is {:?} {:?}, expected {dtype:?} {shape:?}", path.display(), t.dtype(), t.shape()));
        }
        Ok(t.data().to_vec())
    };
    let vis = get("visible", Dtype::U8, &[n, 128, 128])?;
    let tir = get("thermal", Dtype::U16, &[n, 128, 128])?;
    let range = get("range_m", Dtype::F32, &[n])?;
    let present = get("range_present", Dtype::U8, &[n])?;
    Ok(names
        .into_iter()
        .enumerate()
        .map(|(i, name)| {
            let r = &range[4 * i..4 * i + 4];
            // The range is given to the model iff range_present = 1, whatever its value
            // (NaN, negative, infinite ranges are cases of their own).
            let range = (present[i] != 0).then(|| f32::from_le_bytes([r[0], r[1], r[2], r[3]]));
            Inputs {
                name,
                visible: vis[i * PIXELS..(i + 1) * PIXELS].to_vec(),
                thermal: tir[2 * i * PIXELS..2 * (i + 1) * PIXELS].to_vec(),
                range,
            }
        })
        .collect())
}

/// Tier-3 expectations: per case `expected.q16` (I32 [n, heads]), `expected.raw` (F32 [n, heads],
/// bit patterns), `expected.range_used` (U8 [n]); case names from the `cases` metadata.
fn read_tier3(path: &Path, heads: usize) -> Result<Vec<(String, Vec<u32>)>> {
    use safetensors::{Dtype, SafeTensors};
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| format!("{}: not safetensors: {e}", path.display()))?;
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
    let names: Vec<String> = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get("cases"))
        .ok_or_else(|| format!("{}: no `cases` metadata", path.display()))
        .and_then(|s| serde_json::from_str(s).map_err(|e| format!("{}: `cases` metadata: {e}", path.display())))?;
    let n = names.len();
    let get = |name: &str, dtype: Dtype, shape: &[usize]| -> Result<Vec<u8>> {
        let t = st.tensor(name).map_err(|e| format!("{}: tensor `{name}`: {e}", path.display()))?;
        if t.dtype() != dtype || t.shape() != shape {
            return Err(format!("{}: tensor `{name}` is {:?} {:?}, expected {dtype:?} {shape:?}", path.display(), t.dtype(), t.shape()));
        }
        Ok(t.data().to_vec())
    };
    let q16 = get("expected.q16", Dtype::I32, &[n, heads])?;
    let raw = get("expected.raw", Dtype::F32, &[n, heads])?;
    let used = get("expected.range_used", Dtype::U8, &[n])?;
    let word = |b: &[u8], i: usize| u32::from_le_bytes([b[4 * i], b[4 * i + 1], b[4 * i + 2], b[4 * i + 3]]);
    Ok(names
        .into_iter()
        .enumerate()
        .map(|(i, name)| {
            let mut bits: Vec<u32> = (0..heads).map(|k| word(&q16, heads * i + k)).collect();
            bits.extend((0..heads).map(|k| word(&raw, heads * i + k)));
            bits.push(u32::from(used[i] != 0));
            (name, bits)
        })
        .collect())
}

fn read_expected(path: &Path) -> Result<Vec<(String, Vec<u32>)>> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let cases = json["cases"].as_array().ok_or_else(|| format!("{}: no `cases` array", path.display()))?;
    cases
        .iter()
        .map(|c| {
            let name = c["name"].as_str().ok_or_else(|| format!("{}: case without name", path.display()))?.to_string();
            let words = c["bits"].as_array().ok_or_else(|| format!("{}: case `{name}` without bits", path.display()))?;
            let bits = words
                .iter()
                .map(|w| {
                    w.as_str()
                        .and_then(|s| s.strip_prefix("0x"))
                        .and_then(|h| u32::from_str_radix(h, 16).ok())
                        .ok_or_else(|| format!("{}: case `{name}`: bad word {w}", path.display()))
                })
                .collect::<Result<Vec<u32>>>()?;
            if bits.len() != WORDS {
                return Err(format!("{}: case `{name}` has {} words, expected {WORDS}", path.display(), bits.len()));
            }
            Ok((name, bits))
        })
        .collect()
}
