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
    println!("cargo::rustc-check-cfg=cfg(tmf_network, values(\"full-frame\", \"crop\"))");

    // cortex-m-rt's link.x includes `memory.x` from the linker search path.
    std::fs::copy(manifest.join("memory.x"), out.join("memory.x")).map_err(|e| format!("copy memory.x: {e}"))?;
    println!("cargo:rustc-link-search={}", out.display());

    let name = std::env::var("TMF_FW_VARIANT").unwrap_or_else(|_| "fusion-f32".into());
    let variant = VARIANTS.iter().find(|v| v.name == name).ok_or_else(|| {
        let known: Vec<_> = VARIANTS.iter().map(|v| v.name).collect();
        format!("unknown TMF_FW_VARIANT `{name}` (known: {})", known.join(", "))
    })?;
    let (part, parts) = parse_part(&std::env::var("TMF_FW_PART").unwrap_or_else(|_| "1/1".into()))?;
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
