//! Host step of the C golden test (`examples/c/`): converts the golden fixtures into one flat
//! binary file per modality set that a C99 program can read with `fread`, so no input or
//! expected bit is ever copied by hand.
//!
//! ```sh
//! cargo run -p tmf-ffi --example export_golden -- OUT_DIR
//! # writes OUT_DIR/golden-{fusion,visual}.bin (f32, tier 2), golden-{fusion,visual}.int8.bin (int8, tier 3)
//! # golden-pipeline-fusion.bin (the pipeline's tier 2 on 512×512 sensor frames) and
//! # golden-pipeline-fusion.int8.bin (the int8 pipeline's tier 3)
//! ```
//!
//! f32 (`golden-SET.bin`): inputs come from `fixtures/tier1/SET.safetensors` (a case's range is
//! present iff `range_present` = 1, whatever `range_m` holds); expected outputs are the frozen
//! bits of `fixtures/tier2/SET.json`, not a fresh run; `W` = 24.
//!
//! int8 (`golden-SET.int8.bin`): inputs and expected outputs both come from
//! `fixtures/tier3/SET.safetensors` (the numpy reference's bits, `docs/conformance.md`); the
//! expected words are the 11 raw head outputs (`expected.raw`: the first 11 words of the
//! tier-2 order, exactly `q16 / 2^16`), so `W` = 11 and the C program compares the first `W`
//! words. The export checks that each raw word is exactly its `expected.q16` over 2^16.
//!
//! Layout (all little-endian, no padding):
//!
//! | field | type |
//! |---|---|
//! | magic | `char[8]` = `"TMFGOLD\0"` |
//! | format version | `u32` = 1 |
//! | cases `N` | `u32` |
//! | words per case `W` | `u32` = 24 (f32; see `tmf_host::fixtures::bits`) or 11 (int8: raw heads) |
//! | pixels per image `P` | `u32` = 16384 |
//! | then `N` records of: | |
//! | name | `char[32]`, NUL-padded |
//! | visible | `u8[P]` |
//! | thermal | `u16[P]` |
//! | range_m | `f32` (raw bits, NaN/inf preserved) |
//! | range_present | `u32`, 0 or 1 |
//! | expected | `u32[W]` |
//!
//! Pipeline (`golden-pipeline-fusion.bin`, magic `"TMFPIPE\0"`, the same layout with `P` = 262144
//! and `W` = 73): the sensor frames are the fusion tier-1 inputs upsampled 4× (each pixel a 4×4
//! block), as `tests/pipeline.rs` makes them; the expected words are the frozen bits of
//! `fixtures/tier2/pipeline-fusion.json` without the two crop CRCs (words 3 and 4), which the C ABI
//! does not expose: crop x0, y0, side, crop distance, LRF sizing, the locator's 24 words, the pose's
//! 46 (`tmf_pipeline_estimate`'s first 46 words).
//!
//! Int8 pipeline (`golden-pipeline-fusion.int8.bin`, magic `"TMFPIP8\0"`, `P` = 262144, `W` = 41):
//! the simulator sensor frames of the int8 pipeline's tier 3 (see `export_pipeline_int8`); the
//! expected words are the numpy reference's: crop x0, y0, side, range used, the locator's 11 raw
//! heads, the pose network's 26 raw heads.

use anyhow::{bail, ensure, Context};
use std::path::{Path, PathBuf};
use tmf_host::fixtures::{Tier1, Tier2};

const MAGIC: &[u8; 8] = b"TMFGOLD\0";
const FORMAT: u32 = 1;
const WORDS: usize = 24;
/// Tier 3 holds the raw head outputs only: translation 3, rotation 4, pointing 4.
const INT8_WORDS: usize = 11;
const NAME_BYTES: usize = 32;

fn header(bytes: &mut Vec<u8>, cases: usize, words: usize) -> anyhow::Result<()> {
    header_of(bytes, MAGIC, cases, words, tmf_nostd::PIXELS)
}

fn header_of(bytes: &mut Vec<u8>, magic: &[u8; 8], cases: usize, words: usize, pixels: usize) -> anyhow::Result<()> {
    bytes.extend_from_slice(magic);
    for word in [FORMAT, u32::try_from(cases)?, u32::try_from(words)?, u32::try_from(pixels)?] {
        bytes.extend_from_slice(&word.to_le_bytes());
    }
    Ok(())
}

fn name_field(name: &str) -> anyhow::Result<[u8; NAME_BYTES]> {
    let name = name.as_bytes();
    if name.len() >= NAME_BYTES {
        bail!("case name `{}` longer than {} bytes", String::from_utf8_lossy(name), NAME_BYTES - 1);
    }
    let mut padded = [0u8; NAME_BYTES];
    padded[..name.len()].copy_from_slice(name);
    Ok(padded)
}

/// `golden-SET.int8.bin` from `fixtures/tier3/SET.safetensors`.
fn export_int8(root: &Path, set: &str, out: &Path) -> anyhow::Result<usize> {
    use safetensors::SafeTensors;
    let path = root.join(format!("fixtures/tier3/{set}.safetensors"));
    let file = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let st = SafeTensors::deserialize(&file).with_context(|| format!("{} is not safetensors", path.display()))?;
    let (_, meta) = SafeTensors::read_metadata(&file)?;
    let md = meta.metadata().clone().context("tier 3 without metadata")?;
    let names: Vec<String> = serde_json::from_str(md.get("cases").context("tier 3 without `cases`")?)?;
    let t = |n: &str| -> anyhow::Result<Vec<u8>> { Ok(st.tensor(n).with_context(|| format!("{set}: no `{n}`"))?.data().to_vec()) };
    let (vis, tir, rng, present) = (t("visible")?, t("thermal")?, t("range_m")?, t("range_present")?);
    let (q16, raw) = (t("expected.q16")?, t("expected.raw")?);
    let n = names.len();
    let p = tmf_nostd::PIXELS;
    ensure!(vis.len() == n * p && tir.len() == 2 * n * p, "{set}: image tensors disagree with {n} cases");
    ensure!(rng.len() == 4 * n && present.len() >= n, "{set}: range tensors disagree with {n} cases");
    ensure!(q16.len() == 4 * INT8_WORDS * n && raw.len() == 4 * INT8_WORDS * n, "{set}: expected tensors disagree");
    let present_at = |i: usize| -> bool { present.get(i * (present.len() / n)).is_some_and(|&b| b != 0) };
    let word = |b: &[u8], i: usize| u32::from_le_bytes([b[4 * i], b[4 * i + 1], b[4 * i + 2], b[4 * i + 3]]);
    let mut bytes = Vec::new();
    header(&mut bytes, n, INT8_WORDS)?;
    for (i, name) in names.iter().enumerate() {
        bytes.extend_from_slice(&name_field(name)?);
        bytes.extend_from_slice(&vis[i * p..(i + 1) * p]);
        bytes.extend_from_slice(&tir[2 * i * p..2 * (i + 1) * p]);
        let has_range = present_at(i);
        bytes.extend_from_slice(&(if has_range { word(&rng, i) } else { 0 }).to_le_bytes());
        bytes.extend_from_slice(&u32::from(has_range).to_le_bytes());
        for k in 0..INT8_WORDS {
            let (r, q) = (word(&raw, INT8_WORDS * i + k), word(&q16, INT8_WORDS * i + k) as i32);
            ensure!(f32::from_bits(r) == q as f32 / 65536.0, "{set}/{name}: raw word {k} is not q16 / 2^16");
            bytes.extend_from_slice(&r.to_le_bytes());
        }
    }
    let path = out.join(format!("golden-{set}.int8.bin"));
    std::fs::write(&path, &bytes).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(n)
}

fn export(root: &Path, set: &str, out: &Path) -> anyhow::Result<usize> {
    let tier1 = Tier1::read(&root.join(format!("fixtures/tier1/{set}.safetensors")))?;
    let tier2_path = root.join(format!("fixtures/tier2/{set}.json"));
    let tier2: Tier2 = serde_json::from_str(&std::fs::read_to_string(&tier2_path)?)
        .with_context(|| format!("{} is not a tier-2 file", tier2_path.display()))?;
    ensure!(tier1.cases.len() == tier2.cases.len(), "{set}: tier 1 and tier 2 disagree on the case count");
    let mut bytes = Vec::new();
    header(&mut bytes, tier1.cases.len(), WORDS)?;
    for (case, frozen) in tier1.cases.iter().zip(&tier2.cases) {
        ensure!(case.name == frozen.name, "{set}: case {} vs frozen {}", case.name, frozen.name);
        ensure!(frozen.bits.len() == WORDS, "{set}/{}: {} frozen words", case.name, frozen.bits.len());
        bytes.extend_from_slice(&name_field(&case.name)?);
        bytes.extend_from_slice(&case.visible[..]);
        bytes.extend(case.thermal.iter().flat_map(|c| c.to_le_bytes()));
        bytes.extend_from_slice(&case.range_m.unwrap_or(0.0).to_le_bytes());
        bytes.extend_from_slice(&u32::from(case.range_m.is_some()).to_le_bytes());
        for word in &frozen.bits {
            let w = u32::from_str_radix(word.trim_start_matches("0x"), 16)
                .with_context(|| format!("{set}/{}: bad word {word}", case.name))?;
            bytes.extend_from_slice(&w.to_le_bytes());
        }
    }
    let path = out.join(format!("golden-{set}.bin"));
    std::fs::write(&path, &bytes).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(tier1.cases.len())
}

/// `golden-pipeline-fusion.bin` from the fusion tier-1 inputs and `fixtures/tier2/pipeline-fusion.json`.
fn export_pipeline(root: &Path, out: &Path) -> anyhow::Result<usize> {
    const PIPELINE_WORDS: usize = 75;
    let tier1 = Tier1::read(&root.join("fixtures/tier1/fusion.safetensors"))?;
    let tier2: Tier2 = serde_json::from_str(&std::fs::read_to_string(root.join("fixtures/tier2/pipeline-fusion.json"))?)?;
    ensure!(tier1.cases.len() == tier2.cases.len(), "pipeline: tier 1 and tier 2 disagree on the case count");
    let (side, sensor) = (tmf_nostd::crop::SENSOR, tmf_nostd::crop::SENSOR_PIXELS);
    let up = |i: usize| (i / side / 4) * tmf_nostd::IMAGE + (i % side) / 4;
    let mut bytes = Vec::new();
    header_of(&mut bytes, b"TMFPIPE\0", tier1.cases.len(), PIPELINE_WORDS - 2, sensor)?;
    for (case, frozen) in tier1.cases.iter().zip(&tier2.cases) {
        ensure!(case.name == frozen.name && frozen.bits.len() == PIPELINE_WORDS, "pipeline/{}: frozen case", case.name);
        bytes.extend_from_slice(&name_field(&case.name)?);
        bytes.extend((0..sensor).map(|i| case.visible[up(i)]));
        bytes.extend((0..sensor).flat_map(|i| case.thermal[up(i)].to_le_bytes()));
        bytes.extend_from_slice(&case.range_m.unwrap_or(0.0).to_le_bytes());
        bytes.extend_from_slice(&u32::from(case.range_m.is_some()).to_le_bytes());
        for (k, word) in frozen.bits.iter().enumerate().filter(|(k, _)| *k != 3 && *k != 4) {
            let w = u32::from_str_radix(word.trim_start_matches("0x"), 16).with_context(|| format!("pipeline/{}: word {k}", case.name))?;
            bytes.extend_from_slice(&w.to_le_bytes());
        }
    }
    let path = out.join("golden-pipeline-fusion.bin");
    std::fs::write(&path, &bytes).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(tier1.cases.len())
}

/// `golden-pipeline-fusion.int8.bin` from the int8 pipeline's tier 3 (`fixtures/tier3/pipeline-fusion.safetensors`,
/// the numpy reference's outputs): the sensor frames rendered again from (seed, index) with the
/// recorded shift and range, as `tests/pipeline_reference.rs` does, and per case the words
/// x0, y0, side, range_used, the locator's 11 raw head outputs and the pose network's 26
/// (exact Q16 values in f32, so every word is compared bit for bit).
fn export_pipeline_int8(root: &Path, out: &Path) -> anyhow::Result<usize> {
    const INT8_PIPELINE_WORDS: usize = 4 + 11 + 26;
    let path = root.join("fixtures/tier3/pipeline-fusion.safetensors");
    let bytes = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let st = safetensors::SafeTensors::deserialize(&bytes)?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)?;
    let meta = meta.metadata().clone().context("tier-3 pipeline fixture without metadata")?;
    let cases: Vec<serde_json::Value> = serde_json::from_str(meta.get("cases").context("no cases")?)?;
    let seed: u64 = meta.get("seed").context("no seed")?.parse()?;
    let f64s = |name: &str| -> anyhow::Result<Vec<f64>> {
        Ok(st.tensor(name)?.data().chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap_or([0; 8]))).collect())
    };
    let raws = [f64s("locator.raw.translation")?, f64s("locator.raw.rotation")?, f64s("locator.raw.pointing")?, f64s("pose.raw.keypoints")?, f64s("pose.raw.tie_break")?];
    let widths = [3, 4, 4, 22, 4];
    let windows: Vec<i32> = st.tensor("window")?.data().chunks_exact(4).map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    let used = st.tensor("range_used")?.data().to_vec();
    let sim = tmf_sim::Simulator::new(tmf_sim::Config::new(tmf_sim::CaseSel::Mixed));
    let side = tmf_nostd::crop::SENSOR;
    let shift = |img: &[u8], px: usize, d: usize| -> Vec<u8> {
        // Move the content down and right by `d` pixels, zero fill (pipeline_ref.shift), on
        // `px`-byte pixels.
        let mut o = vec![0u8; img.len()];
        for r in d..side {
            let (dst, src) = ((r * side + d) * px, ((r - d) * side) * px);
            o[dst..(r + 1) * side * px].copy_from_slice(&img[src..src + (side - d) * px]);
        }
        o
    };
    let mut out_bytes = Vec::new();
    header_of(&mut out_bytes, b"TMFPIP8\0", cases.len(), INT8_PIPELINE_WORDS, tmf_nostd::crop::SENSOR_PIXELS)?;
    for (i, c) in cases.iter().enumerate() {
        let name = c["name"].as_str().context("case name")?;
        let f = sim.sensor_frame(seed, c["frame_index"].as_u64().context("frame_index")?);
        let mut both = f.visible.clone();
        both.extend(f.thermal.iter().flat_map(|v| v.to_le_bytes()));
        ensure!(tmf_host::fixtures::sha256_hex(&both) == c["frame_sha256"].as_str().unwrap_or(""), "{name}: the simulator renders another frame than the reference read");
        let d = c["shift"].as_u64().context("shift")? as usize;
        let thermal: Vec<u8> = f.thermal.iter().flat_map(|v| v.to_le_bytes()).collect();
        let (vis, tir) = if d > 0 { (shift(&f.visible, 1, d), shift(&thermal, 2, d)) } else { (f.visible.clone(), thermal) };
        let present = c["range_present"].as_bool().context("range_present")?;
        let range = if present { c["range_m"].as_f64().context("range_m")? as f32 } else { 0.0 };
        out_bytes.extend_from_slice(&name_field(name)?);
        out_bytes.extend_from_slice(&vis);
        out_bytes.extend_from_slice(&tir);
        out_bytes.extend_from_slice(&range.to_le_bytes());
        out_bytes.extend_from_slice(&u32::from(present).to_le_bytes());
        for w in &windows[3 * i..3 * i + 3] {
            out_bytes.extend_from_slice(&w.to_le_bytes());
        }
        out_bytes.extend_from_slice(&u32::from(used[i]).to_le_bytes());
        for (raw, w) in raws.iter().zip(widths) {
            for v in &raw[w * i..w * (i + 1)] {
                let x = *v as f32;
                ensure!(f64::from(x) == *v && (x * 65536.0).fract() == 0.0, "{name}: {v} is not a Q16 value");
                out_bytes.extend_from_slice(&x.to_bits().to_le_bytes());
            }
        }
    }
    let path = out.join("golden-pipeline-fusion.int8.bin");
    std::fs::write(&path, &out_bytes).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(cases.len())
}

fn main() -> anyhow::Result<()> {
    let out = PathBuf::from(std::env::args().nth(1).context("usage: export_golden OUT_DIR")?);
    std::fs::create_dir_all(&out)?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for set in ["fusion", "visual"] {
        let n = export(&root, set, &out)?;
        println!("wrote {}/golden-{set}.bin ({n} cases)", out.display());
        let n = export_int8(&root, set, &out)?;
        println!("wrote {}/golden-{set}.int8.bin ({n} cases)", out.display());
    }
    let n = export_pipeline(&root, &out)?;
    println!("wrote {}/golden-pipeline-fusion.bin ({n} cases)", out.display());
    let n = export_pipeline_int8(&root, &out)?;
    println!("wrote {}/golden-pipeline-fusion.int8.bin ({n} cases)", out.display());
    Ok(())
}
