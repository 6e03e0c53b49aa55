//! Radar frames, datasets in the RadarMOSEVE layout, readers for public datasets, the
//! synthetic generator, and the sampling pipeline that feeds the trainer.

pub mod bag;
pub mod categories;
pub mod convert;
pub(crate) mod frame_table;
pub mod loader;
pub mod moseve;
pub mod motion;
pub mod nuscenes;
pub mod origins;
pub mod pairs;
pub mod sampling;
pub mod source;
pub mod stats;
pub mod synth;
pub mod tj4d;
pub mod vod;

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// The ego velocity of each frame, by frame number: the velocity pass's predictions, or a
/// baseline's estimates, that compensate the Doppler for MOS (lateral 0 unless
/// `model.ego_motion` is planar).
pub type Speeds = BTreeMap<u32, crate::egomotion::Velocity>;
/// The points of a frame that the Doppler-fit head weighed, with their static weights
/// (x, y, z, weight): what MOS's `model.mos_static_weight` input is taken from.
pub type Weighed = Vec<[f32; 4]>;
/// The weighed points of each frame in the velocity pass, by frame number.
pub type StaticWeights = BTreeMap<u32, Weighed>;

/// One radar scan in this project's convention: x lateral (right), y forward, z up,
/// v the measured radial (Doppler) velocity, negative for a static point ahead of a
/// forward-moving sensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The frame number (`000123.xyz` is 123).
    pub number: u32,
    pub points: Vec<[f32; 4]>,
    /// Per-point labels, 0 static and 1 moving, where known; [`UNKNOWN`] marks a point of a
    /// pseudo-labelled frame that is neither trained on nor scored.
    pub labels: Option<Vec<u8>>,
    /// Forward ego speed in m/s, where known.
    pub ego_speed: Option<f32>,
}

/// The label of a point whose motion is not known (`-1` in a points file): `adapt`'s
/// pseudo-labels leave the points they are not confident about so.
pub const UNKNOWN: u8 = 255;

impl Frame {
    pub fn static_points(&self) -> usize {
        self.labels.as_ref().map_or(0, |l| l.iter().filter(|&&x| x == 0).count())
    }

    pub fn moving_points(&self) -> usize {
        self.labels.as_ref().map_or(0, |l| l.iter().filter(|&&x| x == 1).count())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

impl std::fmt::Display for LabelKind {
    /// As a person reads it: where the labels came from.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LabelKind::Truth => "annotated",
            LabelKind::Pseudo => "pseudo (from the compensated Doppler, or `adapt`'s)",
            LabelKind::None => "none",
        })
    }
}

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Where a dataset's labels come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LabelKind {
    /// Annotated (LiDAR-based, as RadarMOSEVE) or exact (synthetic).
    #[default]
    Truth,
    /// Derived from the sensor's own ego-compensated Doppler above a threshold.
    Pseudo,
    /// Unknown: the label column is a placeholder.
    None,
}

/// `meta.yaml` of a dataset written by this project. The reference layout has none; a
/// missing file means labelled frames with ground-truth speed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LayoutMeta {
    /// Where the frames came from: `moseve`, `vod`, `tj4d`, `nuscenes`, `synth`.
    pub source: String,
    pub labels: LabelKind,
    /// Whether `speed/` holds real ego speeds.
    pub speed: bool,
    /// Anything else the writer recorded (generator parameters, conversion settings).
    #[serde(flatten)]
    pub extra: BTreeMap<String, serde_yaml::Value>,
}

impl Default for LayoutMeta {
    fn default() -> Self {
        LayoutMeta { source: "moseve".into(), labels: LabelKind::Truth, speed: true, extra: BTreeMap::new() }
    }
}

/// A dataset in memory: every frame named by a split list, parsed once.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    pub meta: LayoutMeta,
    pub frames: BTreeMap<u32, Frame>,
    pub splits: BTreeMap<Split, Vec<u32>>,
    /// Per-frame difficulty from `frames.csv`, where the dataset has one.
    pub categories: BTreeMap<u32, categories::Category>,
    /// The sensor's true motion per frame from `motion.csv`, where the dataset has one.
    pub motion: BTreeMap<u32, motion::Motion>,
    /// Each point's origin per frame from `origins.csv`, where the dataset has one.
    pub origins: BTreeMap<u32, Vec<origins::Origin>>,
}

impl Dataset {
    pub fn split(&self, s: Split) -> &[u32] {
        self.splits.get(&s).map_or(&[], Vec::as_slice)
    }
}

/// A KITTI-style binary point file: little-endian float32 records of `cols` columns.
/// Errors name the file and the problem; NaN and Inf are refused with the record number.
pub(crate) fn read_f32_records(path: &std::path::Path, cols: usize) -> anyhow::Result<Vec<Vec<f32>>> {
    use anyhow::{bail, Context};
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let record = cols * 4;
    if bytes.len() % record != 0 {
        bail!(
            "{}: {} bytes is not a whole number of {cols}-column float32 records ({record} bytes each); wrong format?",
            path.display(),
            bytes.len()
        );
    }
    let values: Vec<f32> = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    let rows: Vec<Vec<f32>> = values.chunks_exact(cols).map(<[f32]>::to_vec).collect();
    if let Some(i) = rows.iter().position(|r| r.iter().any(|v| !v.is_finite())) {
        bail!("{}: record {i} holds NaN or Inf", path.display());
    }
    Ok(rows)
}

/// Frame files in `dir` with extension `ext`, sorted by name.
pub(crate) fn list_files(dir: &std::path::Path, ext: &str) -> anyhow::Result<Vec<std::path::PathBuf>> {
    use anyhow::Context;
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == ext))
        .collect();
    files.sort();
    if files.is_empty() {
        anyhow::bail!("{}: no .{ext} files", dir.display());
    }
    Ok(files)
}
