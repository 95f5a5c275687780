//! Typed, fixed-size, zero-copy views of an int8 blob (`docs/int8-spec.md` §3), bound to the
//! compiled configuration, with every quantisation parameter range-checked once at load so
//! that no integer operation of the forward pass can overflow.

use crate::bind::{fc_name, name, Picker};
use crate::blob::{Blob, DType, Precision};
use crate::config::*;
use crate::error::{Error, TensorName};

/// Entries of the shared sine table (one full turn).
pub const SIN_TABLE: usize = 1024;
/// Entries of the `2^(-f/64)` table of the integer softmax.
pub const EXP2_TABLE: usize = 64;
/// Entries of a GELU table (one per int8 input value).
pub const GELU_TABLE: usize = 256;
/// Length of an integer LayerNorm parameter vector: `G[DIM]`, `B[DIM]`, `E`, `Q`.
pub const NORM_PARAMS: usize = 2 * DIM + 2;

/// Largest accepted bias magnitude (accumulator units): keeps `bias + Σ x·w` inside `i32`.
pub const MAX_BIAS: i32 = 1 << 29;

/// An int8 linear layer: `acc_o = bias_o + Σ_i x_i · w[o][i]` in `i32`, then requantised
/// with the per-output-channel multiplier and shift.
#[derive(Clone, Copy, Debug)]
pub struct QLinear<'a, const I: usize, const O: usize> {
    /// `[O, I]` int8 weights (symmetric, per output channel), tensor `<base>.wt`: one output's
    /// weights contiguous, so each output is a dot product over contiguous memory (the
    /// pair multiply-adds of `pmaddwd`/VNNI; `docs/int8-spec.md` §3).
    pub w: &'a [[i8; I]; O],
    /// `[3, O]`: row 0 bias (accumulator units), row 1 multiplier `M ∈ [0, 2^31)`,
    /// row 2 right shift `s ∈ [1, 62]`.
    pub rq: &'a [[i32; O]; 3],
}

/// Integer LayerNorm parameters: `G[DIM]`, `B[DIM]`, `E ≥ 1`, `Q ∈ [1, 62]`.
#[derive(Clone, Copy, Debug)]
pub struct QNorm<'a> {
    /// See `docs/int8-spec.md` §6.
    pub p: &'a [i32; NORM_PARAMS],
}

/// One int8 encoder layer.
#[derive(Clone, Copy, Debug)]
pub struct QLayer<'a> {
    /// Norm before attention.
    pub ln1: QNorm<'a>,
    /// Query, key, value and output projections.
    pub q: QLinear<'a, DIM, DIM>,
    /// Key projection.
    pub k: QLinear<'a, DIM, DIM>,
    /// Value projection.
    pub v: QLinear<'a, DIM, DIM>,
    /// Output projection (requantised into the residual stream).
    pub out: QLinear<'a, DIM, DIM>,
    /// `[M_softmax, s_softmax, M_ctx, s_ctx]`.
    pub attn: &'a [i32; 4],
    /// Norm before the MLP.
    pub ln2: QNorm<'a>,
    /// MLP expansion.
    pub fc1: QLinear<'a, DIM, MLP_HIDDEN>,
    /// GELU table of the MLP.
    pub gelu: &'a [i8; GELU_TABLE],
    /// MLP contraction (requantised into the residual stream).
    pub fc2: QLinear<'a, MLP_HIDDEN, DIM>,
}

/// An int8 output head; `fc2` requantises to Q16 fixed point.
#[derive(Clone, Copy, Debug)]
pub struct QHead<'a, const K: usize> {
    /// `[DIM, HEAD_HIDDEN]`
    pub fc1: QLinear<'a, DIM, HEAD_HIDDEN>,
    /// GELU table.
    pub gelu: &'a [i8; GELU_TABLE],
    /// `[HEAD_HIDDEN, K]`
    pub fc2: QLinear<'a, HEAD_HIDDEN, K>,
}

/// The int8 range-token encoder.
#[derive(Clone, Copy, Debug)]
pub struct QRange<'a> {
    /// `[FOURIER]` phase increment per range unit (2^-10 m), one turn = 2^32.
    pub phase: &'a [i32; FOURIER],
    /// `[SIN_TABLE]` `sin` of one turn, int8 at scale 1/127.
    pub sin: &'a [i8; SIN_TABLE],
    /// `[FOURIER_FEATURES, RANGE_HIDDEN]`
    pub fc1: QLinear<'a, FOURIER_FEATURES, RANGE_HIDDEN>,
    /// GELU table.
    pub gelu: &'a [i8; GELU_TABLE],
    /// `[RANGE_HIDDEN, DIM]`, requantised into the residual stream.
    pub fc2: QLinear<'a, RANGE_HIDDEN, DIM>,
    /// `[DIM]` the null-range token in residual units.
    pub null: &'a [i16; DIM],
}

/// Tensors only the fusion model has.
#[derive(Clone, Copy, Debug)]
pub struct QFusion<'a> {
    /// Thermal patch projection (input: clamped counts minus 8192, as `i16`).
    pub thermal: QLinear<'a, PATCH_DIM, DIM>,
    /// Range token encoder.
    pub range: QRange<'a>,
}

/// Every weight and quantisation parameter of an int8 model, borrowed from the blob.
#[derive(Clone, Copy, Debug)]
pub struct Int8Weights<'a> {
    /// Visible patch projection (input: pixel minus 128, as `i16`).
    pub visible: QLinear<'a, PATCH_DIM, DIM>,
    /// Present exactly for [`ModalitySet::Fusion`].
    pub fusion: Option<QFusion<'a>>,
    /// `[DIM]` the CLS token in residual units.
    pub cls: &'a [i16; DIM],
    /// `[tokens, DIM]` positional plus modality embedding of every slot, residual units.
    pub embed: &'a [[i16; DIM]],
    /// The encoder.
    pub layers: [QLayer<'a>; LAYERS],
    /// Final norm of the CLS state.
    pub norm: QNorm<'a>,
    /// Translation head.
    pub translation: QHead<'a, TRANSLATION_OUT>,
    /// Rotation head.
    pub rotation: QHead<'a, ROTATION_OUT>,
    /// Pointing head.
    pub pointing: QHead<'a, POINTING_OUT>,
    /// `[EXP2_TABLE]` `round(2^15 · 2^(-f/64))`, each in `[1, 2^15]`.
    pub exp2: &'a [i32; EXP2_TABLE],
}

/// Inputs per output of each stem convolution: the `3 × 3 × in` taps, gathered `[ky, kx, in]`.
pub const STEM_TAPS: [usize; 4] = [9, 9 * STEM_C1, 9 * STEM_C2, 9 * STEM_C3];

/// An int8 3×3 stride-2 convolution as a linear layer over its gathered taps
/// (`docs/int8-spec.md` §11): `w` is `[O, 9·I]`, one output's taps contiguous in `[ky, kx, in]`
/// order. A tap outside the input reads `pad`, the input code of the real value 0.
#[derive(Clone, Copy, Debug)]
pub struct QConv<'a, const K: usize, const O: usize> {
    /// The weights and requantisation over the `K = 9·I` gathered taps.
    pub lin: QLinear<'a, K, O>,
    /// The code a padding tap reads.
    pub pad: i8,
}

/// The int8 visible stem of the crop pose network: the first three convolutions output int8
/// through a GELU table each; the fourth joins the residual stream (the visible tokens).
#[derive(Clone, Copy, Debug)]
pub struct QStem<'a> {
    /// `1 → STEM_C1`, input `pixel − 128`; `pad` is the code of the normalised 0.
    pub c1: QConv<'a, { STEM_TAPS[0] }, STEM_C1>,
    /// `STEM_C1 → STEM_C2`; `pad` = `gelu[0][128]` (GELU(0) = 0).
    pub c2: QConv<'a, { STEM_TAPS[1] }, STEM_C2>,
    /// `STEM_C2 → STEM_C3`.
    pub c3: QConv<'a, { STEM_TAPS[2] }, STEM_C3>,
    /// `STEM_C3 → DIM`, requantised into the residual stream.
    pub c4: QConv<'a, { STEM_TAPS[3] }, DIM>,
    /// The GELU tables after `c1`, `c2`, `c3`.
    pub gelu: [&'a [i8; GELU_TABLE]; 3],
}

/// Every weight and quantisation parameter of an int8 crop pose network, borrowed from the blob.
#[derive(Clone, Copy, Debug)]
pub struct Int8CropWeights<'a> {
    /// The visible convolutional stem.
    pub stem: QStem<'a>,
    /// Present exactly for [`ModalitySet::Fusion`].
    pub fusion: Option<QFusion<'a>>,
    /// `[DIM]` the CLS token in residual units.
    pub cls: &'a [i16; DIM],
    /// `[tokens, DIM]` positional plus modality embedding of every slot, residual units.
    pub embed: &'a [[i16; DIM]],
    /// The encoder.
    pub layers: [QLayer<'a>; LAYERS],
    /// Final norm of the CLS state.
    pub norm: QNorm<'a>,
    /// Keypoint head.
    pub keypoints: QHead<'a, KEYPOINT_OUT>,
    /// Tie-break head.
    pub tie_break: QHead<'a, TIE_BREAK_OUT>,
    /// Depth head, optional: present when the blob holds `head.depth.*`.
    pub depth: Option<QHead<'a, DEPTH_OUT>>,
    /// `[EXP2_TABLE]` `round(2^15 · 2^(-f/64))`, each in `[1, 2^15]`.
    pub exp2: &'a [i32; EXP2_TABLE],
}

fn bad(name: TensorName) -> Error {
    Error::BadQuantisation { name }
}

fn shift_ok(s: i32) -> bool {
    (1..=62).contains(&s)
}

fn multiplier_ok(m: i32) -> bool {
    m >= 0
}

impl<'a> Picker<'_, 'a> {
    fn q_array<T: bytemuck::Pod, const N: usize>(&mut self, name: TensorName, dtype: DType) -> Result<&'a [T; N], Error> {
        let s = self.typed::<T>(name.clone(), &[N], dtype)?;
        s.try_into().map_err(|_| Error::ShapeMismatch { name })
    }

    fn q_linear<const I: usize, const O: usize>(&mut self, base: TensorName) -> Result<QLinear<'a, I, O>, Error> {
        let mut w = base.clone();
        let mut rq = base;
        let _ = w.push_str(".wt");
        let _ = rq.push_str(".rq");
        let ws = self.typed::<i8>(w.clone(), &[O, I], DType::I8)?;
        let ws: &[[i8; I]] = bytemuck::try_cast_slice(ws).map_err(|_| Error::ShapeMismatch { name: w.clone() })?;
        let ws: &[[i8; I]; O] = ws.try_into().map_err(|_| Error::ShapeMismatch { name: w })?;
        let r = self.typed::<i32>(rq.clone(), &[3, O], DType::I32)?;
        let r: &[[i32; O]] = bytemuck::try_cast_slice(r).map_err(|_| Error::ShapeMismatch { name: rq.clone() })?;
        let r: &[[i32; O]; 3] = r.try_into().map_err(|_| Error::ShapeMismatch { name: rq.clone() })?;
        let [bias, m, s] = r;
        let ok = bias.iter().all(|b| (-MAX_BIAS..=MAX_BIAS).contains(b))
            && m.iter().all(|&m| multiplier_ok(m))
            && s.iter().all(|&s| shift_ok(s));
        if !ok {
            return Err(bad(rq));
        }
        Ok(QLinear { w: ws, rq: r })
    }

    fn q_norm(&mut self, n: TensorName) -> Result<QNorm<'a>, Error> {
        let p: &[i32; NORM_PARAMS] = self.q_array(n.clone(), DType::I32)?;
        let (e, q) = (p[2 * DIM], p[2 * DIM + 1]);
        if e < 1 || !shift_ok(q) {
            return Err(bad(n));
        }
        Ok(QNorm { p })
    }

    fn q_gelu(&mut self, n: TensorName) -> Result<&'a [i8; GELU_TABLE], Error> {
        self.q_array(n, DType::I8)
    }

    fn q_head<const K: usize>(&mut self, which: &str) -> Result<QHead<'a, K>, Error> {
        let mut g = name("head", None, which);
        let _ = g.push_str(".gelu");
        Ok(QHead {
            fc1: self.q_linear(name("head", None, &fc_name(which, 1)))?,
            gelu: self.q_gelu(g)?,
            fc2: self.q_linear(name("head", None, &fc_name(which, 2)))?,
        })
    }

    fn q_layer(&mut self, l: usize) -> Result<QLayer<'a>, Error> {
        let at = Some(l);
        let attn_name = name("layers", at, "attn.rq");
        let attn: &[i32; 4] = self.q_array(attn_name.clone(), DType::I32)?;
        if !(multiplier_ok(attn[0]) && shift_ok(attn[1]) && multiplier_ok(attn[2]) && shift_ok(attn[3])) {
            return Err(bad(attn_name));
        }
        Ok(QLayer {
            ln1: self.q_norm(name("layers", at, "ln1"))?,
            q: self.q_linear(name("layers", at, "attn.q"))?,
            k: self.q_linear(name("layers", at, "attn.k"))?,
            v: self.q_linear(name("layers", at, "attn.v"))?,
            out: self.q_linear(name("layers", at, "attn.out"))?,
            attn,
            ln2: self.q_norm(name("layers", at, "ln2"))?,
            fc1: self.q_linear(name("layers", at, "mlp.fc1"))?,
            gelu: self.q_gelu(name("layers", at, "mlp.gelu"))?,
            fc2: self.q_linear(name("layers", at, "mlp.fc2"))?,
        })
    }
}

impl<'a> Picker<'_, 'a> {
    fn q_fusion(&mut self, modalities: ModalitySet) -> Result<Option<QFusion<'a>>, Error> {
        if !modalities.fused() {
            return Ok(None);
        }
        Ok(Some(QFusion {
            thermal: self.q_linear(name("thermal.proj", None, ""))?,
            range: QRange {
                phase: self.q_array(name("fourier.phase", None, ""), DType::I32)?,
                sin: self.q_array(name("fourier.sin", None, ""), DType::I8)?,
                fc1: self.q_linear(name("range.fc1", None, ""))?,
                gelu: self.q_gelu(name("range.gelu", None, ""))?,
                fc2: self.q_linear(name("range.fc2", None, ""))?,
                null: self.q_array(name("range.null", None, ""), DType::I16)?,
            },
        }))
    }

    /// `cls`, `embed`, the layers and the final norm.
    #[allow(clippy::type_complexity)]
    fn q_encoder(&mut self, modalities: ModalitySet) -> Result<(&'a [i16; DIM], &'a [[i16; DIM]], [QLayer<'a>; LAYERS], QNorm<'a>), Error> {
        let cls = self.q_array(name("cls", None, ""), DType::I16)?;
        let embed_name = name("embed", None, "");
        let embed = self.typed::<i16>(embed_name.clone(), &[modalities.tokens(), DIM], DType::I16)?;
        let embed: &[[i16; DIM]] = bytemuck::try_cast_slice(embed).map_err(|_| Error::ShapeMismatch { name: embed_name })?;
        let mut layers = heapless::Vec::<QLayer<'a>, LAYERS>::new();
        for l in 0..LAYERS {
            layers.push(self.q_layer(l)?).map_err(|_| Error::ConfigMismatch)?;
        }
        let layers = layers.into_array().map_err(|_| Error::ConfigMismatch)?;
        Ok((cls, embed, layers, self.q_norm(name("norm", None, ""))?))
    }

    fn q_exp2(&mut self) -> Result<&'a [i32; EXP2_TABLE], Error> {
        let exp2_name = name("softmax.exp2", None, "");
        let exp2: &[i32; EXP2_TABLE] = self.q_array(exp2_name.clone(), DType::I32)?;
        if !exp2.iter().all(|v| (1..=1 << 15).contains(v)) {
            return Err(bad(exp2_name));
        }
        Ok(exp2)
    }

    fn q_conv<const K: usize, const O: usize>(&mut self, i: usize, pad: Option<i8>) -> Result<QConv<'a, K, O>, Error> {
        let layer = ["0", "1", "2", "3"].get(i).copied().unwrap_or("");
        let lin = self.q_linear(name("visible.stem", None, layer))?;
        let pad = match pad {
            Some(p) => p,
            None => {
                let [p]: [i8; 1] = *self.q_array(name("visible.stem", Some(i), "pad"), DType::I8)?;
                p
            }
        };
        Ok(QConv { lin, pad })
    }
}

impl<'a> Int8Weights<'a> {
    /// Bind every tensor of a structurally valid int8 blob to the compiled configuration
    /// and check every quantisation parameter's range.
    pub fn bind(blob: &Blob<'a>) -> Result<Self, Error> {
        let mut p = Picker::new(blob, Precision::Int8, Stage::FullFrame)?;
        let modalities = blob.info().modalities;
        let visible = p.q_linear(name("visible.proj", None, ""))?;
        let fusion = p.q_fusion(modalities)?;
        let (cls, embed, layers, norm) = p.q_encoder(modalities)?;
        let translation = p.q_head("translation")?;
        let rotation = p.q_head("rotation")?;
        let pointing = p.q_head("pointing")?;
        let exp2 = p.q_exp2()?;
        p.finish()?;
        Ok(Int8Weights { visible, fusion, cls, embed, layers, norm, translation, rotation, pointing, exp2 })
    }
}

impl<'a> Int8CropWeights<'a> {
    /// Bind every tensor of a structurally valid int8 crop pose network blob to the compiled
    /// configuration and check every quantisation parameter's range.
    pub fn bind(blob: &Blob<'a>) -> Result<Self, Error> {
        let mut p = Picker::new(blob, Precision::Int8, Stage::Crop)?;
        let modalities = blob.info().modalities;
        let c1 = p.q_conv(0, None)?;
        let g1 = p.q_gelu(name("visible.stem", Some(0), "gelu"))?;
        // A hidden layer's padding is the code its GELU table gives the input 0: GELU(0) = 0.
        let zero = |g: &[i8; GELU_TABLE]| g.get(GELU_TABLE / 2).copied().unwrap_or(0);
        let c2 = p.q_conv(1, Some(zero(g1)))?;
        let g2 = p.q_gelu(name("visible.stem", Some(1), "gelu"))?;
        let c3 = p.q_conv(2, Some(zero(g2)))?;
        let g3 = p.q_gelu(name("visible.stem", Some(2), "gelu"))?;
        let c4 = p.q_conv(3, Some(zero(g3)))?;
        let stem = QStem { c1, c2, c3, c4, gelu: [g1, g2, g3] };
        let fusion = p.q_fusion(modalities)?;
        let (cls, embed, layers, norm) = p.q_encoder(modalities)?;
        let keypoints = p.q_head("keypoints")?;
        let tie_break = p.q_head("tie_break")?;
        let depth = if p.has_prefix(DEPTH_HEAD_PREFIX) { Some(p.q_head("depth")?) } else { None };
        let exp2 = p.q_exp2()?;
        p.finish()?;
        Ok(Int8CropWeights { stem, fusion, cls, embed, layers, norm, keypoints, tie_break, depth, exp2 })
    }
}
