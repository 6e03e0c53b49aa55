//! Which (current, previous) frame pairs a split offers, and why the others were dropped.

use super::{Dataset, Split};
use std::collections::{BTreeMap, HashSet};

/// Frame pairs (t, t − a) of one split, with the count of every documented filter.
#[derive(Debug, Clone, Default)]
pub struct Pairs {
    pub pairs: Vec<(u32, u32)>,
    pub dropped: BTreeMap<&'static str, usize>,
}

impl Pairs {
    /// "12 no previous frame in the split, 3 too few static points" for logs.
    pub fn dropped_summary(&self) -> String {
        if self.dropped.is_empty() {
            return "none".into();
        }
        self.dropped.iter().map(|(k, v)| format!("{v} {k}")).collect::<Vec<_>>().join(", ")
    }

    fn drop(&mut self, why: &'static str) {
        *self.dropped.entry(why).or_insert(0) += 1;
    }
}

pub const NO_PREVIOUS: &str = "without frame t-a in the split";
pub const FEW_STATIC: &str = "with 5 or fewer static points in t or t-a";
pub const NO_SPEED: &str = "without ego speed";
pub const NO_PREDICTION: &str = "without EVE predictions for t, t-a and t-2a";

/// The reference's rule: both frames in the same split and each with more than
/// `min_static` static points. `require_speed` also drops pairs whose current frame has no
/// ego speed (EVE training needs it).
pub fn eve_pairs(ds: &Dataset, split: Split, interval: u32, min_static: usize, require_speed: bool) -> Pairs {
    let members: HashSet<u32> = ds.split(split).iter().copied().collect();
    let mut out = Pairs::default();
    for &t in ds.split(split) {
        let Some(prev) = t.checked_sub(interval).filter(|p| members.contains(p)) else {
            out.drop(NO_PREVIOUS);
            continue;
        };
        let (cur, old) = (&ds.frames[&t], &ds.frames[&prev]);
        if cur.static_points() <= min_static || old.static_points() <= min_static {
            out.drop(FEW_STATIC);
        } else if require_speed && cur.ego_speed.is_none() {
            out.drop(NO_SPEED);
        } else {
            out.pairs.push((t, prev));
        }
    }
    out
}

/// Frames of a split whose speed can be predicted: those with frame t − a in the split.
/// No label filter applies, as at deployment.
pub fn predictable_frames(ds: &Dataset, split: Split, interval: u32) -> Vec<(u32, u32)> {
    let members: HashSet<u32> = ds.split(split).iter().copied().collect();
    ds.split(split)
        .iter()
        .filter_map(|&t| t.checked_sub(interval).filter(|p| members.contains(p)).map(|p| (t, p)))
        .collect()
}

/// MOS pairs: the EVE pairs whose frames t, t − a and t − 2a all have a predicted speed.
pub fn mos_pairs(
    ds: &Dataset,
    split: Split,
    interval: u32,
    min_static: usize,
    predicted: &dyn Fn(u32) -> bool,
) -> Pairs {
    let mut out = eve_pairs(ds, split, interval, min_static, false);
    let before = std::mem::take(&mut out.pairs);
    for (t, prev) in before {
        let older = prev.checked_sub(interval);
        if predicted(t) && predicted(prev) && older.is_some_and(predicted) {
            out.pairs.push((t, prev));
        } else {
            out.drop(NO_PREDICTION);
        }
    }
    out
}
