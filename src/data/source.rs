//! The recording formats this project reads, and one reader over all of them.

use super::bag::{self, msgs::Header, msgs::Transform, BagOptions, RawPoints};
use super::{moseve, nuscenes, tj4d, vod, Frame, LabelKind, LayoutMeta, Split};
use anyhow::{bail, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// The formats `convert` and `infer` read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SourceFormat {
    Moseve,
    Vod,
    Tj4d,
    Nuscenes,
    /// A ROS 2 bag (MCAP) with a PointCloud2 radar topic.
    Mcap,
}

impl SourceFormat {
    /// The name recorded as `source` in a converted dataset's `meta.yaml`.
    pub fn name(self) -> &'static str {
        match self {
            SourceFormat::Moseve => "moseve",
            SourceFormat::Vod => "vod",
            SourceFormat::Tj4d => "tj4d",
            SourceFormat::Nuscenes => "nuscenes",
            SourceFormat::Mcap => "mcap",
        }
    }
}

/// How to read a source: the options of each format, and the radar's mounting.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ReadOptions {
    #[command(flatten)]
    pub vod: vod::VodOptions,
    #[command(flatten)]
    pub bag: BagOptions,
    /// nuScenes: the folder of the JSON tables (`sample_data.json`,
    /// `calibrated_sensor.json`), for each sweep's mounting.
    #[arg(long = "nuscenes-tables")]
    pub nuscenes_tables: Option<std::path::PathBuf>,
    /// The radar's mounting yaw in degrees, counter-clockwise from the vehicle's forward
    /// axis (180 for a rear radar): points and ego speed are turned into the vehicle's
    /// axes about the sensor. nuScenes and MCAP; it replaces their tables or `/tf_static`.
    #[arg(long = "mount-yaw", allow_hyphen_values = true)]
    pub mount_yaw: Option<f64>,
}

/// A recording read from any source: its frames ordered by number, what is known about
/// their labels and speeds, and the source's own splits where it has them; for a bag,
/// each frame's original header and point fields, the sensor's rate and the mounting
/// applied.
#[derive(Debug, Clone)]
pub struct Recording {
    pub frames: Vec<Frame>,
    pub meta: LayoutMeta,
    pub splits: Option<BTreeMap<Split, Vec<u32>>>,
    pub headers: BTreeMap<u32, Header>,
    pub raw: BTreeMap<u32, RawPoints>,
    pub rate_hz: Option<f64>,
    pub mount: Option<Transform>,
}

impl Recording {
    fn plain(frames: Vec<Frame>, meta: LayoutMeta, splits: Option<BTreeMap<Split, Vec<u32>>>) -> Recording {
        Recording { frames, meta, splits, headers: BTreeMap::new(), raw: BTreeMap::new(), rate_hz: None, mount: None }
    }
}

/// The format `src` is surely in, where it is not the RadarMOSEVE layout: for the hint
/// after a read that assumed the layout failed.
fn guess(src: &Path) -> Option<SourceFormat> {
    let has_ext = |ext: &str| {
        std::fs::read_dir(src).is_ok_and(|d| d.flatten().any(|e| e.path().extension().is_some_and(|x| x == ext)))
    };
    if src.extension().is_some_and(|x| x.eq_ignore_ascii_case("mcap")) {
        Some(SourceFormat::Mcap)
    } else if src.join("radar/training/velodyne").is_dir() {
        Some(SourceFormat::Vod)
    } else if src.join("training/velodyne").is_dir() {
        Some(SourceFormat::Tj4d)
    } else if has_ext("pcd") || src.extension().is_some_and(|x| x == "pcd") {
        Some(SourceFormat::Nuscenes)
    } else {
        None
    }
}

/// The mounting of a yaw (degrees) about the vertical, at the base frame's origin.
pub fn yaw_mount(degrees: f64) -> Transform {
    let h = degrees.to_radians() / 2.0;
    Transform {
        parent: "base_link".into(),
        child: "radar".into(),
        translation: [0.0; 3],
        rotation: [0.0, 0.0, h.sin(), h.cos()],
    }
}

pub fn read(format: SourceFormat, src: &Path, opts: &ReadOptions) -> Result<Recording> {
    let vod_opts = &opts.vod;
    if opts.mount_yaw.is_some() && !matches!(format, SourceFormat::Nuscenes | SourceFormat::Mcap) {
        bail!("--mount-yaw applies to nuscenes and mcap sources; {} frames carry only a forward speed, which a yaw cannot turn", format.name());
    }
    let mut extra = BTreeMap::new();
    let (mut frames, labels, speed): (Vec<Frame>, LabelKind, bool) = match format {
        SourceFormat::Moseve => {
            let ds = moseve::read(src).map_err(|e| match guess(src) {
                Some(f) => e.context(format!(
                    "{} looks like a {} recording, not the RadarMOSEVE layout: read it with --from {} (convert, data calibrate) or --format {} (infer)",
                    src.display(),
                    f.name(),
                    f.name(),
                    f.name()
                )),
                None => e,
            })?;
            let frames = ds.frames.into_values().collect();
            return Ok(Recording::plain(frames, ds.meta, Some(ds.splits)));
        }
        SourceFormat::Mcap => {
            let b = bag::read(src, &opts.bag, opts.mount_yaw.map(yaw_mount))?;
            let mut rec = Recording::plain(b.frames, b.meta, None);
            (rec.headers, rec.raw, rec.rate_hz, rec.mount) = (b.headers, b.raw, b.rate_hz, b.mount);
            return Ok(rec);
        }
        SourceFormat::Vod => {
            let read = vod::read(src, vod_opts)?;
            let kind = read.first().map_or(LabelKind::Pseudo, |f| f.labels);
            if kind == LabelKind::Pseudo {
                extra.insert("pseudo_threshold".into(), serde_yaml::to_value(vod_opts.pseudo_threshold)?);
            }
            (read.into_iter().map(|f| f.frame).collect(), kind, true)
        }
        SourceFormat::Tj4d => (tj4d::read(src)?, LabelKind::None, false),
        SourceFormat::Nuscenes => {
            let sweeps = nuscenes::read(src, opts.nuscenes_tables.as_deref(), opts.mount_yaw)?;
            let names: Vec<String> = sweeps.iter().map(|s| s.file.clone()).collect();
            extra.insert("files".into(), serde_yaml::to_value(names)?);
            let speed = sweeps.iter().all(|s| s.ego_velocity.is_some());
            (sweeps.into_iter().map(|s| s.frame).collect(), LabelKind::None, speed)
        }
    };
    frames.sort_by_key(|f| f.number);
    let meta = LayoutMeta { source: format.name().into(), labels, speed, extra };
    Ok(Recording::plain(frames, meta, None))
}
