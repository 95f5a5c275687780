//! The modality-contention guard (`tmf_nostd::guard`): what it passes through unchanged,
//! what it drops, and that a dropped range gives exactly the image-only estimate.

use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_nostd::guard::RangeGuard;
use tmf_nostd::{Error, Estimate, Frame, Int8Model, Int8RunState, Model, RunState, PIXELS};

fn blob(set: &str, precision: &str) -> AlignedBytes {
    AlignedBytes::read(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("fixtures/blobs/{set}-random.{precision}.postcard"))).unwrap()
}

/// Both precisions behind one signature: (plain, guarded).
type Runner = Box<dyn Fn(&Frame<'_>, &RangeGuard) -> (Estimate, Estimate)>;

fn runners(set: &str, precision: &str) -> Runner {
    let b: &'static AlignedBytes = Box::leak(Box::new(blob(set, precision)));
    if precision == "f32" {
        let m = Model::new_checked(b.as_bytes()).unwrap();
        Box::new(move |f, g| {
            let mut s = Box::new(RunState::new());
            (m.infer(&mut s, f), m.infer_guarded(&mut s, f, g))
        })
    } else {
        let m = Int8Model::new_checked(b.as_bytes()).unwrap();
        Box::new(move |f, g| {
            let mut s = Box::new(Int8RunState::new());
            (m.infer(&mut s, f), m.infer_guarded(&mut s, f, g))
        })
    }
}

#[test]
fn guard_drops_a_contradicting_range_and_passes_a_consistent_one() {
    let (v, t) = (vec![90u8; PIXELS], vec![6000u16; PIXELS]);
    let frame = |r| Frame { visible: v.as_slice().try_into().unwrap(), thermal: t.as_slice().try_into().unwrap(), range_m: r };
    for precision in ["f32", "int8"] {
        let run = runners("fusion", precision);
        let (image_only, _) = run(&frame(None), &RangeGuard::DEFAULT);
        let rho = image_only.translation_m.norm();
        // Consistent: the range equals the image-only range; the guard is one ordinary pass with it.
        let (plain, guarded) = run(&frame(Some(rho)), &RangeGuard::new_checked(0.0, 0.0).unwrap());
        assert_eq!(guarded, plain, "{precision}: an admitted range changes nothing");
        assert!(guarded.flags.range_used && !guarded.flags.range_contended);
        // Contradicting: far shorter than the images say.
        let tight = RangeGuard::new_checked(0.1, 0.0).unwrap();
        let (plain, guarded) = run(&frame(Some(rho * 0.3 + 0.01)), &tight);
        assert!(plain.flags.range_used && !plain.flags.range_contended, "{precision}: plain inference never guards");
        assert!(guarded.flags.range_contended && !guarded.flags.range_used && !guarded.flags.range_rejected, "{precision}: {guarded:?}");
        assert_eq!(guarded.raw, image_only.raw, "{precision}: a dropped range gives exactly the image-only estimate");
        assert_ne!(plain.raw, image_only.raw, "{precision}: the outlier did move the unguarded estimate");
    }
}

#[test]
fn guard_is_a_plain_pass_without_a_usable_range_or_without_fusion() {
    let (v, t) = (vec![200u8; PIXELS], vec![9000u16; PIXELS]);
    let tight = RangeGuard::new_checked(0.0, 0.0).unwrap();
    for precision in ["f32", "int8"] {
        for set in ["fusion", "visual"] {
            let run = runners(set, precision);
            for r in [None, Some(f32::NAN), Some(-3.0), Some(0.0), Some(f32::INFINITY)] {
                let f = Frame { visible: v.as_slice().try_into().unwrap(), thermal: t.as_slice().try_into().unwrap(), range_m: r };
                let (plain, guarded) = run(&f, &tight);
                assert_eq!(guarded, plain, "{set} {precision} range {r:?}");
                assert!(!guarded.flags.range_contended);
            }
            if set == "visual" {
                let f = Frame { visible: v.as_slice().try_into().unwrap(), thermal: t.as_slice().try_into().unwrap(), range_m: Some(1.0) };
                let (plain, guarded) = run(&f, &tight);
                assert_eq!(guarded, plain, "the baseline ignores the range, so there is nothing to guard");
            }
        }
    }
}

#[test]
fn guard_tolerances_are_checked() {
    for (a, b) in [(f32::NAN, 0.1), (1.0, f32::INFINITY), (-0.1, 0.1), (1.0, -0.01)] {
        assert_eq!(RangeGuard::new_checked(a, b), Err(Error::GuardToleranceOutOfRange), "{a} {b}");
    }
    let g = RangeGuard::new_checked(0.5, 0.1).unwrap();
    assert!(g.admits(10.0, 8.5) && !g.admits(10.0, 8.49));
    assert!(g.admits(10.0, 11.51) && g.admits(10.0, 1e6), "long returns are never contended");
    assert!(!g.admits(f32::NAN, 10.0) && !g.admits(10.0, f32::NAN));
}
