//! `radarmoseve convert`: any supported source into the RadarMOSEVE layout, so that
//! training, evaluation and inference work the same on every source.

use super::source::{self, SourceFormat};
use super::{moseve, vod, Split};
use anyhow::Result;
use std::path::Path;

/// Returns the number of frames written to `dst`, a new folder outside `src`. Frames of a
/// source without splits are all listed in `split`.
pub fn convert(format: SourceFormat, src: &Path, dst: &Path, split: Split, opts: &vod::VodOptions) -> Result<usize> {
    crate::fsutil::ensure_outside(dst, src, "convert")?;
    let src_abs = crate::fsutil::resolved(src)?;
    let mut rec = source::read(format, src, opts)?;
    rec.meta.extra.insert("converted_from".into(), serde_yaml::Value::String(src_abs.display().to_string()));
    let splits = rec.splits.unwrap_or_else(|| {
        let mut all: std::collections::BTreeMap<Split, Vec<u32>> =
            Split::ALL.iter().map(|s| (*s, Vec::new())).collect();
        all.insert(split, rec.frames.iter().map(|f| f.number).collect());
        all
    });
    moseve::write(dst, &rec.frames, &splits, &rec.meta)?;
    Ok(rec.frames.len())
}
