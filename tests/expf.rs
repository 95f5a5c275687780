//! `tmf_nostd::kernels::expf` (the branch-free exponential of the softmax) against
//! `libm::expf`, and `tmf_nostd::kernels::gelu` (two passes) against GELU through
//! `libm::erff`, on all 2^32 bit patterns: the frozen f32 tier rests on them being the same
//! functions, bit for bit.

#[test]
fn expf_is_bit_identical_to_libm_on_every_f32() {
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get()).min(8) as u64;
    let chunk = (1u64 << 32) / threads;
    let handles: Vec<_> = (0..threads)
        .map(|t| {
            std::thread::spawn(move || {
                let mut first_bad = None;
                let mut bad = 0u64;
                for b in t * chunk..(t + 1) * chunk {
                    let x = f32::from_bits(b as u32);
                    let (ours, theirs) = (tmf_nostd::kernels::expf(x), libm::expf(x));
                    if ours.to_bits() != theirs.to_bits() {
                        bad += 1;
                        first_bad.get_or_insert((x, ours, theirs));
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
fn gelu_is_bit_identical_to_gelu_through_libm_erff_on_every_f32() {
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get()).min(8) as u64;
    let chunk = (1u64 << 32) / threads;
    let handles: Vec<_> = (0..threads)
        .map(|t| {
            std::thread::spawn(move || {
                let mut first_bad = None;
                let mut bad = 0u64;
                // 256 inputs per call (an MLP row), so both passes and the chunking are exercised.
                let mut row = [0.0f32; 256];
                for base in (t * chunk..(t + 1) * chunk).step_by(256) {
                    for (i, v) in row.iter_mut().enumerate() {
                        *v = f32::from_bits((base + i as u64) as u32);
                    }
                    let input = row;
                    tmf_nostd::kernels::gelu(&mut row);
                    for (&x, &ours) in input.iter().zip(&row) {
                        let theirs = x * 0.5 * (1.0 + libm::erff(x * core::f32::consts::FRAC_1_SQRT_2));
                        if ours.to_bits() != theirs.to_bits() {
                            bad += 1;
                            first_bad.get_or_insert((x, ours, theirs));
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
