//! The sensor's true motion per frame, in a dataset's optional `motion.csv` (the synthetic
//! generator writes one): the velocity in the sensor's own axes and the yaw rate. The
//! speed files keep the forward speed the paper's tables use; this file adds what a
//! turning sensor also does, for the lateral error and the turning frames' tables.

use anyhow::Result;
use std::collections::BTreeMap;
use std::path::Path;

pub const FILE: &str = "motion.csv";
const HEADER: &str = "frame,forward,lateral,vertical,yaw_rate";

/// The sensor's true motion at a frame: velocity in its own axes (m/s; lateral to the
/// right, as x) and yaw rate (rad/s, counter-clockwise).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    pub forward: f64,
    pub lateral: f64,
    pub vertical: f64,
    pub yaw_rate: f64,
}

/// Frames turning faster than this (rad/s) form the turning frames' tables.
pub const TURNING_YAW_RATE: f64 = 0.1;

impl Motion {
    pub fn turning(&self) -> bool {
        self.yaw_rate.abs() > TURNING_YAW_RATE
    }
}

pub fn to_csv(motion: &[Motion]) -> String {
    let mut out = format!("{HEADER}\n");
    for (i, m) in motion.iter().enumerate() {
        out.push_str(&format!("{i},{:.6},{:.6},{:.6},{:.6}\n", m.forward, m.lateral, m.vertical, m.yaw_rate));
    }
    out
}

/// `root/motion.csv` by frame; empty where there is none.
pub fn read(root: &Path) -> Result<BTreeMap<u32, Motion>> {
    let columns = ["forward", "lateral", "vertical", "yaw_rate"];
    let Some(rows) = super::frame_table::read(&root.join(FILE), &columns, HEADER)? else {
        return Ok(BTreeMap::new());
    };
    rows.into_iter()
        .map(|(frame, r)| {
            let m = Motion {
                forward: r.number(0, columns[0])?,
                lateral: r.number(1, columns[1])?,
                vertical: r.number(2, columns[2])?,
                yaw_rate: r.number(3, columns[3])?,
            };
            Ok((frame, m))
        })
        .collect()
}
