//! TJ4DRadSet (`training/velodyne/*.bin`): float32 records
//! `[x, y, z, v_r, range, power, alpha, beta]`, x forward, relative Doppler, no labels and
//! no odometry. For inference and the classical baselines.

use super::{list_files, read_f32_records, vod::frame_number, Frame};
use anyhow::{bail, Result};
use std::path::{Path, PathBuf};

pub fn velodyne_dir(src: &Path) -> PathBuf {
    let nested = src.join("training/velodyne");
    if nested.is_dir() {
        nested
    } else {
        src.to_path_buf()
    }
}

pub fn read(src: &Path) -> Result<Vec<Frame>> {
    list_files(&velodyne_dir(src), "bin")?.iter().map(|p| read_frame(p)).collect()
}

pub fn read_frame(path: &Path) -> Result<Frame> {
    let rows = read_f32_records(path, 8)?;
    if rows.is_empty() {
        bail!("{}: empty frame", path.display());
    }
    // x forward, y left → x right, y forward.
    let points = rows.iter().map(|r| [-r[1], r[0], r[2], r[3]]).collect();
    Ok(Frame { number: frame_number(path)?, points, labels: None, ego_speed: None })
}
