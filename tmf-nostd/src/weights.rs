//! The blob, layer 2: typed, fixed-size, zero-copy views of every tensor the compiled
//! model needs. Names and shapes are listed in `docs/blob-format.md`.

use crate::blob::{Blob, DType, MAX_TENSORS};
use crate::config::*;
use crate::error::{Error, TensorName};
use core::fmt::Write;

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

/// Looks tensors up by name, checks dtype and shape, and remembers which table rows were
/// used so that leftovers can be rejected.
pub(crate) struct Picker<'b, 'a> {
    pub(crate) blob: &'b Blob<'a>,
    pub(crate) used: [bool; MAX_TENSORS],
}

pub(crate) fn name(prefix: &str, layer: Option<usize>, suffix: &str) -> TensorName {
    let mut s = TensorName::new();
    // A name that does not fit is truncated; it then matches nothing and reports missing.
    let _ = match layer {
        Some(l) => write!(s, "{prefix}.{l}.{suffix}"),
        None if suffix.is_empty() => write!(s, "{prefix}"),
        None => write!(s, "{prefix}.{suffix}"),
    };
    s
}

impl<'a> Picker<'_, 'a> {
    fn slice(&mut self, name: TensorName, shape: &[usize]) -> Result<&'a [f32], Error> {
        self.typed(name, shape, DType::F32)
    }

    /// The tensor `name`, which must have exactly `dtype` and `shape`, viewed as `T`.
    pub(crate) fn typed<T: bytemuck::Pod>(&mut self, name: TensorName, shape: &[usize], dtype: DType) -> Result<&'a [T], Error> {
        let (index, entry) = self
            .blob
            .entries()
            .enumerate()
            .find(|(_, t)| t.name == name)
            .ok_or_else(|| Error::MissingTensor { name: name.clone() })?;
        let shape_ok = entry.shape.len() == shape.len()
            && entry.shape.iter().zip(shape).all(|(&a, &b)| a as usize == b);
        if entry.dtype != dtype || !shape_ok {
            return Err(Error::ShapeMismatch { name });
        }
        if let Some(u) = self.used.get_mut(index) {
            *u = true;
        }
        self.blob
            .tensor_as(&entry, dtype)
            .ok_or(Error::ShapeMismatch { name })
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

    /// Every table row must have been picked exactly once.
    pub(crate) fn finish(&self) -> Result<(), Error> {
        let n = self.blob.len();
        match self.used.iter().take(n).position(|u| !u) {
            Some(index) => Err(Error::UnexpectedTensor { index: index as u16 }),
            None => Ok(()),
        }
    }
}

pub(crate) fn fc_name(which: &str, k: u8) -> heapless::String<24> {
    let mut s = heapless::String::new();
    let _ = write!(s, "{which}.fc{k}");
    s
}

impl<'a> Weights<'a> {
    /// Bind every tensor of a structurally valid blob to the compiled configuration.
    pub fn bind(blob: &Blob<'a>) -> Result<Self, Error> {
        let header = blob.info();
        if header.config != COMPILED {
            return Err(Error::ConfigMismatch);
        }
        if !header.norm.is_valid() {
            return Err(Error::BadNormalisation);
        }
        if crate::int8::weights::is_int8(blob) {
            return Err(Error::WrongPrecision);
        }
        let modalities = header.modalities;
        let mut p = Picker { blob, used: [false; MAX_TENSORS] };
        let visible = p.linear("visible.proj", None, "")?;
        let fusion = if modalities.fused() {
            Some(FusionWeights {
                thermal: p.linear("thermal.proj", None, "")?,
                range: RangeEncoder {
                    b: p.vector(name("fourier.b", None, ""))?,
                    fc1: p.linear("range.fc1", None, "")?,
                    fc2: p.linear("range.fc2", None, "")?,
                    null: p.vector(name("range.null", None, ""))?,
                },
            })
        } else {
            None
        };
        let cls = p.vector(name("cls", None, ""))?;
        let pos = p.rows(name("pos", None, ""), modalities.tokens())?;
        let modality = p.rows(name("modality", None, ""), modalities.modality_rows())?;
        let mut layers = heapless::Vec::<Layer<'a>, LAYERS>::new();
        for l in 0..LAYERS {
            // Capacity is LAYERS, so the push cannot fail; map it anyway rather than panic.
            layers
                .push(p.layer(l)?)
                .map_err(|_| Error::ConfigMismatch)?;
        }
        let layers = layers.into_array().map_err(|_| Error::ConfigMismatch)?;
        let norm = p.norm("norm", None, "")?;
        let translation = p.head("translation")?;
        let rotation = p.head("rotation")?;
        let pointing = p.head("pointing")?;
        p.finish()?;
        Ok(Weights { visible, fusion, cls, pos, modality, layers, norm, translation, rotation, pointing })
    }
}
