//! `radarmoseve data stats`: what a dataset offers the trainer.

use super::pairs::{eve_pairs, mos_pairs, velocity_frames, VelocityFrames};
use super::{Dataset, Split};
use std::fmt::Write as _;

pub fn report(ds: &Dataset, interval: u32, min_static: usize) -> String {
    let mut out = String::new();
    let frames: Vec<_> = ds.frames.values().collect();
    let _ = writeln!(
        out,
        "dataset {} (source {}, labels {}, speed {})",
        ds.root.display(),
        ds.meta.source,
        ds.meta.labels,
        if ds.meta.speed { "known" } else { "unknown" }
    );
    let _ = writeln!(out, "frames: {}", frames.len());
    let mut counts: Vec<usize> = frames.iter().map(|f| f.points.len()).collect();
    counts.sort_unstable();
    if let (Some(min), Some(max)) = (counts.first(), counts.last()) {
        let mean = counts.iter().sum::<usize>() as f64 / counts.len() as f64;
        let _ = writeln!(
            out,
            "points per frame: min {min}, median {}, mean {mean:.1}, max {max}",
            counts[counts.len() / 2]
        );
    }
    let empty = counts.iter().filter(|&&c| c == 0).count();
    if empty > 0 {
        let _ = writeln!(out, "empty frames: {empty} (their pairs are dropped)");
    }
    let total: usize = counts.iter().sum();
    let moving: usize = frames.iter().map(|f| f.moving_points()).sum();
    if total > 0 && ds.meta.labels != super::LabelKind::None {
        let _ = writeln!(
            out,
            "moving share: {:.1} % of points (labels {})",
            100.0 * moving as f64 / total as f64,
            ds.meta.labels
        );
        // A count of labels, not the moving-dominated category of frames.csv below (a
        // moving Doppler consensus larger than the static world's), which is what fools
        // RANSAC and what `evaluate` reports by.
        let most = frames.iter().filter(|f| f.moving_points() * 2 > f.points.len()).count();
        let _ = writeln!(out, "frames where most points are labelled moving: {most}");
    }
    categories(ds, &mut out);
    let speeds: Vec<f32> = frames.iter().filter_map(|f| f.ego_speed).collect();
    if !speeds.is_empty() {
        let (lo, hi) = speeds.iter().fold((f32::MAX, f32::MIN), |(a, b), &s| (a.min(s), b.max(s)));
        let stopped = speeds.iter().filter(|s| s.abs() < 0.1).count();
        let _ = writeln!(out, "ego speed: {lo:.2} to {hi:.2} m/s, {stopped} frames stopped (< 0.1 m/s)");
    }
    let _ = writeln!(out, "pairs (t, t-{interval}) per split, each frame with more than {min_static} static points:");
    for split in Split::ALL {
        let p = eve_pairs(ds, split, interval, min_static, ds.meta.speed);
        let _ = writeln!(
            out,
            "  {split:5}: {:5} frames, {:5} usable pairs, dropped {}",
            ds.split(split).len(),
            p.pairs.len(),
            p.dropped_summary()
        );
    }
    mos_pair_counts(&mut out, ds, interval, min_static);
    out
}

/// MOS pairs per split under both velocity-frame rules.
fn mos_pair_counts(out: &mut String, ds: &Dataset, interval: u32, min_static: usize) {
    let _ = writeln!(
        out,
        "MOS pairs (EVE predictions needed for t, t-{interval} and t-{}), by velocity_frames:",
        2 * interval
    );
    for (rule, name) in [(VelocityFrames::Reference, "reference"), (VelocityFrames::All, "all")] {
        let predicted: std::collections::HashSet<u32> = Split::ALL
            .iter()
            .flat_map(|&s| velocity_frames(ds, s, interval, min_static, rule))
            .map(|(t, _)| t)
            .collect();
        let counts: Vec<String> = Split::ALL
            .iter()
            .map(|&s| {
                let n = mos_pairs(ds, s, interval, min_static, &|f| predicted.contains(&f)).pairs.len();
                format!("{s} {n}")
            })
            .collect();
        let _ = writeln!(out, "  {name:9}: {}", counts.join(", "));
    }
}

/// The frames of each category (frames.csv), overall and as shares of each split.
fn categories(ds: &Dataset, out: &mut String) {
    if ds.categories.is_empty() {
        return;
    }
    let counts: Vec<String> = super::categories::Category::ALL
        .iter()
        .map(|&c| format!("{} {c}", ds.categories.values().filter(|&&k| k == c).count()))
        .collect();
    let _ = writeln!(
        out,
        "frame categories (frames.csv; moving-dominated: the largest consistent moving Doppler set outnumbers the static world's): {}",
        counts.join(", ")
    );
    for split in Split::ALL {
        let frames = ds.split(split);
        let shares: Vec<String> = super::categories::Category::ALL
            .iter()
            .map(|&c| {
                let n = frames.iter().filter(|f| ds.categories.get(f) == Some(&c)).count();
                format!("{:.1} % {c}", 100.0 * n as f64 / frames.len().max(1) as f64)
            })
            .collect();
        let _ = writeln!(out, "  {:5}: {}", split.name(), shares.join(", "));
    }
}
