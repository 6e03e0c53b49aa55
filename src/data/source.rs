//! The recording formats this project reads, and one reader over all of them.

use super::{moseve, nuscenes, tj4d, vod, Frame, LabelKind, LayoutMeta, Split};
use anyhow::Result;
use std::collections::BTreeMap;
use std::path::Path;

/// The formats `convert` and `infer` read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SourceFormat {
    Moseve,
    Vod,
    Tj4d,
    Nuscenes,
}

impl SourceFormat {
    /// The name recorded as `source` in a converted dataset's `meta.yaml`.
    pub fn name(self) -> &'static str {
        match self {
            SourceFormat::Moseve => "moseve",
            SourceFormat::Vod => "vod",
            SourceFormat::Tj4d => "tj4d",
            SourceFormat::Nuscenes => "nuscenes",
        }
    }
}

/// A recording read from any source: its frames ordered by number, what is known about
/// their labels and speeds, and the source's own splits where it has them.
#[derive(Debug, Clone)]
pub struct Recording {
    pub frames: Vec<Frame>,
    pub meta: LayoutMeta,
    pub splits: Option<BTreeMap<Split, Vec<u32>>>,
}

pub fn read(format: SourceFormat, src: &Path, vod_opts: &vod::VodOptions) -> Result<Recording> {
    let mut extra = BTreeMap::new();
    let (mut frames, labels, speed): (Vec<Frame>, LabelKind, bool) = match format {
        SourceFormat::Moseve => {
            let ds = moseve::read(src)?;
            let frames = ds.frames.into_values().collect();
            return Ok(Recording { frames, meta: ds.meta, splits: Some(ds.splits) });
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
            let sweeps = nuscenes::read(src)?;
            let names: Vec<String> = sweeps.iter().map(|s| s.file.clone()).collect();
            extra.insert("files".into(), serde_yaml::to_value(names)?);
            let speed = sweeps.iter().all(|s| s.ego_velocity.is_some());
            (sweeps.into_iter().map(|s| s.frame).collect(), LabelKind::None, speed)
        }
    };
    frames.sort_by_key(|f| f.number);
    let meta = LayoutMeta { source: format.name().into(), labels, speed, extra };
    Ok(Recording { frames, meta, splits: None })
}
