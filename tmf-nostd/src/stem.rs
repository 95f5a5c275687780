//! The streaming schedule of the crop pose network's convolutional stem, shared by both
//! precisions: four 3×3 stride-2 convolutions whose output rows are made as soon as the three
//! input rows they read exist, each layer's rows kept in a three-row ring (a whole 64×64×16
//! first-layer map would be 256 KiB in f32). A precision supplies the rows ([`StemRows`]); the
//! order of the calls is this file's, so both precisions fill and overwrite the rings alike.
//!
//! Below: `config`. Above: `crop_model` (f32), `int8::crop`.

use crate::config::{IMAGE, STEM_SIDES};

/// Sides of the stem's input and of its four layers' outputs.
pub(crate) const S0: usize = IMAGE;
pub(crate) const S1: usize = STEM_SIDES[0];
pub(crate) const S2: usize = STEM_SIDES[1];
pub(crate) const S3: usize = STEM_SIDES[2];
pub(crate) const S4: usize = STEM_SIDES[3];

/// One precision's stem, as the schedule calls it. Row `i` of a layer lives in ring slot `i % 3`.
pub(crate) trait StemRows {
    /// Write input row `r` (of [`S0`]) into the input ring.
    fn input(&mut self, r: usize);
    /// Make row `r` of hidden layer `layer` (0, 1, 2: the first three convolutions, each followed
    /// by GELU) from the ring of its input, which holds the rows [`taps`] names.
    fn hidden(&mut self, layer: usize, r: usize);
    /// Make token row `r` (of [`S4`]) from the third hidden layer's ring.
    fn output(&mut self, r: usize);
}

/// How many rows of the input and of each hidden layer exist so far.
#[derive(Default)]
struct Made {
    input: usize,
    l1: usize,
    l2: usize,
    l3: usize,
}

/// Run the whole stem: every token row, each after the rows it reads.
pub(crate) fn stream(s: &mut impl StemRows) {
    let mut made = Made::default();
    for r in 0..S4 {
        ensure_l3(s, &mut made, (2 * r + 2).min(S3));
        s.output(r);
    }
}

/// The three input rows a stride-2 output row `r` reads (`2r − 1 ..= 2r + 1`), from a ring holding
/// row `i` at `i % 3`; rows outside `0..height` are padding (`None`).
pub(crate) fn taps<T>(ring: &[T; 3], r: usize, height: usize) -> [Option<&T>; 3] {
    [(2 * r).checked_sub(1), Some(2 * r), Some(2 * r + 1)].map(|i| i.filter(|&i| i < height).and_then(|i| ring.get(i % 3)))
}

fn ensure_input(s: &mut impl StemRows, made: &mut Made, rows: usize) {
    while made.input < rows {
        s.input(made.input);
        made.input += 1;
    }
}

fn ensure_l1(s: &mut impl StemRows, made: &mut Made, rows: usize) {
    while made.l1 < rows {
        let r = made.l1;
        ensure_input(s, made, (2 * r + 2).min(S0));
        s.hidden(0, r);
        made.l1 += 1;
    }
}

fn ensure_l2(s: &mut impl StemRows, made: &mut Made, rows: usize) {
    while made.l2 < rows {
        let r = made.l2;
        ensure_l1(s, made, (2 * r + 2).min(S1));
        s.hidden(1, r);
        made.l2 += 1;
    }
}

fn ensure_l3(s: &mut impl StemRows, made: &mut Made, rows: usize) {
    while made.l3 < rows {
        let r = made.l3;
        ensure_l2(s, made, (2 * r + 2).min(S2));
        s.hidden(2, r);
        made.l3 += 1;
    }
}
