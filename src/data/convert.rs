//! `radarmoseve convert`: any supported source into the RadarMOSEVE layout, so that
//! training, evaluation and inference work the same on every source.

use super::source::{self, SourceFormat};
use super::{moseve, Split};
use anyhow::Result;
use std::path::Path;

/// What `convert` wrote: frames, and frames left out for lacking the ego speed that the
/// rest of the recording has (a bag's clouds with no twist within the tolerance).
#[derive(Debug, Clone, Copy)]
pub struct Converted {
    pub frames: usize,
    pub without_speed: usize,
}

/// Writes `src` into `dst`, a new folder outside `src`. Frames of a source without splits
/// are all listed in `split`.
pub fn convert(
    format: SourceFormat,
    src: &Path,
    dst: &Path,
    split: Split,
    opts: &source::ReadOptions,
) -> Result<Converted> {
    crate::fsutil::ensure_outside(dst, src, "convert")?;
    let src_abs = crate::fsutil::resolved(src)?;
    let mut rec = source::read(format, src, opts)?;
    // The layout holds a speed file for every frame or for none.
    let before = rec.frames.len();
    if rec.meta.speed {
        rec.frames.retain(|f| f.ego_speed.is_some());
    }
    let without_speed = before - rec.frames.len();
    rec.meta.extra.insert("converted_from".into(), serde_yaml::Value::String(src_abs.display().to_string()));
    let splits = rec.splits.unwrap_or_else(|| {
        let mut all: std::collections::BTreeMap<Split, Vec<u32>> =
            Split::ALL.iter().map(|s| (*s, Vec::new())).collect();
        all.insert(split, rec.frames.iter().map(|f| f.number).collect());
        all
    });
    moseve::write(dst, &rec.frames, &splits, &rec.meta)?;
    Ok(Converted { frames: rec.frames.len(), without_speed })
}
