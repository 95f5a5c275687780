//! The blob, layer 3 (f32): typed, fixed-size, zero-copy views of every tensor the compiled
//! model needs. Names and shapes are listed in `docs/blob-format.md`.

use crate::bind::{fc_name, name, Picker};
use crate::blob::{Blob, DType, Precision};
use crate::config::*;
use crate::error::{Error, TensorName};

/// A linear layer `y = x W + b`, weights stored `[in, out]` so that the forward pass
/// accumulates one input at a time across all outputs (vectorises without reassociation).
#[derive(Clone, Copy, Debug)]
pub struct Linear<'a, const I: usize, const O: usize> {
    /// `[I, O]`: row `i` holds the weights from input `i` to every output.
    pub w: &'a [[f32; O]; I],
    /// `[O]`
    pub b: &'a [f32; O],
}

/// LayerNorm affine parameters.
#[derive(Clone, Copy, Debug)]
pub struct Norm<'a> {
    /// `[DIM]` scale.
    pub g: &'a [f32; DIM],
    /// `[DIM]` shift.
    pub b: &'a [f32; DIM],
}

/// One pre-LayerNorm encoder layer.
#[derive(Clone, Copy, Debug)]
pub struct Layer<'a> {
    /// Norm before attention.
    pub ln1: Norm<'a>,
    /// Query projection `[DIM, DIM]`; head `h` owns columns `h*HEAD_DIM..(h+1)*HEAD_DIM`.
    pub q: Linear<'a, DIM, DIM>,
    /// Key projection `[DIM, DIM]`.
    pub k: Linear<'a, DIM, DIM>,
    /// Value projection `[DIM, DIM]`.
    pub v: Linear<'a, DIM, DIM>,
    /// Output projection `[DIM, DIM]` of the concatenated heads.
    pub out: Linear<'a, DIM, DIM>,
    /// Norm before the MLP.
    pub ln2: Norm<'a>,
    /// MLP expansion `[DIM, MLP_HIDDEN]`, followed by GELU.
    pub fc1: Linear<'a, DIM, MLP_HIDDEN>,
    /// MLP contraction `[MLP_HIDDEN, DIM]`.
    pub fc2: Linear<'a, MLP_HIDDEN, DIM>,
}

/// An output head: `fc2(GELU(fc1(cls)))`.
#[derive(Clone, Copy, Debug)]
pub struct Head<'a, const K: usize> {
    /// `[DIM, HEAD_HIDDEN]`
    pub fc1: Linear<'a, DIM, HEAD_HIDDEN>,
    /// `[HEAD_HIDDEN, K]`
    pub fc2: Linear<'a, HEAD_HIDDEN, K>,
}

/// The range token's encoder: `fc2(GELU(fc1(γ(r / range_scale))))`, or `null` without a range.
#[derive(Clone, Copy, Debug)]
pub struct RangeEncoder<'a> {
    /// `[FOURIER]` the static Gaussian kernel B (not learned; stored exactly).
    pub b: &'a [f32; FOURIER],
    /// `[FOURIER_FEATURES, RANGE_HIDDEN]`
    pub fc1: Linear<'a, FOURIER_FEATURES, RANGE_HIDDEN>,
    /// `[RANGE_HIDDEN, DIM]`
    pub fc2: Linear<'a, RANGE_HIDDEN, DIM>,
    /// `[DIM]` learned token used when the LRF returns no (valid) range.
    pub null: &'a [f32; DIM],
}

/// Tensors only the fusion model has.
#[derive(Clone, Copy, Debug)]
pub struct FusionWeights<'a> {
    /// Thermal patch projection `[PATCH_DIM, DIM]`.
    pub thermal: Linear<'a, PATCH_DIM, DIM>,
    /// Range token encoder.
    pub range: RangeEncoder<'a>,
}

/// A 3×3 convolution with bias, weights stored `[ky, kx, in, out]` (HWIO) so that the forward pass
/// accumulates one input channel at a time across all output channels.
#[derive(Clone, Copy, Debug)]
pub struct Conv3x3<'a, const I: usize, const O: usize> {
    /// `[9 = 3·ky + kx, I, O]`
    pub w: &'a [[[f32; O]; I]; 9],
    /// `[O]`
    pub b: &'a [f32; O],
}

/// The crop pose network's visible stem: four 3×3 stride-2 convolutions, zero padding, GELU after
/// the first three; `IMAGE²` grey pixels → the `GRID²` visible tokens.
#[derive(Clone, Copy, Debug)]
pub struct ConvStem<'a> {
    /// `1 → STEM_C1`
    pub c1: Conv3x3<'a, 1, STEM_C1>,
    /// `STEM_C1 → STEM_C2`
    pub c2: Conv3x3<'a, STEM_C1, STEM_C2>,
    /// `STEM_C2 → STEM_C3`
    pub c3: Conv3x3<'a, STEM_C2, STEM_C3>,
    /// `STEM_C3 → DIM`
    pub c4: Conv3x3<'a, STEM_C3, DIM>,
}

/// The encoder and the token embeddings both networks share.
#[derive(Clone, Copy, Debug)]
pub struct Encoder<'a> {
    /// `[DIM]` the CLS token.
    pub cls: &'a [f32; DIM],
    /// `[tokens, DIM]` learned 1-D positional embeddings, one row per sequence slot.
    pub pos: &'a [[f32; DIM]],
    /// `[modality_rows, DIM]` modality embeddings: CLS, visible, thermal, range.
    pub modality: &'a [[f32; DIM]],
    /// The encoder layers.
    pub layers: [Layer<'a>; LAYERS],
    /// Final norm applied to the CLS state before the heads.
    pub norm: Norm<'a>,
}

/// Every weight of the crop pose network ([`crate::CropModel`]), borrowed from the blob.
#[derive(Clone, Copy, Debug)]
pub struct CropWeights<'a> {
    /// Visible convolutional stem.
    pub stem: ConvStem<'a>,
    /// Present exactly when the blob's modality set is [`ModalitySet::Fusion`].
    pub fusion: Option<FusionWeights<'a>>,
    /// Embeddings, encoder, final norm.
    pub encoder: Encoder<'a>,
    /// Keypoint head (`(px − 64) / 64` per coordinate, `u, v` per keypoint).
    pub keypoints: Head<'a, KEYPOINT_OUT>,
    /// Tie-break head (logits over the four z-symmetries).
    pub tie_break: Head<'a, TIE_BREAK_OUT>,
    /// Depth head, optional (`ln(|c_C| / d_crop)`, [`crate::output::KeypointHeads::depth`]): present
    /// when the blob holds `head.depth.*`.
    pub depth: Option<Head<'a, DEPTH_OUT>>,
}

/// Every weight of a model, borrowed from the blob (immutable; the mutable working memory
/// is [`crate::RunState`]).
#[derive(Clone, Copy, Debug)]
pub struct Weights<'a> {
    /// Visible patch projection `[PATCH_DIM, DIM]`.
    pub visible: Linear<'a, PATCH_DIM, DIM>,
    /// Present exactly when the blob's modality set is [`ModalitySet::Fusion`].
    pub fusion: Option<FusionWeights<'a>>,
    /// `[DIM]` the CLS token.
    pub cls: &'a [f32; DIM],
    /// `[tokens, DIM]` learned 1-D positional embeddings, one row per sequence slot.
    pub pos: &'a [[f32; DIM]],
    /// `[modality_rows, DIM]` modality embeddings: CLS, visible, thermal, range.
    pub modality: &'a [[f32; DIM]],
    /// The encoder.
    pub layers: [Layer<'a>; LAYERS],
    /// Final norm applied to the CLS state before the heads.
    pub norm: Norm<'a>,
    /// Translation head (regresses `t / range_scale_m`).
    pub translation: Head<'a, TRANSLATION_OUT>,
    /// Rotation head (quaternion `w, x, y, z` before normalisation).
    pub rotation: Head<'a, ROTATION_OUT>,
    /// Pointing head (Δq `w, x, y, z` before normalisation).
    pub pointing: Head<'a, POINTING_OUT>,
}

impl<'a> Picker<'_, 'a> {
    fn slice(&mut self, name: TensorName, shape: &[usize]) -> Result<&'a [f32], Error> {
        self.typed(name, shape, DType::F32)
    }

    fn vector<const N: usize>(&mut self, name: TensorName) -> Result<&'a [f32; N], Error> {
        let s = self.slice(name.clone(), &[N])?;
        s.try_into().map_err(|_| Error::ShapeMismatch { name })
    }

    fn rows<const C: usize>(&mut self, name: TensorName, rows: usize) -> Result<&'a [[f32; C]], Error> {
        let s = self.slice(name.clone(), &[rows, C])?;
        bytemuck::try_cast_slice(s).map_err(|_| Error::ShapeMismatch { name })
    }

    fn matrix<const I: usize, const O: usize>(&mut self, name: TensorName) -> Result<&'a [[f32; O]; I], Error> {
        let r = self.rows::<O>(name.clone(), I)?;
        r.try_into().map_err(|_| Error::ShapeMismatch { name })
    }

    fn linear<const I: usize, const O: usize>(
        &mut self,
        prefix: &str,
        layer: Option<usize>,
        suffix: &str,
    ) -> Result<Linear<'a, I, O>, Error> {
        let mut w = name(prefix, layer, suffix);
        let mut b = w.clone();
        // Both fit: `name` leaves room for two more bytes on every name the model uses.
        let _ = w.push_str(".w");
        let _ = b.push_str(".b");
        Ok(Linear { w: self.matrix(w)?, b: self.vector(b)? })
    }

    fn norm(&mut self, prefix: &str, layer: Option<usize>, suffix: &str) -> Result<Norm<'a>, Error> {
        let mut g = name(prefix, layer, suffix);
        let mut b = g.clone();
        let _ = g.push_str(".g");
        let _ = b.push_str(".b");
        Ok(Norm { g: self.vector(g)?, b: self.vector(b)? })
    }

    fn head<const K: usize>(&mut self, which: &str) -> Result<Head<'a, K>, Error> {
        Ok(Head {
            fc1: self.linear("head", None, &fc_name(which, 1))?,
            fc2: self.linear("head", None, &fc_name(which, 2))?,
        })
    }

    fn conv<const I: usize, const O: usize>(&mut self, i: usize) -> Result<Conv3x3<'a, I, O>, Error> {
        let w = name("visible.stem", Some(i), "w");
        let s = self.slice(w.clone(), &[3, 3, I, O])?;
        let taps: &[[[f32; O]; I]] = bytemuck::try_cast_slice(s).map_err(|_| Error::ShapeMismatch { name: w.clone() })?;
        Ok(Conv3x3 {
            w: taps.try_into().map_err(|_| Error::ShapeMismatch { name: w })?,
            b: self.vector(name("visible.stem", Some(i), "b"))?,
        })
    }

    fn fusion(&mut self, modalities: ModalitySet) -> Result<Option<FusionWeights<'a>>, Error> {
        if !modalities.fused() {
            return Ok(None);
        }
        Ok(Some(FusionWeights {
            thermal: self.linear("thermal.proj", None, "")?,
            range: RangeEncoder {
                b: self.vector(name("fourier.b", None, ""))?,
                fc1: self.linear("range.fc1", None, "")?,
                fc2: self.linear("range.fc2", None, "")?,
                null: self.vector(name("range.null", None, ""))?,
            },
        }))
    }

    fn encoder(&mut self, modalities: ModalitySet) -> Result<Encoder<'a>, Error> {
        let cls = self.vector(name("cls", None, ""))?;
        let pos = self.rows(name("pos", None, ""), modalities.tokens())?;
        let modality = self.rows(name("modality", None, ""), modalities.modality_rows())?;
        let mut layers = heapless::Vec::<Layer<'a>, LAYERS>::new();
        for l in 0..LAYERS {
            // Capacity is LAYERS, so the push cannot fail; map it anyway rather than panic.
            layers
                .push(self.layer(l)?)
                .map_err(|_| Error::ConfigMismatch)?;
        }
        let layers = layers.into_array().map_err(|_| Error::ConfigMismatch)?;
        let norm = self.norm("norm", None, "")?;
        Ok(Encoder { cls, pos, modality, layers, norm })
    }

    fn layer(&mut self, l: usize) -> Result<Layer<'a>, Error> {
        let at = Some(l);
        Ok(Layer {
            ln1: self.norm("layers", at, "ln1")?,
            q: self.linear("layers", at, "attn.q")?,
            k: self.linear("layers", at, "attn.k")?,
            v: self.linear("layers", at, "attn.v")?,
            out: self.linear("layers", at, "attn.out")?,
            ln2: self.norm("layers", at, "ln2")?,
            fc1: self.linear("layers", at, "mlp.fc1")?,
            fc2: self.linear("layers", at, "mlp.fc2")?,
        })
    }
}

impl<'a> Weights<'a> {
    /// Bind every tensor of a structurally valid blob to the compiled configuration.
    pub fn bind(blob: &Blob<'a>) -> Result<Self, Error> {
        let mut p = Picker::new(blob, Precision::F32, Stage::FullFrame)?;
        let modalities = blob.info().modalities;
        let visible = p.linear("visible.proj", None, "")?;
        let fusion = p.fusion(modalities)?;
        let Encoder { cls, pos, modality, layers, norm } = p.encoder(modalities)?;
        let translation = p.head("translation")?;
        let rotation = p.head("rotation")?;
        let pointing = p.head("pointing")?;
        p.finish()?;
        Ok(Weights { visible, fusion, cls, pos, modality, layers, norm, translation, rotation, pointing })
    }
}

impl<'a> CropWeights<'a> {
    /// Bind every tensor of a structurally valid crop pose network blob to the compiled configuration.
    pub fn bind(blob: &Blob<'a>) -> Result<Self, Error> {
        let mut p = Picker::new(blob, Precision::F32, Stage::Crop)?;
        let modalities = blob.info().modalities;
        let stem = ConvStem { c1: p.conv(0)?, c2: p.conv(1)?, c3: p.conv(2)?, c4: p.conv(3)? };
        let fusion = p.fusion(modalities)?;
        let encoder = p.encoder(modalities)?;
        let keypoints = p.head("keypoints")?;
        let tie_break = p.head("tie_break")?;
        let depth = if p.has_prefix(DEPTH_HEAD_PREFIX) { Some(p.head("depth")?) } else { None };
        p.finish()?;
        Ok(CropWeights { stem, fusion, encoder, keypoints, tie_break, depth })
    }
}
