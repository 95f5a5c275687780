//! The mutable working memory of one forward pass (the weights are elsewhere, immutable).

use crate::config::*;
use crate::kernels::TOKEN_BLOCK;

/// All working memory of a forward pass, owned by the caller so that flight software
/// decides where it lives (a `static`, the stack, a particular RAM region).
/// Its size is [`RunState::BYTES`]; nothing else is allocated during inference.
///
/// ```
/// let state = tmf_nostd::RunState::new();
/// assert_eq!(core::mem::size_of_val(&state), tmf_nostd::RunState::BYTES);
/// ```
#[derive(Clone)]
pub struct RunState {
    /// `[tokens, DIM]` the residual stream.
    pub(crate) x: [[f32; DIM]; MAX_TOKENS],
    /// `[DIM, tokens]` keys of the current layer, transposed: row `d` holds feature `d` of
    /// every token, so one query's scores accumulate across tokens in SIMD lanes while each
    /// score is still summed over `d` in increasing order (the bits of a plain dot product).
    pub(crate) kt: [[f32; MAX_TOKENS]; DIM],
    /// `[tokens, DIM]` values of the current layer.
    pub(crate) v: [[f32; DIM]; MAX_TOKENS],
    /// `[TOKEN_BLOCK, tokens]` attention scores, then weights, of one block of queries and one head.
    pub(crate) scores: [[f32; MAX_TOKENS]; TOKEN_BLOCK],
    /// `[TOKEN_BLOCK, PATCH_DIM]` normalised image patches of one block of tokens.
    pub(crate) patch: [[f32; PATCH_DIM]; TOKEN_BLOCK],
    /// `[TOKEN_BLOCK, DIM]` normalised tokens of one block (row 0 also the final CLS state).
    pub(crate) h: [[f32; DIM]; TOKEN_BLOCK],
    /// `[TOKEN_BLOCK, DIM]` queries of one block.
    pub(crate) q: [[f32; DIM]; TOKEN_BLOCK],
    /// `[TOKEN_BLOCK, DIM]` attention contexts of one block (heads side by side).
    pub(crate) ctx: [[f32; DIM]; TOKEN_BLOCK],
    /// `[TOKEN_BLOCK, DIM]` keys on their way into `kt`, then output projections before they join
    /// the residual stream.
    pub(crate) proj: [[f32; DIM]; TOKEN_BLOCK],
    /// `[TOKEN_BLOCK, MLP_HIDDEN]` MLP hidden activations of one block.
    pub(crate) hidden: [[f32; MLP_HIDDEN]; TOKEN_BLOCK],
    /// `[FOURIER_FEATURES]` the Fourier features `γ(r)`.
    pub(crate) gamma: [f32; FOURIER_FEATURES],
    /// `[RANGE_HIDDEN]` the range MLP's hidden activation; also the output heads' (same width).
    pub(crate) small: [f32; RANGE_HIDDEN],
}

const _: () = assert!(RANGE_HIDDEN == HEAD_HIDDEN, "`small` serves both");

impl RunState {
    /// Size in bytes.
    pub const BYTES: usize = core::mem::size_of::<RunState>();

    /// A zeroed run state (`const`, so it can initialise a `static`).
    pub const fn new() -> Self {
        RunState {
            x: [[0.0; DIM]; MAX_TOKENS],
            kt: [[0.0; MAX_TOKENS]; DIM],
            v: [[0.0; DIM]; MAX_TOKENS],
            scores: [[0.0; MAX_TOKENS]; TOKEN_BLOCK],
            patch: [[0.0; PATCH_DIM]; TOKEN_BLOCK],
            h: [[0.0; DIM]; TOKEN_BLOCK],
            q: [[0.0; DIM]; TOKEN_BLOCK],
            ctx: [[0.0; DIM]; TOKEN_BLOCK],
            proj: [[0.0; DIM]; TOKEN_BLOCK],
            hidden: [[0.0; MLP_HIDDEN]; TOKEN_BLOCK],
            gamma: [0.0; FOURIER_FEATURES],
            small: [0.0; RANGE_HIDDEN],
        }
    }
}

impl Default for RunState {
    fn default() -> Self {
        Self::new()
    }
}

/// The crop pose network's visible-stem working memory: three-row rings of each stem layer's
/// input, so that the stem streams row by row (a whole 64×64×16 first-layer map would be 256 KiB).
#[derive(Clone)]
pub(crate) struct StemState {
    /// `[3, IMAGE, 1]` normalised image rows.
    pub(crate) input: [[[f32; 1]; IMAGE]; 3],
    /// `[3, 64, STEM_C1]` rows of the first convolution's output.
    pub(crate) l1: [[[f32; STEM_C1]; STEM_SIDES[0]]; 3],
    /// `[3, 32, STEM_C2]` rows of the second's.
    pub(crate) l2: [[[f32; STEM_C2]; STEM_SIDES[1]]; 3],
    /// `[3, 16, STEM_C3]` rows of the third's.
    pub(crate) l3: [[[f32; STEM_C3]; STEM_SIDES[2]]; 3],
}

/// All working memory of one crop pose network pass ([`crate::CropModel`]): the encoder's
/// [`RunState`] and the stem's rows. Its size is [`CropRunState::BYTES`].
///
/// ```
/// let state = tmf_nostd::CropRunState::new();
/// assert_eq!(core::mem::size_of_val(&state), tmf_nostd::CropRunState::BYTES);
/// assert!(tmf_nostd::CropRunState::BYTES < tmf_nostd::RunState::BYTES + 40 * 1024);
/// ```
#[derive(Clone)]
pub struct CropRunState {
    pub(crate) enc: RunState,
    pub(crate) stem: StemState,
}

impl CropRunState {
    /// Size in bytes.
    pub const BYTES: usize = core::mem::size_of::<CropRunState>();

    /// A zeroed run state (`const`, so it can initialise a `static`).
    pub const fn new() -> Self {
        CropRunState {
            enc: RunState::new(),
            stem: StemState {
                input: [[[0.0; 1]; IMAGE]; 3],
                l1: [[[0.0; STEM_C1]; STEM_SIDES[0]]; 3],
                l2: [[[0.0; STEM_C2]; STEM_SIDES[1]]; 3],
                l3: [[[0.0; STEM_C3]; STEM_SIDES[2]]; 3],
            },
        }
    }
}

impl Default for CropRunState {
    fn default() -> Self {
        Self::new()
    }
}
