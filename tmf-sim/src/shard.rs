//! Dataset layout: safetensors shards and the JSON manifest.
//!
//! A dataset of `N` frames is cut into `K = ceil(N / F)` shard files of `F` frames (the last may be shorter);
//! file `k` holds global frames `[k F, min((k+1) F, N))`. A job `--shard i/n` writes the contiguous run of files
//! `[floor(i K / n), floor((i+1) K / n))`, so the union of the files of jobs `0/n … (n−1)/n` is exactly the file set
//! of the unsharded run, byte for byte (each frame depends only on `(seed, global index)`).

use crate::frame::{Config, Frame, Simulator};
use crate::sequence::{SequenceConfig, TimeLabels};
use crate::GENERATOR_VERSION;
use anyhow::Context;
use rayon::prelude::*;
use safetensors::tensor::{Dtype, TensorView};
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::path::Path;

/// What the `visible` and `thermal` tensors of a dataset hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ImageKind {
    /// 512×512 sensor frames, as the cameras deliver them (the pipeline's input;
    /// [`Simulator::sensor_frame`]).
    Sensor,
    /// The sensor frames binned 4×4 to 128×128 by the flight crate's integer binning
    /// (`tmf_nostd::crop::bin4`): exactly what the pipeline's locator reads.
    Binned,
    /// 128×128 frames rendered at that resolution ([`Simulator::frame`]): what the full-frame
    /// networks were trained on and what the int8 calibration shards hold.
    Render,
}

impl ImageKind {
    /// Image side in pixels.
    pub fn side(self) -> usize {
        match self {
            ImageKind::Sensor => tmf_nostd::crop::SENSOR,
            ImageKind::Binned | ImageKind::Render => crate::camera::IMG,
        }
    }

    /// Frame `index` of dataset `seed` in this form.
    pub fn frame(self, sim: &Simulator, seed: u64, index: u64) -> Frame {
        match self {
            ImageKind::Render => sim.frame(seed, index),
            ImageKind::Sensor => sim.sensor_frame(seed, index),
            ImageKind::Binned => bin(sim.sensor_frame(seed, index)),
        }
    }
}

/// The time-domain tensors of a sequence dataset, after [`TENSORS`]: time since the sequence's
/// start, sequence index and step, the true angular rate (target relative to the camera, camera
/// frame) and the centroid's velocity in the camera frame.
pub const SEQUENCE_TENSORS: [(&str, &str, &[usize]); 5] = [
    ("time_s", "F32", &[]),
    ("sequence", "I64", &[]),
    ("step", "I64", &[]),
    ("omega_c", "F32", &[3]),
    ("velocity_c", "F32", &[3]),
];

/// What a dataset is made of: independent frames, or sequences of consecutive frames (one shard
/// file per sequence).
#[derive(Clone, Copy, Debug)]
pub enum Source<'a> {
    /// Frame `i` is `(seed, i)`.
    Frames,
    /// Frame `i` is step `i mod F` of sequence `i div F` (`F` the config's frames per sequence);
    /// sensor or binned images only.
    Sequences(&'a SequenceConfig),
}

impl Source<'_> {
    /// Frame `index` of dataset `seed`, and its time-domain labels for a sequence.
    fn make(self, sim: &Simulator, image: ImageKind, seed: u64, index: u64) -> (Frame, Option<TimeLabels>) {
        match self {
            Source::Frames => (image.frame(sim, seed, index), None),
            Source::Sequences(sc) => {
                let seq = sim.sequence(sc, seed, index / sc.frames);
                let f = sim.sequence_frame(sc, seed, &seq, index % sc.frames);
                let frame = if image == ImageKind::Binned { bin(f.frame) } else { f.frame };
                (frame, Some(f.time))
            }
        }
    }
}

/// A sensor frame binned by the flight crate; the labels are the sensor frame's (they do not
/// depend on the resolution), the mask is the binned frame's majority.
fn bin(mut f: Frame) -> Frame {
    use tmf_nostd::crop::{bin4, SENSOR_PIXELS};
    use tmf_nostd::PIXELS;
    let (mut v, mut t) = (Box::new([0u8; PIXELS]), Box::new([0u16; PIXELS]));
    if let (Ok(sv), Ok(st)) = (<&[u8; SENSOR_PIXELS]>::try_from(f.visible.as_slice()), <&[u16; SENSOR_PIXELS]>::try_from(f.thermal.as_slice())) {
        bin4(sv, &mut v);
        bin4(st, &mut t);
    }
    let side = tmf_nostd::crop::SENSOR;
    f.mask = (0..PIXELS)
        .map(|i| {
            let (r, c) = (4 * (i / tmf_nostd::IMAGE), 4 * (i % tmf_nostd::IMAGE));
            (0..16).filter(|k| f.mask[(r + k / 4) * side + c + k % 4]).count() >= 8
        })
        .collect();
    f.visible = v.to_vec();
    f.thermal = t.to_vec();
    f
}

/// One shard file of the plan.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ShardFile {
    /// File name, `shard-KKKKK.safetensors` (K = file index in the whole dataset).
    pub file: String,
    /// First global frame index.
    pub first_frame: u64,
    /// Number of frames.
    pub frames: u64,
    /// SHA-256 of the file bytes (lower-case hex); empty until written.
    pub sha256: String,
}

/// The split of a dataset into files and a job's share of them.
#[derive(Clone, Copy, Debug)]
pub struct Plan {
    /// Frames in the whole dataset.
    pub frames: u64,
    /// Frames per shard file.
    pub per_file: u64,
    /// This job's index (0-based).
    pub job: u64,
    /// Number of jobs.
    pub jobs: u64,
}

impl Plan {
    /// Number of shard files in the whole dataset.
    pub fn n_files(&self) -> u64 {
        self.frames.div_ceil(self.per_file)
    }
    /// File indices this job writes.
    pub fn job_files(&self) -> std::ops::Range<u64> {
        let k = self.n_files();
        (self.job * k / self.jobs)..((self.job + 1) * k / self.jobs)
    }
    /// Frame range of file `k`.
    pub fn file_frames(&self, k: u64) -> std::ops::Range<u64> {
        (k * self.per_file)..((k + 1) * self.per_file).min(self.frames)
    }
    /// Frame range of this job.
    pub fn job_frames(&self) -> std::ops::Range<u64> {
        let f = self.job_files();
        if f.is_empty() {
            return 0..0;
        }
        self.file_frames(f.start).start..self.file_frames(f.end - 1).end
    }
    /// Manifest file name of this job: `manifest.json` for an unsharded run, else `manifest-I-of-N.json`.
    pub fn manifest_name(&self) -> String {
        if self.jobs == 1 {
            "manifest.json".into()
        } else {
            format!("manifest-{}-of-{}.json", self.job, self.jobs)
        }
    }
}

/// Name, dtype and per-frame shape of every tensor in a shard (the interface with training and
/// evaluation); `visible` and `thermal` are `[side, side]` with the side of the dataset's [`ImageKind`]
/// (the `0`s here).
pub const TENSORS: [(&str, &str, &[usize]); 15] = [
    ("visible", "U8", &[0, 0]),
    ("thermal", "U16", &[0, 0]),
    ("range_m", "F32", &[]),
    ("range_valid", "U8", &[]),
    ("range_true_m", "F32", &[]),
    ("t", "F32", &[3]),
    ("q", "F32", &[4]),
    ("dq", "F32", &[4]),
    ("centroid_c", "F32", &[3]),
    ("case", "U8", &[]),
    ("cycle_deg", "F32", &[]),
    ("sun_dir_c", "F32", &[3]),
    ("sat_frac", "F32", &[]),
    ("outlier", "U8", &[]),
    ("frame_index", "I64", &[]),
];

/// The manifest written beside the shards.
#[derive(Clone, Debug, Serialize)]
pub struct Manifest {
    /// Generator name, version and format number.
    pub generator: String,
    /// Dataset seed.
    pub seed: u64,
    /// Frames in the whole dataset.
    pub frames_total: u64,
    /// Frames per shard file.
    pub frames_per_shard: u64,
    /// Shard files in the whole dataset.
    pub shards_total: u64,
    /// This job: `[index, count]` of `--shard I/N`.
    pub job: [u64; 2],
    /// Every generator parameter (the case selection included).
    pub config: Config,
    /// What the images are (sensor, binned or rendered at 128×128).
    pub image: ImageKind,
    /// The sequence parameters of a sequence dataset (absent for independent frames).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sequence: Option<SequenceConfig>,
    /// Tensor table: name, dtype, per-frame shape (the leading dimension is N).
    pub tensors: Vec<(String, String, Vec<usize>)>,
    /// The files this job wrote.
    pub shards: Vec<ShardFile>,
}

fn f32_bytes(v: impl Iterator<Item = f32>) -> Vec<u8> {
    v.flat_map(|x| x.to_le_bytes()).collect()
}

/// The per-frame shapes of [`TENSORS`] for images of `side × side`.
pub fn tensor_shapes(side: usize) -> Vec<(String, String, Vec<usize>)> {
    TENSORS
        .iter()
        .map(|(n, d, s)| (n.to_string(), d.to_string(), if s.len() == 2 { vec![side, side] } else { s.to_vec() }))
        .collect()
}

/// Encode frames (consecutive global indices, square images of one side) as one safetensors buffer.
pub fn encode_shard(frames: &[Frame]) -> anyhow::Result<Vec<u8>> {
    encode_with(frames, None)
}

/// [`encode_shard`] of sequence frames, with the [`SEQUENCE_TENSORS`] (`times` in frame order).
pub fn encode_sequence_shard(frames: &[Frame], times: &[TimeLabels]) -> anyhow::Result<Vec<u8>> {
    if frames.len() != times.len() {
        anyhow::bail!("one time label per frame");
    }
    encode_with(frames, Some(times))
}

fn encode_with(frames: &[Frame], times: Option<&[TimeLabels]>) -> anyhow::Result<Vec<u8>> {
    let n = frames.len();
    let side = frames.first().map_or(0, |f| (f.visible.len() as f64).sqrt() as usize);
    if frames.iter().any(|f| f.visible.len() != side * side || f.thermal.len() != side * side) {
        anyhow::bail!("shard frames must all be square images of one side");
    }
    let l = |f: &Frame| f.labels.clone();
    let data: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
        (
            "visible",
            Dtype::U8,
            vec![n, side, side],
            frames
                .iter()
                .flat_map(|f| f.visible.iter().copied())
                .collect(),
        ),
        (
            "thermal",
            Dtype::U16,
            vec![n, side, side],
            frames
                .iter()
                .flat_map(|f| f.thermal.iter().flat_map(|x| x.to_le_bytes()))
                .collect(),
        ),
        (
            "range_m",
            Dtype::F32,
            vec![n],
            f32_bytes(frames.iter().map(|f| f.labels.range_m)),
        ),
        (
            "range_valid",
            Dtype::U8,
            vec![n],
            frames.iter().map(|f| f.labels.range_valid as u8).collect(),
        ),
        (
            "range_true_m",
            Dtype::F32,
            vec![n],
            f32_bytes(frames.iter().map(|f| f.labels.range_true_m)),
        ),
        (
            "t",
            Dtype::F32,
            vec![n, 3],
            f32_bytes(frames.iter().flat_map(|f| l(f).t)),
        ),
        (
            "q",
            Dtype::F32,
            vec![n, 4],
            f32_bytes(frames.iter().flat_map(|f| l(f).q)),
        ),
        (
            "dq",
            Dtype::F32,
            vec![n, 4],
            f32_bytes(frames.iter().flat_map(|f| l(f).dq)),
        ),
        (
            "centroid_c",
            Dtype::F32,
            vec![n, 3],
            f32_bytes(frames.iter().flat_map(|f| l(f).centroid_c)),
        ),
        (
            "case",
            Dtype::U8,
            vec![n],
            frames.iter().map(|f| f.labels.case.code()).collect(),
        ),
        (
            "cycle_deg",
            Dtype::F32,
            vec![n],
            f32_bytes(frames.iter().map(|f| f.labels.cycle_deg)),
        ),
        (
            "sun_dir_c",
            Dtype::F32,
            vec![n, 3],
            f32_bytes(frames.iter().flat_map(|f| l(f).sun_dir_c)),
        ),
        (
            "sat_frac",
            Dtype::F32,
            vec![n],
            f32_bytes(frames.iter().map(|f| f.labels.sat_frac)),
        ),
        (
            "outlier",
            Dtype::U8,
            vec![n],
            frames.iter().map(|f| f.labels.outlier as u8).collect(),
        ),
        (
            "frame_index",
            Dtype::I64,
            vec![n],
            frames
                .iter()
                .flat_map(|f| f.labels.frame_index.to_le_bytes())
                .collect(),
        ),
    ];
    let mut data = data;
    if let Some(ts) = times {
        let v3 = |v: &nalgebra::Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        data.push(("time_s", Dtype::F32, vec![n], f32_bytes(ts.iter().map(|t| t.time_s as f32))));
        data.push(("sequence", Dtype::I64, vec![n], ts.iter().flat_map(|t| (t.sequence as i64).to_le_bytes()).collect()));
        data.push(("step", Dtype::I64, vec![n], ts.iter().flat_map(|t| (t.step as i64).to_le_bytes()).collect()));
        data.push(("omega_c", Dtype::F32, vec![n, 3], f32_bytes(ts.iter().flat_map(|t| v3(&t.omega_c)))));
        data.push(("velocity_c", Dtype::F32, vec![n, 3], f32_bytes(ts.iter().flat_map(|t| v3(&t.velocity_c)))));
    }
    let views: Vec<(&str, TensorView)> = data
        .iter()
        .map(|(name, dt, shape, bytes)| Ok((*name, TensorView::new(*dt, shape.clone(), bytes)?)))
        .collect::<Result<_, safetensors::SafeTensorError>>()?;
    let meta =
        std::collections::HashMap::from([("generator".to_string(), GENERATOR_VERSION.to_string())]);
    Ok(safetensors::serialize(
        views.iter().map(|(n, v)| (*n, v)),
        Some(meta),
    )?)
}

/// Lower-case hex SHA-256.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Generate and write this job's shard files and manifest into `out` using the current rayon pool.
/// `on_frame` is called once per generated frame (progress reporting).
pub fn write_job(
    sim: &Simulator,
    seed: u64,
    plan: &Plan,
    image: ImageKind,
    source: Source<'_>,
    out: &Path,
    on_frame: &(dyn Fn() + Sync),
) -> anyhow::Result<Manifest> {
    if let Source::Sequences(sc) = source {
        if image == ImageKind::Render {
            anyhow::bail!("sequences are rendered at the sensor's resolution: --image sensor or binned");
        }
        if plan.per_file != sc.frames {
            anyhow::bail!("a sequence dataset holds one sequence per shard file");
        }
    }
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create output directory {}", out.display()))?;
    let mut shards = Vec::new();
    for k in plan.job_files() {
        let range = plan.file_frames(k);
        let made: Vec<(Frame, Option<TimeLabels>)> = range
            .clone()
            .into_par_iter()
            .map(|i| {
                let f = source.make(sim, image, seed, i);
                on_frame();
                f
            })
            .collect();
        let (frames, times): (Vec<Frame>, Vec<Option<TimeLabels>>) = made.into_iter().unzip();
        let times: Option<Vec<TimeLabels>> = times.into_iter().collect();
        let bytes = encode_with(&frames, times.as_deref())?;
        let name = format!("shard-{k:05}.safetensors");
        let path = out.join(&name);
        std::fs::write(&path, &bytes)
            .with_context(|| format!("cannot write {}", path.display()))?;
        shards.push(ShardFile {
            file: name,
            first_frame: range.start,
            frames: range.end - range.start,
            sha256: sha256_hex(&bytes),
        });
    }
    let manifest = Manifest {
        generator: GENERATOR_VERSION.into(),
        seed,
        frames_total: plan.frames,
        frames_per_shard: plan.per_file,
        shards_total: plan.n_files(),
        job: [plan.job, plan.jobs],
        config: sim.config.clone(),
        image,
        sequence: match source {
            Source::Frames => None,
            Source::Sequences(sc) => Some(sc.clone()),
        },
        tensors: {
            let mut t = tensor_shapes(image.side());
            if let Source::Sequences(_) = source {
                t.extend(SEQUENCE_TENSORS.iter().map(|(n, d, s)| (n.to_string(), d.to_string(), s.to_vec())));
            }
            t
        },
        shards,
    };
    let path = out.join(plan.manifest_name());
    let json = serde_json::to_string_pretty(&manifest)?;
    std::fs::write(&path, json + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(manifest)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn job_files_partition_the_dataset() {
        for frames in [1u64, 7, 999, 1000, 1001, 4321] {
            for jobs in 1..6u64 {
                let mut next = 0;
                let mut frame_next = 0;
                for job in 0..jobs {
                    let p = Plan {
                        frames,
                        per_file: 1000,
                        job,
                        jobs,
                    };
                    let f = p.job_files();
                    assert_eq!(f.start, next);
                    next = f.end;
                    let fr = p.job_frames();
                    if !fr.is_empty() {
                        assert_eq!(fr.start, frame_next);
                        frame_next = fr.end;
                    }
                }
                assert_eq!(next, frames.div_ceil(1000));
                assert_eq!(frame_next, frames);
            }
        }
    }
}
