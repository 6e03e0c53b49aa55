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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_file_reads_back_and_a_bad_value_names_its_line() {
        let dir = std::env::temp_dir().join(format!("radarmoseve-motion-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let m = [
            Motion { forward: 10.0, lateral: -0.25, vertical: 0.0, yaw_rate: 0.2 },
            Motion { forward: 9.5, lateral: 0.0, vertical: 0.0, yaw_rate: 0.0 },
        ];
        std::fs::write(dir.join(FILE), to_csv(&m)).unwrap();
        let read = read(&dir).unwrap();
        assert_eq!(read.values().copied().collect::<Vec<_>>(), m);
        assert!(read[&0].turning() && !read[&1].turning());
        std::fs::write(dir.join(FILE), format!("{HEADER}\n0,10,0,0,0\n1,10,nan,0,0\n")).unwrap();
        let e = super::read(&dir).unwrap_err().to_string();
        assert!(e.contains("motion.csv:3") && e.contains("lateral `nan`"), "{e}");
        std::fs::write(dir.join(FILE), "frame,forward\n0,1\n").unwrap();
        let e = super::read(&dir).unwrap_err().to_string();
        assert!(e.contains("motion.csv:1") && e.contains("no `lateral` column"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
