//! Reading sensor images from PNG, with checks that name what is wrong.

use anyhow::{bail, Context};
use image::{DynamicImage, ImageReader};
use std::path::Path;
use tmf_nostd::{ThermalImage, VisibleImage, IMAGE, PIXELS};

fn open(path: &Path, what: &str) -> anyhow::Result<DynamicImage> {
    let img = ImageReader::open(path)
        .with_context(|| format!("{what} image {}: cannot open", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("{what} image {}: cannot read", path.display()))?
        .decode()
        .with_context(|| format!("{what} image {}: not a decodable image", path.display()))?;
    if img.width() as usize != IMAGE || img.height() as usize != IMAGE {
        bail!(
            "{what} image {}: expected {IMAGE}x{IMAGE} pixels, got {}x{}",
            path.display(),
            img.width(),
            img.height()
        );
    }
    Ok(img)
}

/// An 8-bit single-channel PNG of `IMAGE × IMAGE`.
pub fn read_visible(path: &Path) -> anyhow::Result<Box<VisibleImage>> {
    match open(path, "visible")? {
        DynamicImage::ImageLuma8(g) => to_array(g.into_raw()),
        other => bail!("visible image {}: expected 8-bit greyscale, got {:?}", path.display(), other.color()),
    }
}

/// A 16-bit single-channel PNG of `IMAGE × IMAGE` holding thermal counts.
pub fn read_thermal(path: &Path) -> anyhow::Result<Box<ThermalImage>> {
    match open(path, "thermal")? {
        DynamicImage::ImageLuma16(g) => to_array(g.into_raw()),
        other => bail!("thermal image {}: expected 16-bit greyscale, got {:?}", path.display(), other.color()),
    }
}

fn to_array<T: Copy + Default>(v: Vec<T>) -> anyhow::Result<Box<[T; PIXELS]>> {
    v.into_boxed_slice()
        .try_into()
        .map_err(|_| anyhow::anyhow!("image has the wrong number of pixels"))
}
