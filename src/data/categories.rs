//! Frame difficulty categories, written per frame to a dataset's optional `frames.csv`
//! (the synthetic generator writes one), so that evaluation can report every metric per
//! category as well as overall.

use anyhow::{bail, Result};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// How hard a frame is for an ego-velocity estimate from Doppler.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Category {
    /// The static world is the largest set of points with one consistent Doppler motion.
    Normal,
    /// Moving points form a larger consistent set than the static world: a consensus
    /// method locks onto the moving objects.
    MovingDominated,
    /// Few static points: a bridge, an empty wide road, open water.
    Sparse,
}

impl Category {
    pub const ALL: [Category; 3] = [Category::Normal, Category::MovingDominated, Category::Sparse];

    pub fn name(self) -> &'static str {
        match self {
            Category::Normal => "normal",
            Category::MovingDominated => "moving-dominated",
            Category::Sparse => "sparse",
        }
    }
}

impl std::fmt::Display for Category {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

pub const FILE: &str = "frames.csv";
const HEADER: &str = "frame,category,points,static_set,largest_moving_set,occluded";

/// One row of `frames.csv`: the category and the counts it was decided from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameNote {
    pub frame: u32,
    pub category: Category,
    pub points: usize,
    /// Points consistent (within the tolerance) with the true ego motion.
    pub static_set: usize,
    /// The most points consistent with any one moving object's relative motion.
    pub largest_moving_set: usize,
    /// Scatterers in view hidden by a solid body.
    pub occluded: usize,
}

pub fn to_csv(notes: &[FrameNote]) -> String {
    let mut out = format!("{HEADER}\n");
    for n in notes {
        let _ = writeln!(
            out,
            "{},{},{},{},{},{}",
            n.frame, n.category, n.points, n.static_set, n.largest_moving_set, n.occluded
        );
    }
    out
}

/// The `category` column of `root/frames.csv` by frame; empty where there is none.
pub fn read(root: &Path) -> Result<BTreeMap<u32, Category>> {
    let Some(rows) = super::frame_table::read(&root.join(FILE), &["category"], HEADER)? else {
        return Ok(BTreeMap::new());
    };
    rows.into_iter()
        .map(|(frame, r)| {
            let c = &r.values[0];
            match Category::ALL.into_iter().find(|k| k.name() == c) {
                Some(category) => Ok((frame, category)),
                None => bail!("{}: category `{c}`: expected normal, moving-dominated or sparse", r.at),
            }
        })
        .collect()
}
