//! Frame difficulty categories, written per frame to a dataset's optional `frames.csv`
//! (the synthetic generator writes one), so that evaluation can report every metric per
//! category as well as overall.

use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// How hard a frame is for an ego-velocity estimate from Doppler.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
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

/// The `frame` and `category` columns of `root/frames.csv`; empty where there is none.
pub fn read(root: &Path) -> Result<BTreeMap<u32, Category>> {
    let path = root.join(FILE);
    if !path.exists() {
        return Ok(BTreeMap::new());
    }
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines().enumerate();
    let header: Vec<&str> = lines.next().map_or(vec![], |(_, h)| h.split(',').map(str::trim).collect());
    let column = |name: &str| {
        header.iter().position(|h| *h == name).with_context(|| {
            format!("{}:1: no `{name}` column (the header names the columns, e.g. `{HEADER}`)", path.display())
        })
    };
    let (fc, cc) = (column("frame")?, column("category")?);
    let mut out = BTreeMap::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let at = format!("{}:{}", path.display(), i + 1);
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let (Some(f), Some(c)) = (fields.get(fc), fields.get(cc)) else {
            bail!("{at}: {} fields, the header has {}", fields.len(), header.len());
        };
        let frame: u32 = f.parse().with_context(|| format!("{at}: frame `{f}` is not a frame number"))?;
        let Some(category) = Category::ALL.into_iter().find(|k| k.name() == *c) else {
            bail!("{at}: category `{c}`: expected normal, moving-dominated or sparse");
        };
        if out.insert(frame, category).is_some() {
            bail!("{at}: frame {frame} is listed again");
        }
    }
    Ok(out)
}
