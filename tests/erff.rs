//! `tmf_nostd::kernels::erff` (the branch-free error function of GELU) against
//! `libm::erff` on all 2^32 bit patterns: the frozen f32 tier rests on them being the same
//! function, bit for bit.

#[test]
fn erff_is_bit_identical_to_libm_on_every_f32() {
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get()).min(8) as u64;
    let chunk = (1u64 << 32) / threads;
    let handles: Vec<_> = (0..threads)
        .map(|t| {
            std::thread::spawn(move || {
                let mut first_bad = None;
                let mut bad = 0u64;
                for b in t * chunk..(t + 1) * chunk {
                    let x = f32::from_bits(b as u32);
                    let (ours, theirs) = (tmf_nostd::kernels::erff(x), libm::erff(x));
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
