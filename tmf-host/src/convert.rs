//! `tmf convert`: a safetensors file written by `training/tmf_net.py` → a weight blob.
//!
//! The safetensors metadata carries `modalities`, `config` and `norm` (JSON) and `stage`
//! (`full-frame`, the default, or `crop`); tensor names are the blob names, with linear weights
//! (`*.w`, rank 2) in PyTorch's `[out, in]` layout, transposed here to the blob's `[in, out]`, and
//! convolution weights (`*.w`, rank 4) in PyTorch's `[out, in, kh, kw]`, rearranged to the blob's
//! `[kh, kw, in, out]`.

use crate::blob_writer::{encode, BlobMeta, Tensor};
use anyhow::{anyhow, bail, Context};
use safetensors::{Dtype, SafeTensors};
use serde::Deserialize;
use tmf_nostd::config::{PipelineGeometry, Stage, COMPILED_GEOMETRY};
use tmf_nostd::{ModalitySet, ModelConfig, Normalisation};

#[derive(Deserialize)]
struct ConfigJson {
    image: u16,
    patch: u16,
    dim: u16,
    heads: u16,
    layers: u16,
    mlp_hidden: u16,
    fourier: u16,
    range_hidden: u16,
    head_hidden: u16,
}

#[derive(Deserialize)]
struct NormJson {
    visible_mean: f32,
    visible_std: f32,
    thermal_full_scale: f32,
    thermal_mean: f32,
    thermal_std: f32,
    range_scale_m: f32,
    layernorm_eps: f32,
}

/// The `stage` metadata of a TMF safetensors file (absent: the full-frame network, as every file
/// written before the crop network existed).
pub fn read_stage(st_bytes: &[u8]) -> anyhow::Result<Stage> {
    let (_, meta) = SafeTensors::read_metadata(st_bytes).context("not a safetensors file")?;
    match meta.metadata().as_ref().and_then(|m| m.get("stage")).map(String::as_str) {
        None | Some("full-frame") => Ok(Stage::FullFrame),
        Some("crop") => Ok(Stage::Crop),
        Some(other) => bail!("unknown stage `{other}` (expected `full-frame` or `crop`)"),
    }
}

#[derive(Deserialize)]
struct GeometryJson {
    sensor_px: u16,
    focal_px: f32,
    crop_extent_m: f32,
}

/// The `geometry` metadata of a TMF safetensors file: the sensor frame and crop scale the network was
/// trained for (absent: the compiled pipeline's, which every file written before it was recorded
/// was trained for).
pub fn read_geometry(st_bytes: &[u8]) -> anyhow::Result<PipelineGeometry> {
    let (_, meta) = SafeTensors::read_metadata(st_bytes).context("not a safetensors file")?;
    match meta.metadata().as_ref().and_then(|m| m.get("geometry")) {
        None => Ok(COMPILED_GEOMETRY),
        Some(g) => {
            let g: GeometryJson = serde_json::from_str(g).context("metadata `geometry`")?;
            Ok(PipelineGeometry { sensor_px: g.sensor_px, focal_px: g.focal_px, crop_extent_m: g.crop_extent_m })
        }
    }
}

/// Parse the metadata of a TMF safetensors file.
pub fn read_meta(st_bytes: &[u8]) -> anyhow::Result<BlobMeta> {
    let (_, meta) = SafeTensors::read_metadata(st_bytes).context("not a safetensors file")?;
    let md = meta.metadata().as_ref().ok_or_else(|| anyhow!("safetensors file has no metadata"))?;
    let get = |k: &str| md.get(k).ok_or_else(|| anyhow!("safetensors metadata lacks `{k}`"));
    let modalities = match get("modalities")?.as_str() {
        "fusion" => ModalitySet::Fusion,
        "visual" => ModalitySet::Visual,
        other => bail!("unknown modality set `{other}`"),
    };
    let c: ConfigJson = serde_json::from_str(get("config")?).context("metadata `config`")?;
    let n: NormJson = serde_json::from_str(get("norm")?).context("metadata `norm`")?;
    Ok(BlobMeta {
        config: ModelConfig {
            image: c.image,
            patch: c.patch,
            dim: c.dim,
            heads: c.heads,
            layers: c.layers,
            mlp_hidden: c.mlp_hidden,
            fourier: c.fourier,
            range_hidden: c.range_hidden,
            head_hidden: c.head_hidden,
        },
        modalities,
        stage: read_stage(st_bytes)?,
        geometry: read_geometry(st_bytes)?,
        norm: Normalisation {
            visible_mean: n.visible_mean,
            visible_std: n.visible_std,
            thermal_full_scale: n.thermal_full_scale,
            thermal_mean: n.thermal_mean,
            thermal_std: n.thermal_std,
            range_scale_m: n.range_scale_m,
            layernorm_eps: n.layernorm_eps,
        },
    })
}

/// The tensors of a TMF safetensors file in blob layout, sorted by name.
pub fn read_tensors(st_bytes: &[u8]) -> anyhow::Result<Vec<Tensor>> {
    let st = SafeTensors::deserialize(st_bytes).context("not a safetensors file")?;
    let mut out = Vec::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            bail!("tensor {name}: dtype {:?}, expected F32", view.dtype());
        }
        let data: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let shape: Vec<u32> = view.shape().iter().map(|&d| u32::try_from(d)).collect::<Result<_, _>>()?;
        let (shape, data) = if name.ends_with(".w") && shape.len() == 2 {
            let (o, i) = (shape[0] as usize, shape[1] as usize);
            let mut t = vec![0f32; data.len()];
            for r in 0..o {
                for c in 0..i {
                    t[c * o + r] = data[r * i + c];
                }
            }
            (vec![shape[1], shape[0]], t)
        } else if name.ends_with(".w") && shape.len() == 4 {
            let [o, i, kh, kw] = [0, 1, 2, 3].map(|k| shape[k] as usize);
            let mut t = vec![0f32; data.len()];
            for oc in 0..o {
                for ic in 0..i {
                    for y in 0..kh {
                        for x in 0..kw {
                            t[((y * kw + x) * i + ic) * o + oc] = data[((oc * i + ic) * kh + y) * kw + x];
                        }
                    }
                }
            }
            (vec![shape[2], shape[3], shape[1], shape[0]], t)
        } else {
            (shape, data)
        };
        out.push(Tensor { name, shape, data });
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// Convert safetensors bytes to a blob, and prove the result loads in the flight crate (as the
/// network its `stage` names).
pub fn safetensors_to_blob(st_bytes: &[u8]) -> anyhow::Result<Vec<u8>> {
    let meta = read_meta(st_bytes)?;
    let stage = meta.stage;
    let tensors = read_tensors(st_bytes)?;
    let blob = encode(&meta, &tensors)?;
    let aligned = crate::aligned::AlignedBytes::from_bytes(&blob);
    let loaded = match stage {
        Stage::Crop => tmf_nostd::CropModel::new_checked(aligned.as_bytes()).map(|_| ()),
        _ => tmf_nostd::Model::new_checked(aligned.as_bytes()).map(|_| ()),
    };
    loaded.map_err(|e| anyhow!("the converted blob does not load as a {stage:?} network: {e}"))?;
    Ok(blob)
}
