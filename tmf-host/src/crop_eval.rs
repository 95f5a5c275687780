//! `tmf crop-eval`: the crop pose network, run by the flight crate ([`tmf_nostd::CropModel`]), on
//! crop windows with known poses (the crop pilot's data: `tmf-sim`'s `crop_pilot` example writes
//! `shard-K.safetensors` with the windows in `crop-K.safetensors`), scored as the pilot scores
//! itself: φ plain (after the tie-break), φ modulo the body's z-symmetries, the tie-break accuracy,
//! and the translation error.

use crate::aligned::AlignedBytes;
use crate::eval::{median, rotation_error_modulo_symmetry};
use crate::quantise::read_frames_file;
use anyhow::{anyhow, bail, Context};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use safetensors::SafeTensors;
use serde::Serialize;
use std::path::Path;
use tmf_nostd::pnp::{PinholeCamera, BODY_Z_SYMMETRY};
use tmf_nostd::views::{CropImages, Views};
use tmf_nostd::{CropModel, CropRunState};

/// The scores of one run.
#[derive(Clone, Debug, Serialize)]
pub struct CropEvalReport {
    /// Frames scored.
    pub frames: usize,
    /// Views of each crop the network ran on (1, 2 or 4).
    pub views: usize,
    /// φ after the tie-break, mean and median (degrees).
    pub phi_mean_deg: f64,
    /// See `phi_mean_deg`.
    pub phi_median_deg: f64,
    /// Share of frames with φ < 10°.
    pub phi_lt10: f64,
    /// φ modulo the z-symmetries, mean and median (degrees).
    pub sym_mean_deg: f64,
    /// See `sym_mean_deg`.
    pub sym_median_deg: f64,
    /// Share of frames with φ modulo the symmetries < 10°.
    pub sym_lt10: f64,
    /// Share of frames whose tie-break named the symmetry nearest the truth.
    pub tie_break_accuracy: f64,
    /// Translation error, mean and median (m).
    pub t_err_mean_m: f64,
    /// See `t_err_mean_m`.
    pub t_err_median_m: f64,
    /// Median translation error of the frames whose range the network used (the depth is the LRF's) (m).
    pub t_err_median_range_m: f64,
    /// Median translation error of the frames without a usable range (the depth is the PnP's) (m).
    pub t_err_median_null_m: f64,
    /// Share of frames whose range the network used.
    pub range_used: f64,
    /// Share of frames whose pose solve was valid.
    pub valid: f64,
}

fn f32s(st: &SafeTensors<'_>, name: &str, path: &Path) -> anyhow::Result<Vec<f32>> {
    let t = st.tensor(name).with_context(|| format!("{} lacks tensor `{name}`", path.display()))?;
    Ok(t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

/// The flight crate's pinhole camera for a window of the sensor frame as the simulator rendered it
/// (`tmf_sim::CropWindow::camera`: centre and side in sensor pixels, `IMAGE × IMAGE` samples).
pub fn window_camera(u: f32, v: f32, side: f32) -> PinholeCamera {
    let w = tmf_sim::CropWindow { u: f64::from(u), v: f64::from(v), side: f64::from(side) };
    let c = w.camera(&tmf_sim::Camera::default());
    PinholeCamera { focal_px: c.f as f32, cx_px: c.cx as f32, cy_px: c.cy as f32 }
}

/// Score `blob` on the crop shards in `dir` (at most `limit` frames; 0: all), the network run on
/// `views` of each crop.
pub fn crop_eval(blob: &AlignedBytes, dir: &Path, limit: usize, views: Views) -> anyhow::Result<CropEvalReport> {
    let model = CropModel::new_checked(blob.as_bytes()).map_err(|e| anyhow!("not a crop pose network blob: {e}"))?;
    let mut shards: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("shard-") && n.ends_with(".safetensors")))
        .collect();
    shards.sort();
    if shards.is_empty() {
        bail!("{} holds no shard-*.safetensors", dir.display());
    }
    let mut state = Box::new(CropRunState::new());
    let sym: Vec<UnitQuaternion<f64>> = BODY_Z_SYMMETRY.iter().map(|q| UnitQuaternion::new_normalize(Quaternion::new(q[0], q[1], q[2], q[3]).cast())).collect();
    let (mut phi, mut phi_sym, mut t_err) = (Vec::new(), Vec::new(), Vec::new());
    let (mut t_err_range, mut t_err_null) = (Vec::new(), Vec::new());
    let (mut tie_ok, mut valid) = (0usize, 0usize);
    let pb = indicatif::ProgressBar::new(0);
    for shard in &shards {
        if limit > 0 && phi.len() >= limit {
            break;
        }
        let windows_path = shard.with_file_name(shard.file_name().and_then(|n| n.to_str()).unwrap_or("").replace("shard-", "crop-"));
        let frames = read_frames_file(shard)?;
        let bytes = std::fs::read(shard)?;
        let st = SafeTensors::deserialize(&bytes)?;
        let (q, t) = (f32s(&st, "q", shard)?, f32s(&st, "t", shard)?);
        let wbytes = std::fs::read(&windows_path).with_context(|| format!("cannot read {}", windows_path.display()))?;
        let wst = SafeTensors::deserialize(&wbytes)?;
        let win = f32s(&wst, "crop", &windows_path)?;
        if q.len() != 4 * frames.len() || t.len() != 3 * frames.len() || win.len() != 3 * frames.len() {
            bail!("{}: q, t or crop windows do not match its {} frames", shard.display(), frames.len());
        }
        pb.inc_length(frames.len() as u64);
        for (i, f) in frames.iter().enumerate() {
            if limit > 0 && phi.len() >= limit {
                break;
            }
            let cam = window_camera(win[3 * i], win[3 * i + 1], win[3 * i + 2]);
            let (mut visible, mut thermal) = (f.visible.clone(), f.thermal.clone());
            let est = model.infer_views(&mut state, CropImages { visible: &mut visible, thermal: &mut thermal }, f.range_m, &cam, views);
            let q_true = UnitQuaternion::new_normalize(Quaternion::new(q[4 * i], q[4 * i + 1], q[4 * i + 2], q[4 * i + 3]).cast::<f64>());
            let t_true = Vector3::new(t[3 * i], t[3 * i + 1], t[3 * i + 2]).cast::<f64>();
            let q_hat: UnitQuaternion<f64> = est.rotation.cast();
            phi.push(q_hat.angle_to(&q_true).to_degrees());
            phi_sym.push(rotation_error_modulo_symmetry(&q_hat, &q_true).to_degrees());
            let te = (est.translation_m.cast::<f64>() - t_true).norm();
            t_err.push(te);
            if est.flags.range_used {
                t_err_range.push(te);
            } else {
                t_err_null.push(te);
            }
            valid += usize::from(est.flags.rotation_valid);
            // The tie-break is right when the symmetry it undid is the one nearest the truth.
            let chosen = sym.get(usize::from(est.symmetry)).copied().unwrap_or_default();
            let solved = q_hat * chosen;
            let nearest = sym.iter().enumerate().map(|(k, s)| (k, solved.angle_to(&(q_true * s)))).min_by(|a, b| a.1.total_cmp(&b.1)).map(|(k, _)| k);
            tie_ok += usize::from(nearest == Some(usize::from(est.symmetry)));
            pb.inc(1);
        }
    }
    pb.finish_and_clear();
    let n = phi.len();
    if n == 0 {
        bail!("no frames scored");
    }
    let nf = n as f64;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / nf;
    let share = |v: &[f64]| v.iter().filter(|&&x| x < 10.0).count() as f64 / nf;
    Ok(CropEvalReport {
        frames: n,
        views: views.count(),
        phi_mean_deg: mean(&phi),
        phi_lt10: share(&phi),
        phi_median_deg: median(std::mem::take(&mut phi)),
        sym_mean_deg: mean(&phi_sym),
        sym_lt10: share(&phi_sym),
        sym_median_deg: median(std::mem::take(&mut phi_sym)),
        tie_break_accuracy: tie_ok as f64 / nf,
        t_err_mean_m: mean(&t_err),
        t_err_median_m: median(std::mem::take(&mut t_err)),
        range_used: t_err_range.len() as f64 / nf,
        t_err_median_range_m: median(std::mem::take(&mut t_err_range)),
        t_err_median_null_m: median(std::mem::take(&mut t_err_null)),
        valid: valid as f64 / nf,
    })
}
