//! The bad-input matrix (docs/architecture.md, reliability): every combination of hostile range, visible and
//! thermal inputs gives finite outputs or outputs flagged invalid, never a panic, and a
//! range that is not a usable measurement is treated as a null return and flagged.

use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;
use tmf_nostd::{Frame, Model, RunState, PIXELS};

fn blob(set: &str) -> AlignedBytes {
    AlignedBytes::read(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("fixtures/blobs/{set}-random.f32.postcard"))).unwrap()
}


#[test]
fn bad_input_matrix() {
    let ranges: [(&str, Option<f32>, bool); 10] = [
        ("none", None, false),
        ("NaN", Some(f32::NAN), false),
        ("+Inf", Some(f32::INFINITY), false),
        ("-Inf", Some(f32::NEG_INFINITY), false),
        ("negative", Some(-5.0), false),
        ("zero", Some(0.0), false),
        ("-0", Some(-0.0), false),
        ("subnormal", Some(1e-40), true),
        ("huge", Some(1e30), true),
        ("nominal", Some(8.0), true),
    ];
    let checker: Vec<u8> = (0..PIXELS).map(|i| if (i / 128 + i % 128) % 2 == 0 { 255 } else { 0 }).collect();
    let visibles: [(&str, Vec<u8>); 3] = [("zero", vec![0; PIXELS]), ("255", vec![255; PIXELS]), ("checkerboard", checker)];
    let thermals: [(&str, Vec<u16>); 3] = [("zero", vec![0; PIXELS]), ("max", vec![u16::MAX; PIXELS]), ("14-bit max", vec![16383; PIXELS])];
    let mut state = Box::new(RunState::new());
    let mut runs = 0;
    for set in ["fusion", "visual"] {
        let b = blob(set);
        let model = Model::new_checked(b.as_bytes()).unwrap();
        for (rn, range, usable) in ranges {
            for (vn, v) in &visibles {
                for (tn, t) in &thermals {
                    let frame = Frame { visible: v.as_slice().try_into().unwrap(), thermal: t.as_slice().try_into().unwrap(), range_m: range };
                    let e = model.infer(&mut state, &frame);
                    let ctx = format!("{set}, range {rn}, visible {vn}, thermal {tn}: {e:?}");
                    assert!(e.finite_or_flagged(), "{ctx}");
                    if set == "fusion" {
                        assert_eq!(e.flags.range_used, usable, "{ctx}");
                        assert_eq!(e.flags.range_rejected, range.is_some() && !usable, "{ctx}");
                    } else {
                        assert!(!e.flags.range_used && !e.flags.range_rejected, "{ctx}");
                    }
                    runs += 1;
                }
            }
        }
    }
    assert_eq!(runs, 2 * 10 * 3 * 3);
}

#[test]
fn a_rejected_range_is_exactly_a_null_return() {
    let b = blob("fusion");
    let model = Model::new_checked(b.as_bytes()).unwrap();
    let (v, t) = (vec![40u8; PIXELS], vec![5000u16; PIXELS]);
    let frame = |r| Frame { visible: v.as_slice().try_into().unwrap(), thermal: t.as_slice().try_into().unwrap(), range_m: r };
    let mut state = Box::new(RunState::new());
    let null = model.infer(&mut state, &frame(None));
    for r in [f32::NAN, f32::INFINITY, -1.0, 0.0] {
        let e = model.infer(&mut state, &frame(Some(r)));
        assert_eq!(e.raw, null.raw, "range {r}");
    }
    // And a usable range does change the estimate.
    assert_ne!(model.infer(&mut state, &frame(Some(8.0))).raw, null.raw);
}
