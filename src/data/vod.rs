//! View-of-Delft radar (`radar/training/velodyne/*.bin`): float32 records
//! `[x, y, z, RCS, v_r, v_r_compensated, time]` with x forward, y left, z up.

use super::{list_files, moseve, read_f32_records, Frame, LabelKind};
use crate::egomotion::fit_ego_velocity;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, clap::Args)]
pub struct VodOptions {
    /// VoD: a folder of RadarMOSEVE point files (`%06d.xyz`) whose label column labels
    /// the frames; without it, pseudo-labels from |v_r_compensated|.
    #[arg(long)]
    pub labels: Option<PathBuf>,
    /// VoD: |v_r_compensated| above this (m/s) is a moving pseudo-label.
    #[arg(long, default_value_t = 0.5)]
    pub pseudo_threshold: f32,
}

impl Default for VodOptions {
    fn default() -> Self {
        VodOptions { labels: None, pseudo_threshold: 0.5 }
    }
}

/// A VoD frame with what its file says about the ego motion.
#[derive(Debug, Clone)]
pub struct VodFrame {
    pub frame: Frame,
    /// Least-squares ego velocity in VoD axes (forward, left, up), m/s.
    pub ego_velocity: [f64; 3],
    /// Median |residual| of that fit (m/s): how exactly the relation holds.
    pub fit_residual: f64,
    pub labels: LabelKind,
}

/// The folder of `.bin` files under a VoD root, or `src` itself.
pub fn velodyne_dir(src: &Path) -> PathBuf {
    let nested = src.join("radar/training/velodyne");
    if nested.is_dir() {
        nested
    } else if src.join("velodyne").is_dir() {
        src.join("velodyne")
    } else {
        src.to_path_buf()
    }
}

pub fn read(src: &Path, opts: &VodOptions) -> Result<Vec<VodFrame>> {
    list_files(&velodyne_dir(src), "bin")?.iter().map(|p| read_frame(p, opts)).collect()
}

pub fn read_frame(path: &Path, opts: &VodOptions) -> Result<VodFrame> {
    let rows = read_f32_records(path, 7)?;
    if rows.is_empty() {
        bail!("{}: empty frame", path.display());
    }
    let number = frame_number(path)?;
    // VoD x forward, y left → this project's x right, y forward.
    let points: Vec<[f32; 4]> = rows.iter().map(|r| [-r[1], r[0], r[2], r[4]]).collect();
    // v_r − v_r_compensated is the ego motion's Doppler: −v_ego · û for every point.
    let (dirs, delta): (Vec<[f64; 3]>, Vec<f64>) = rows
        .iter()
        .filter_map(|r| {
            let n = ((r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) as f64).sqrt();
            (n > 1e-3).then(|| ([r[0] as f64 / n, r[1] as f64 / n, r[2] as f64 / n], (r[4] - r[5]) as f64))
        })
        .unzip();
    let (ego_velocity, fit_residual) = fit_ego_velocity(&dirs, &delta)
        .with_context(|| format!("{}: too few points to fit the ego velocity", path.display()))?;
    let (labels, kind) = match &opts.labels {
        Some(dir) => (external_labels(dir, number, points.len())?, LabelKind::Truth),
        None => (rows.iter().map(|r| (r[5].abs() > opts.pseudo_threshold) as u8).collect(), LabelKind::Pseudo),
    };
    let frame = Frame { number, points, labels: Some(labels), ego_speed: Some(ego_velocity[0] as f32) };
    Ok(VodFrame { frame, ego_velocity, fit_residual, labels: kind })
}

fn external_labels(dir: &Path, number: u32, n: usize) -> Result<Vec<u8>> {
    let path = dir.join(moseve::frame_file(number));
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("missing label file {} for frame {number}", path.display()))?;
    let (points, labels) = moseve::parse_points(&text, &path, true)?;
    if points.len() != n {
        bail!("{}: {} labelled points, but the radar frame has {n}", path.display(), points.len());
    }
    Ok(labels.expect("labelled parse"))
}

pub(crate) fn frame_number(path: &Path) -> Result<u32> {
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
    stem.parse().with_context(|| format!("{}: the file name is not a frame number", path.display()))
}
