//! `radarmoseve synth` and `radarmoseve data stats`.

use crate::config::Config;
use anyhow::Result;
use std::path::Path;

/// `radarmoseve synth`: a synthetic sequence written to `out`, with its frame categories.
pub fn synth(
    out: &Path,
    preset: crate::data::synth::Preset,
    difficulty: crate::data::synth::Difficulty,
    frames: u32,
    seed: u64,
    set: &[String],
) -> Result<()> {
    use crate::data::categories::Category;
    crate::fsutil::ensure_outside_datasets(out, "synth")?;
    let params = crate::data::synth::SynthParams::new(preset, difficulty, frames, seed).with_overrides(set)?;
    let data = crate::data::synth::generate(&params);
    data.write(out)?;
    let points: usize = data.frames.iter().map(|f| f.points.len()).sum();
    let counts: Vec<String> = Category::ALL.iter().map(|&c| format!("{} {c}", data.count(c))).collect();
    println!("wrote {} frames ({points} points; {}) to {}", data.frames.len(), counts.join(", "), out.display());
    Ok(())
}

/// `radarmoseve data stats`: a dataset's frames, pairs and what every filter dropped.
pub fn stats(dir: &Path, cfg: &Config) -> Result<()> {
    let ds = crate::data::moseve::read(dir)?;
    print!("{}", crate::data::stats::report(&ds, cfg.data.frame_interval, cfg.data.min_static_points));
    Ok(())
}

/// `radarmoseve data inspect BAG`: one line per topic, then each PointCloud2 topic's
/// fields with their types and offsets.
pub fn inspect(bag: &Path) -> Result<()> {
    let topics = crate::data::bag::inspect(bag)?;
    println!("{}: {} topics", bag.display(), topics.len());
    for t in &topics {
        println!("  {}  {}  ({}, {} messages)", t.topic, t.schema, t.encoding, t.messages);
        for (name, ty, offset, count) in &t.fields {
            let count = if *count == 1 { String::new() } else { format!(" × {count}") };
            println!("      field {name}: {ty}{count} at byte {offset}");
        }
    }
    Ok(())
}
