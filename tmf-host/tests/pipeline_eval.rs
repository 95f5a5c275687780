//! `tmf pipeline-eval` on a few sensor frames with the fixture networks: every case is scored on
//! every frame, the locator's own estimate beside the pipeline's, and a mismatched pair is refused.

use std::path::PathBuf;
use tmf_host::aligned::AlignedBytes;

fn blob(path: &str) -> AlignedBytes {
    AlignedBytes::read(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(path)).unwrap()
}

#[test]
fn every_case_and_frame_is_scored() {
    let (loc, pose) = (blob("weights/tmf-net-s.f32.postcard"), blob("fixtures/blobs/crop-fusion-random.f32.postcard"));
    let r = tmf_host::pipeline_eval::pipeline_eval(&loc, &pose, 5, 3, tmf_nostd::views::Views::One).unwrap();
    assert_eq!(r.iter().map(|c| c.case.as_str()).collect::<Vec<_>>(), ["A", "B", "C"]);
    for c in &r {
        assert_eq!((c.pipeline.frames, c.locator.frames), (3, 3), "case {}", c.case);
        assert!(c.pipeline.t_err_m.is_finite() && c.locator.t_err_m.is_finite(), "case {}", c.case);
        let p = &c.pipeline;
        assert!((0.0..=180.0).contains(&p.rot_err_median_deg) && c.rot_err_sym_median_deg <= p.rot_err_median_deg + 1e-9);
        assert!(p.rot_lt5 <= p.rot_lt10 && p.rot_lt10 <= 1.0, "case {}", c.case);
        let (centre, scale, sized) = (p.locator_center_err.unwrap(), p.locator_scale_err.unwrap(), p.range_sized.unwrap());
        assert!(centre >= 0.0 && scale >= 0.0 && (0.0..=1.0).contains(&sized), "case {}", c.case);
        assert!((0.0..=1.0).contains(&c.locator_centre_within_0_10));
        // The locator alone is a full-frame network: it places no crop.
        assert!(c.locator.locator_center_err.is_none());
    }
    let visual = blob("weights/visual-baseline.f32.postcard");
    assert!(tmf_host::pipeline_eval::pipeline_eval(&visual, &pose, 5, 1, tmf_nostd::views::Views::One).is_err());
}
