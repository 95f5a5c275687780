//! `tmf crop-shards`: the crops are the flight crate's crop of the simulator's sensor frame at
//! `crop_pilot`'s window (rounded to the crate's integer window), written in `crop_pilot`'s layout
//! with the frame's labels, and they show the scene `crop_pilot` renders in that window.

use std::path::Path;
use tmf_host::crop_shards::{crop_frame, window_row, write};
use tmf_nostd::crop::{crop, CropWindow};
use tmf_sim::{CaseSel, Config, CropJitter, Simulator};

const JITTER: CropJitter = CropJitter { extent_m: 1.8, centre_frac: 0.2, scale_frac: 0.2 };

fn tensor(path: &Path, name: &str) -> Vec<u8> {
    let bytes = std::fs::read(path).unwrap();
    safetensors::SafeTensors::deserialize(&bytes).unwrap().tensor(name).unwrap().data().to_vec()
}

#[test]
fn crops_are_the_crates_crop_at_crop_pilots_window() {
    let sim = Simulator::new(Config::new(CaseSel::Mixed));
    let dir = std::env::temp_dir().join(format!("tmf-crop-shards-{}", std::process::id()));
    let n = 6;
    write(&sim, 77, n, 4, &JITTER, &dir, &indicatif::ProgressBar::hidden()).unwrap();
    // Two shards of 4 and 2, each with its window file.
    let vis: Vec<u8> = [0, 1].iter().flat_map(|k| tensor(&dir.join(format!("shard-{k:05}.safetensors")), "visible")).collect();
    let rows: Vec<f32> = [0, 1]
        .iter()
        .flat_map(|k| tensor(&dir.join(format!("crop-{k:05}.safetensors")), "crop"))
        .collect::<Vec<u8>>()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect();
    assert_eq!(vis.len(), n as usize * tmf_nostd::PIXELS);
    let q: Vec<u8> = tensor(&dir.join("shard-00000.safetensors"), "q");
    for i in 0..n {
        let s = sim.sensor_frame(77, i);
        // crop_pilot's window for this frame, without rendering.
        let (rendered, w) = sim.frame_in(77, i, Some(&JITTER));
        let w = w.unwrap();
        assert_eq!(sim.jittered_window(77, i, &JITTER), w);
        let window = CropWindow::from_centre(w.u as f32, w.v as f32, w.side as f32);
        let row = &rows[3 * i as usize..3 * i as usize + 3];
        assert_eq!(row, window_row(&window), "frame {i}: the window row is the integer window's");
        assert!((row[0] as f64 - w.u).abs() <= 1.0 && (row[1] as f64 - w.v).abs() <= 1.0 && (row[2] as f64 - w.side).abs() <= 0.5, "frame {i}: {row:?} vs {w:?}");
        // The bytes are the crate's crop of the sensor frame at that window.
        let mut want = Box::new([0u8; tmf_nostd::PIXELS]);
        crop(s.visible.as_slice().try_into().unwrap(), &window, &mut want);
        let got = &vis[i as usize * tmf_nostd::PIXELS..(i as usize + 1) * tmf_nostd::PIXELS];
        assert_eq!(got, &want[..], "frame {i}: crop bytes");
        let (f, _) = crop_frame(&sim, 77, i, &JITTER).unwrap();
        assert_eq!(f.visible, got, "frame {i}: crop_frame and the shard agree");
        // The scene crop_pilot renders in the window: closer to this crop than another frame's rendering is.
        let dist = |a: &[u8], b: &[u8]| a.iter().zip(b).map(|(&x, &y)| (x as f64 - y as f64).abs()).sum::<f64>();
        let (other, _) = sim.frame_in(77, (i + 1) % n, Some(&JITTER));
        assert!(dist(got, &rendered.visible) < dist(got, &other.visible), "frame {i}: the crop does not show the window's scene");
    }
    // The labels are the frame's (the first shard's attitudes).
    let q0: Vec<f32> = q[..16].chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
    let l = sim.sensor_frame(77, 0).labels;
    assert_eq!(q0, l.q.to_vec());
    // Deterministic.
    let again = std::env::temp_dir().join(format!("tmf-crop-shards-again-{}", std::process::id()));
    write(&sim, 77, n, 4, &JITTER, &again, &indicatif::ProgressBar::hidden()).unwrap();
    assert_eq!(std::fs::read(dir.join("shard-00001.safetensors")).unwrap(), std::fs::read(again.join("shard-00001.safetensors")).unwrap());
    let _ = (std::fs::remove_dir_all(dir), std::fs::remove_dir_all(again));
}

#[test]
fn zero_frames_is_a_named_error() {
    let sim = Simulator::new(Config::new(CaseSel::A));
    let err = write(&sim, 1, 0, 10, &JITTER, &std::env::temp_dir().join("tmf-crop-shards-none"), &indicatif::ProgressBar::hidden()).err().unwrap();
    assert!(err.to_string().contains("--frames"), "{err}");
}
