//! Reading sensor images from PNG, with checks that name what is wrong.

use anyhow::{bail, Context};
use image::{DynamicImage, ImageReader};
use std::path::Path;
use tmf_nostd::crop::{SENSOR, SENSOR_PIXELS};
use tmf_nostd::pipeline::{SensorThermal, SensorVisible};
use tmf_nostd::{ThermalImage, VisibleImage, IMAGE, PIXELS};

fn open(path: &Path, what: &str, side: usize) -> anyhow::Result<DynamicImage> {
    let img = ImageReader::open(path)
        .with_context(|| format!("{what} image {}: cannot open", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("{what} image {}: cannot read", path.display()))?
        .decode()
        .with_context(|| format!("{what} image {}: not a decodable image", path.display()))?;
    if img.width() as usize != side || img.height() as usize != side {
        bail!(
            "{what} image {}: expected {side}x{side} pixels, got {}x{}",
            path.display(),
            img.width(),
            img.height()
        );
    }
    Ok(img)
}

/// An 8-bit single-channel PNG of `side × side` (`N = side²`).
fn read_luma8<const N: usize>(path: &Path, side: usize) -> anyhow::Result<Box<[u8; N]>> {
    match open(path, "visible", side)? {
        DynamicImage::ImageLuma8(g) => to_array(g.into_raw()),
        other => bail!("visible image {}: expected 8-bit greyscale, got {:?}", path.display(), other.color()),
    }
}

/// A 16-bit single-channel PNG of `side × side` (`N = side²`) holding thermal counts.
fn read_luma16<const N: usize>(path: &Path, side: usize) -> anyhow::Result<Box<[u16; N]>> {
    match open(path, "thermal", side)? {
        DynamicImage::ImageLuma16(g) => to_array(g.into_raw()),
        other => bail!("thermal image {}: expected 16-bit greyscale, got {:?}", path.display(), other.color()),
    }
}

/// An 8-bit single-channel PNG of `IMAGE × IMAGE`: a full-frame network's visible input.
pub fn read_visible(path: &Path) -> anyhow::Result<Box<VisibleImage>> {
    read_luma8::<PIXELS>(path, IMAGE)
}

/// A 16-bit single-channel PNG of `IMAGE × IMAGE` holding thermal counts.
pub fn read_thermal(path: &Path) -> anyhow::Result<Box<ThermalImage>> {
    read_luma16::<PIXELS>(path, IMAGE)
}

/// An 8-bit single-channel PNG of `SENSOR × SENSOR`: a visible sensor frame (the pipeline's input).
pub fn read_sensor_visible(path: &Path) -> anyhow::Result<Box<SensorVisible>> {
    read_luma8::<SENSOR_PIXELS>(path, SENSOR)
}

/// A 16-bit single-channel PNG of `SENSOR × SENSOR` holding thermal counts.
pub fn read_sensor_thermal(path: &Path) -> anyhow::Result<Box<SensorThermal>> {
    read_luma16::<SENSOR_PIXELS>(path, SENSOR)
}

fn to_array<T: Copy + Default, const N: usize>(v: Vec<T>) -> anyhow::Result<Box<[T; N]>> {
    v.into_boxed_slice()
        .try_into()
        .map_err(|_| anyhow::anyhow!("image has the wrong number of pixels"))
}
