//! Which (current, previous) frame pairs a split offers, and why the others were dropped.

use super::{Dataset, Split};
use serde::{Deserialize, Serialize};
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
pub const NO_PREDICTION: &str = "without EVE predictions for t, t-a and t-2a in the split";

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

/// Which frames the velocity pass predicts, and so which frames MOS can use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum VelocityFrames {
    /// The reference's rule: frame t when its pair (t, t − a) passes the EVE filter (same
    /// split, more than `min_static` static points in both frames).
    #[default]
    Reference,
    /// Every frame with frame t − a in its split, labelled or not, as at deployment.
    All,
}

/// The (t, t − a) pairs of a split whose current frame's speed the velocity pass predicts.
pub fn velocity_frames(
    ds: &Dataset,
    split: Split,
    interval: u32,
    min_static: usize,
    rule: VelocityFrames,
) -> Vec<(u32, u32)> {
    match rule {
        VelocityFrames::Reference => eve_pairs(ds, split, interval, min_static, false).pairs,
        VelocityFrames::All => {
            let members: HashSet<u32> = ds.split(split).iter().copied().collect();
            ds.split(split)
                .iter()
                .filter_map(|&t| t.checked_sub(interval).filter(|p| members.contains(p)).map(|p| (t, p)))
                .collect()
        }
    }
}

/// MOS pairs: the EVE pairs whose frames t, t − a and t − 2a all have a predicted speed
/// and all lie in the split.
pub fn mos_pairs(
    ds: &Dataset,
    split: Split,
    interval: u32,
    min_static: usize,
    predicted: &dyn Fn(u32) -> bool,
) -> Pairs {
    let members: HashSet<u32> = ds.split(split).iter().copied().collect();
    let mut out = eve_pairs(ds, split, interval, min_static, false);
    let before = std::mem::take(&mut out.pairs);
    for (t, prev) in before {
        let older = prev.checked_sub(interval).filter(|o| members.contains(o));
        if predicted(t) && predicted(prev) && older.is_some_and(predicted) {
            out.pairs.push((t, prev));
        } else {
            out.drop(NO_PREDICTION);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{Frame, LayoutMeta};
    use std::collections::BTreeMap;

    /// Frames 0..30 in train, 30..40 in val; every frame has 10 static points except
    /// frame 12, which has 3.
    fn dataset() -> Dataset {
        let frame = |n: u32| {
            let statics = if n == 12 { 3 } else { 10 };
            let labels: Vec<u8> = (0..12).map(|i| (i >= statics) as u8).collect();
            Frame { number: n, points: vec![[1.0, 10.0, 0.0, -1.0]; 12], labels: Some(labels), ego_speed: Some(1.0) }
        };
        let frames = (0..40).map(|n| (n, frame(n))).collect();
        let mut splits = BTreeMap::new();
        splits.insert(Split::Train, (0..30).collect());
        splits.insert(Split::Val, (30..40).collect());
        splits.insert(Split::Test, vec![]);
        Dataset {
            root: "<memory>".into(),
            meta: LayoutMeta::default(),
            frames,
            splits,
            categories: Default::default(),
            motion: Default::default(),
            origins: Default::default(),
        }
    }

    fn predicted(ds: &Dataset, rule: VelocityFrames) -> HashSet<u32> {
        Split::ALL.iter().flat_map(|&s| velocity_frames(ds, s, 2, 5, rule)).map(|(t, _)| t).collect()
    }

    #[test]
    fn the_reference_predicts_only_frames_whose_pair_passes_the_eve_filter() {
        let ds = dataset();
        let reference = predicted(&ds, VelocityFrames::Reference);
        let all = predicted(&ds, VelocityFrames::All);
        // Train 2..30 and val 32..40 have t-2 in their split; 12 and 14 pair with frame 12.
        assert_eq!(all.len(), 28 + 8);
        assert_eq!(reference.len(), 28 + 8 - 2);
        assert!(!reference.contains(&12) && !reference.contains(&14) && all.contains(&12) && all.contains(&14));
    }

    #[test]
    fn mos_pairs_need_predictions_for_t_t_minus_a_and_t_minus_2a_in_one_split() {
        let ds = dataset();
        let mos = |split, rule| {
            let p = predicted(&ds, rule);
            mos_pairs(&ds, split, 2, 5, &|f| p.contains(&f)).pairs.iter().map(|x| x.0).collect::<Vec<u32>>()
        };
        let train = mos(Split::Train, VelocityFrames::Reference);
        // t needs t, t-2 and t-4 predicted (2 is the first predicted frame, so t >= 6), less
        // every t whose t, t-2 or t-4 is 12 or 14.
        let want: Vec<u32> = (6..30).filter(|t| ![12, 14, 16, 18].contains(t)).collect();
        assert_eq!(train, want);
        // Frame 14 is an EVE pair's current frame with 10 static points; with `all` it is
        // predicted, but (14, 12) still fails the EVE filter, so only 16 and 18 come back.
        let all = mos(Split::Train, VelocityFrames::All);
        assert_eq!(all, (6..30).filter(|t| ![12, 14].contains(t)).collect::<Vec<u32>>());
        // Val starts at 30; its first predicted frame is 32 (30 and 31 would pair with train
        // frames), so its first MOS frame is 36.
        assert_eq!(mos(Split::Val, VelocityFrames::Reference), (36..40).collect::<Vec<u32>>());
    }
}
