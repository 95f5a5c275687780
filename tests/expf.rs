//! `tmf_nostd::kernels::expf` (the branch-free exponential of the softmax, in both its
//! truncation forms) against
//! `libm::expf`, and `tmf_nostd::kernels::gelu` (two passes) against GELU through
//! `libm::erff`, on all 2^32 bit patterns: the frozen f32 tier rests on them being the same
//! functions, bit for bit.

/// Inputs per call of `ours`: an MLP row, so GELU's both passes and its chunking are exercised.
const BLOCK: usize = 256;

/// Every `f32` bit pattern, `BLOCK` at a time, through `ours` (in place) and `theirs` (per
/// value) on every core; fails with the first mismatch and the count.
fn assert_same_on_every_f32(ours: fn(&mut [f32; BLOCK]), theirs: fn(f32) -> f32) {
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get()).min(8) as u64;
    let blocks = (1u64 << 32) / BLOCK as u64;
    let handles: Vec<_> = (0..threads)
        .map(|t| {
            std::thread::spawn(move || {
                let mut first_bad = None;
                let mut bad = 0u64;
                for block in (t..blocks).step_by(threads as usize) {
                    let input: [f32; BLOCK] = std::array::from_fn(|i| f32::from_bits((block * BLOCK as u64 + i as u64) as u32));
                    let mut out = input;
                    ours(&mut out);
                    for (&x, &o) in input.iter().zip(&out) {
                        let l = theirs(x);
                        if o.to_bits() != l.to_bits() {
                            bad += 1;
                            first_bad.get_or_insert((x, o, l));
                        }
                    }
                }
                (bad, first_bad)
            })
        })
        .collect();
    for h in handles {
        let (bad, first) = h.join().unwrap();
        assert_eq!(bad, 0, "first mismatch (x, ours, libm): {first:?}");
    }
}

#[test]
fn expf_is_bit_identical_to_libm_on_every_f32() {
    assert_same_on_every_f32(|xs| xs.iter_mut().for_each(|x| *x = tmf_nostd::kernels::expf(*x)), libm::expf);
}

/// Both truncations of the argument reduction: the cast (baseline x86-64, the M7) and the
/// vector-friendly constant form (AVX2 builds and the run-time AVX2 tier), whichever this
/// build's `expf` uses.
#[test]
fn both_expf_truncations_are_bit_identical_to_libm_on_every_f32() {
    assert_same_on_every_f32(|xs| xs.iter_mut().for_each(|x| *x = tmf_nostd::kernels::expf_with::<true>(*x)), libm::expf);
    assert_same_on_every_f32(|xs| xs.iter_mut().for_each(|x| *x = tmf_nostd::kernels::expf_with::<false>(*x)), libm::expf);
}

#[test]
fn gelu_is_bit_identical_to_gelu_through_libm_erff_on_every_f32() {
    assert_same_on_every_f32(|xs| tmf_nostd::kernels::gelu(xs), |x| x * 0.5 * (1.0 + libm::erff(x * core::f32::consts::FRAC_1_SQRT_2)));
}
