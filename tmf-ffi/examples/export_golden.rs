//! Host step of the C golden test (`examples/c/`): converts the golden fixtures into one flat
//! binary file per modality set that a C99 program can read with `fread`, so no input or
//! expected bit is ever copied by hand.
//!
//! ```sh
//! cargo run -p tmf-ffi --example export_golden -- OUT_DIR
//! # writes OUT_DIR/golden-{fusion,visual}.bin (f32, tier 2), golden-{fusion,visual}.int8.bin (int8, tier 3)
//! # and golden-pipeline-fusion.bin (the pipeline's tier 2 on 512×512 sensor frames)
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
    Ok(())
}
