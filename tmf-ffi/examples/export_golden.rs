//! Host step of the C golden test (`examples/c/`): converts the golden fixtures into one flat
//! binary file per modality set that a C99 program can read with `fread`, so no input or
//! expected bit is ever copied by hand.
//!
//! ```sh
//! cargo run -p tmf-ffi --example export_golden -- OUT_DIR   # writes OUT_DIR/golden-{fusion,visual}.bin
//! ```
//!
//! Inputs come from `fixtures/tier1/SET.safetensors` (a case's range is present iff
//! `range_present` = 1, whatever `range_m` holds); expected outputs are the frozen bits of
//! `fixtures/tier2/SET.json`, not a fresh run. Layout (all little-endian, no padding):
//!
//! | field | type |
//! |---|---|
//! | magic | `char[8]` = `"TMFGOLD\0"` |
//! | format version | `u32` = 1 |
//! | cases `N` | `u32` |
//! | words per case `W` | `u32` = 24 (see `tmf_host::fixtures::bits`) |
//! | pixels per image `P` | `u32` = 16384 |
//! | then `N` records of: | |
//! | name | `char[32]`, NUL-padded |
//! | visible | `u8[P]` |
//! | thermal | `u16[P]` |
//! | range_m | `f32` (raw bits, NaN/inf preserved) |
//! | range_present | `u32`, 0 or 1 |
//! | expected | `u32[W]` |

use anyhow::{bail, ensure, Context};
use std::path::{Path, PathBuf};
use tmf_host::fixtures::{Tier1, Tier2};

const MAGIC: &[u8; 8] = b"TMFGOLD\0";
const FORMAT: u32 = 1;
const WORDS: usize = 24;
const NAME_BYTES: usize = 32;

fn export(root: &Path, set: &str, out: &Path) -> anyhow::Result<usize> {
    let tier1 = Tier1::read(&root.join(format!("fixtures/tier1/{set}.safetensors")))?;
    let tier2_path = root.join(format!("fixtures/tier2/{set}.json"));
    let tier2: Tier2 = serde_json::from_str(&std::fs::read_to_string(&tier2_path)?)
        .with_context(|| format!("{} is not a tier-2 file", tier2_path.display()))?;
    ensure!(tier1.cases.len() == tier2.cases.len(), "{set}: tier 1 and tier 2 disagree on the case count");
    let mut bytes = Vec::new();
    bytes.extend_from_slice(MAGIC);
    for word in [FORMAT, u32::try_from(tier1.cases.len())?, WORDS as u32, tmf_nostd::PIXELS as u32] {
        bytes.extend_from_slice(&word.to_le_bytes());
    }
    for (case, frozen) in tier1.cases.iter().zip(&tier2.cases) {
        ensure!(case.name == frozen.name, "{set}: case {} vs frozen {}", case.name, frozen.name);
        ensure!(frozen.bits.len() == WORDS, "{set}/{}: {} frozen words", case.name, frozen.bits.len());
        let name = case.name.as_bytes();
        if name.len() >= NAME_BYTES {
            bail!("case name `{}` longer than {} bytes", case.name, NAME_BYTES - 1);
        }
        let mut padded = [0u8; NAME_BYTES];
        padded[..name.len()].copy_from_slice(name);
        bytes.extend_from_slice(&padded);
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

fn main() -> anyhow::Result<()> {
    let out = PathBuf::from(std::env::args().nth(1).context("usage: export_golden OUT_DIR")?);
    std::fs::create_dir_all(&out)?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for set in ["fusion", "visual"] {
        let n = export(&root, set, &out)?;
        println!("wrote {}/golden-{set}.bin ({n} cases)", out.display());
    }
    Ok(())
}
