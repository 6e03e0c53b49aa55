//! `radarmoseve convert`: any supported source into the RadarMOSEVE layout, so that
//! training, evaluation and inference work the same on every source.

use super::{moseve, nuscenes, tj4d, vod, Frame, LabelKind, LayoutMeta, Split};
use crate::cli::SourceFormat;
use anyhow::{bail, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// Returns the number of frames written to `dst`, a new folder outside `src`.
pub fn convert(format: SourceFormat, src: &Path, dst: &Path, split: Split, opts: &vod::VodOptions) -> Result<usize> {
    let (src_abs, dst_abs) = (std::path::absolute(src)?, std::path::absolute(dst)?);
    if dst_abs.starts_with(&src_abs) {
        bail!("{} is inside the source {}: convert never writes into the source", dst.display(), src.display());
    }
    let mut extra = BTreeMap::new();
    extra.insert("converted_from".to_string(), serde_yaml::Value::String(src_abs.display().to_string()));
    let (frames, labels, speed): (Vec<Frame>, LabelKind, bool) = match format {
        SourceFormat::Moseve => {
            let ds = moseve::read(src)?;
            let meta = LayoutMeta { extra, ..ds.meta.clone() };
            let frames: Vec<Frame> = ds.frames.into_values().collect();
            moseve::write(dst, &frames, &ds.splits, &meta)?;
            return Ok(frames.len());
        }
        SourceFormat::Vod => {
            let read = vod::read(src, opts)?;
            let kind = read.first().map_or(LabelKind::Pseudo, |f| f.labels);
            if kind == LabelKind::Pseudo {
                extra.insert("pseudo_threshold".into(), serde_yaml::to_value(opts.pseudo_threshold)?);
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
    let meta = LayoutMeta { source: format!("{format:?}").to_lowercase(), labels, speed, extra };
    let mut splits: BTreeMap<Split, Vec<u32>> = Split::ALL.iter().map(|s| (*s, Vec::new())).collect();
    splits.insert(split, frames.iter().map(|f| f.number).collect());
    moseve::write(dst, &frames, &splits, &meta)?;
    Ok(frames.len())
}
