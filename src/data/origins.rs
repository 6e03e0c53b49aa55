//! Where each point of a frame came from, in a dataset's optional `origins.csv` (the
//! synthetic generator writes one beside the labels): the static world, a mover, a
//! multipath ghost, clutter. The labels say what a LiDAR-based labelling says; the origin
//! says why a point that a threshold on |v'| gets wrong is there, for `evaluate`'s table
//! of errors by origin. One row a frame, one letter a point, in the points file's order.

use anyhow::Result;
use std::collections::BTreeMap;
use std::path::Path;

pub const FILE: &str = "origins.csv";
const HEADER: &str = "frame,origins";

/// What a point is a return of. Where a resolution cell merged several returns, the first
/// one's (the one whose point the cell keeps).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Origin {
    /// A still object: buildings, poles, parked cars, buoys, the quay. Labelled static.
    World,
    /// An object moving at or above the labelling speed. Labelled moving.
    Mover,
    /// An object moving below the labelling speed (a pedestrian starting, a drifting
    /// boat). Labelled static, though its Doppler may say otherwise.
    Slow,
    /// A mover's echo bounced off a wall: behind the wall, with the mover's Doppler.
    /// Labelled static (a LiDAR sees nothing there).
    Ghost,
    /// Ground or wave returns, with the static world's Doppler (waves add their own).
    /// Labelled static.
    Clutter,
    /// Spurious detections with a random Doppler. Labelled static.
    Spurious,
}

impl Origin {
    pub const ALL: [Origin; 6] =
        [Origin::World, Origin::Mover, Origin::Slow, Origin::Ghost, Origin::Clutter, Origin::Spurious];

    /// The letter of the file.
    pub fn letter(self) -> char {
        match self {
            Origin::World => 'w',
            Origin::Mover => 'm',
            Origin::Slow => 's',
            Origin::Ghost => 'g',
            Origin::Clutter => 'c',
            Origin::Spurious => 'n',
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Origin::World => "static world",
            Origin::Mover => "mover",
            Origin::Slow => "slow object",
            Origin::Ghost => "ghost",
            Origin::Clutter => "clutter",
            Origin::Spurious => "spurious",
        }
    }

    fn of_letter(c: char) -> Option<Origin> {
        Origin::ALL.into_iter().find(|o| o.letter() == c)
    }
}

/// Each frame's points' origins, by frame.
pub type ByFrame = BTreeMap<u32, Vec<Origin>>;

/// The file's text: a row per frame, its points' letters in order.
pub fn to_csv<'a>(frames: impl IntoIterator<Item = (u32, &'a [Origin])>) -> String {
    let mut out = format!("{HEADER}\n");
    for (frame, origins) in frames {
        out.push_str(&format!("{frame},{}\n", origins.iter().map(|o| o.letter()).collect::<String>()));
    }
    out
}

/// `root/origins.csv` by frame (a frame in no split list is left out; `points` gives each
/// listed frame's point count), empty where there is no file; and the rows whose count of
/// letters is not their frame's points (a points file edited since the file was written),
/// as "file:line", left out: the origins only explain errors, and a frame without them is
/// still a frame. A letter that is no origin is an error that names the file and line.
pub fn read(root: &Path, points: &dyn Fn(u32) -> Option<usize>) -> Result<(ByFrame, Vec<String>)> {
    let path = root.join(FILE);
    let Some(rows) = super::frame_table::read(&path, &["origins"], HEADER)? else {
        return Ok((BTreeMap::new(), Vec::new()));
    };
    let (mut out, mut mismatched) = (BTreeMap::new(), Vec::new());
    for (frame, row) in rows {
        let Some(n) = points(frame) else { continue };
        let letters = &row.values[0];
        let origins = letters
            .chars()
            .map(|c| {
                Origin::of_letter(c).ok_or_else(|| {
                    let known: String = Origin::ALL.iter().map(|o| format!(" {} ({})", o.letter(), o.name())).collect();
                    anyhow::anyhow!("{}: `{c}` is not an origin; the letters are{known}", row.at)
                })
            })
            .collect::<Result<Vec<Origin>>>()?;
        if origins.len() == n {
            out.insert(frame, origins);
        } else {
            mismatched.push(row.at.clone());
        }
    }
    Ok((out, mismatched))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_file_reads_back_and_a_row_that_no_longer_fits_is_left_out_by_line() {
        let dir = std::env::temp_dir().join(format!("radarmoseve-origins-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let a = [Origin::World, Origin::Mover, Origin::Ghost];
        let b = [Origin::Clutter, Origin::Spurious, Origin::Slow];
        std::fs::write(dir.join(FILE), to_csv([(0, &a[..]), (1, &b[..])])).unwrap();
        let sizes = |f: u32| (f < 2).then_some(3);
        let (read_back, mismatched) = read(&dir, &sizes).unwrap();
        assert_eq!((read_back[&0].as_slice(), read_back[&1].as_slice(), mismatched.len()), (&a[..], &b[..], 0));
        // A frame in no split list is left out; a row of the wrong length is left out and named.
        assert_eq!(read(&dir, &|f| (f == 1).then_some(3)).unwrap().0.len(), 1);
        let (kept, mismatched) = read(&dir, &|f| Some(if f == 0 { 4 } else { 3 })).unwrap();
        assert_eq!(kept.keys().copied().collect::<Vec<_>>(), vec![1]);
        assert!(mismatched.len() == 1 && mismatched[0].ends_with("origins.csv:2"), "{mismatched:?}");
        std::fs::write(dir.join(FILE), format!("{HEADER}\n0,wmx\n")).unwrap();
        let e = read(&dir, &sizes).unwrap_err().to_string();
        assert!(e.contains("origins.csv:2") && e.contains("`x` is not an origin") && e.contains("g (ghost)"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
