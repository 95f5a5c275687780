//! The mutable working memory of one int8 forward pass.

use crate::config::*;

/// All working memory of an int8 forward pass (caller-owned, like [`crate::RunState`]).
/// Its size is [`Int8RunState::BYTES`] — about a third of the f32 run state: the residual
/// stream is `i16`, keys and values `i8`.
///
/// ```
/// let state = tmf_nostd::Int8RunState::new();
/// assert_eq!(core::mem::size_of_val(&state), tmf_nostd::Int8RunState::BYTES);
/// assert!(tmf_nostd::Int8RunState::BYTES < 40 * 1024);
/// ```
#[derive(Clone)]
pub struct Int8RunState {
    /// `[tokens, DIM]` the residual stream (i16, one scale for the whole network).
    pub(crate) x: [[i16; DIM]; MAX_TOKENS],
    /// `[DIM, tokens]` int8 keys of the current layer, transposed (a head's scores against a
    /// tile of tokens read contiguous key rows; `cfg(tmf_avx512)` builds, AVX-512 VNNI: groups of four dimensions
    /// in the same bytes, `int8::avx512::store_key`).
    pub(crate) kt: [[i8; MAX_TOKENS]; DIM],
    /// `[tokens, DIM]` int8 values of the current layer (`cfg(tmf_avx512)` builds, AVX-512 VNNI: groups of four
    /// tokens in the same bytes, `int8::avx512::store_value`).
    pub(crate) v: [[i8; DIM]; MAX_TOKENS],
    /// `[HEADS, tokens]` one query's raw scores, then `2^(-u/64)` terms, then Q15 probabilities.
    pub(crate) scores: [[i32; MAX_TOKENS]; HEADS],
    /// `[MLP_HIDDEN]` i32 accumulators of one linear layer.
    pub(crate) acc: [i32; MLP_HIDDEN],
    /// `[PATCH_DIM]` one input patch (pixel − zero point).
    pub(crate) patch: [i16; PATCH_DIM],
    /// `[DIM]` a normalised token.
    pub(crate) h: [i8; DIM],
    /// `[DIM]` the key, then the value, of one token (before each is stored in `kt` / `v`).
    pub(crate) key: [i8; DIM],
    /// `[DIM]` the query of one token.
    pub(crate) q: [i8; DIM],
    /// `[DIM]` the attention context of one token.
    pub(crate) ctx: [i8; DIM],
    /// `[MLP_HIDDEN]` the MLP hidden activation of one token.
    pub(crate) hidden: [i8; MLP_HIDDEN],
    /// `[FOURIER_FEATURES]` the int8 Fourier features.
    pub(crate) gamma: [i8; FOURIER_FEATURES],
    /// `[RANGE_HIDDEN]` range-MLP hidden activation; also the heads' (same width).
    pub(crate) small: [i8; RANGE_HIDDEN],
    /// The Q16 head outputs of the last pass: translation, rotation, pointing.
    pub(crate) heads: [i32; HEAD_OUTPUTS],
}

/// Outputs of the three heads together.
pub const HEAD_OUTPUTS: usize = TRANSLATION_OUT + ROTATION_OUT + POINTING_OUT;

impl Int8RunState {
    /// Size in bytes.
    pub const BYTES: usize = core::mem::size_of::<Int8RunState>();

    /// A zeroed run state (`const`, so it can initialise a `static`).
    pub const fn new() -> Self {
        Int8RunState {
            x: [[0; DIM]; MAX_TOKENS],
            kt: [[0; MAX_TOKENS]; DIM],
            v: [[0; DIM]; MAX_TOKENS],
            scores: [[0; MAX_TOKENS]; HEADS],
            acc: [0; MLP_HIDDEN],
            patch: [0; PATCH_DIM],
            h: [0; DIM],
            key: [0; DIM],
            q: [0; DIM],
            ctx: [0; DIM],
            hidden: [0; MLP_HIDDEN],
            gamma: [0; FOURIER_FEATURES],
            small: [0; RANGE_HIDDEN],
            heads: [0; HEAD_OUTPUTS],
        }
    }

    /// The integer (Q16) head outputs of the last forward pass, in the order translation (3),
    /// rotation (4), pointing (4): what tier 3 compares bit for bit.
    pub fn head_q16(&self) -> [i32; HEAD_OUTPUTS] {
        self.heads
    }
}

impl Default for Int8RunState {
    fn default() -> Self {
        Self::new()
    }
}
