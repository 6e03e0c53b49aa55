//! Each MOS row's errors by the origin of the points (`origins.csv`): the false moving
//! calls on the static world, slow objects, ghosts, clutter and spurious points, and the
//! movers missed, split by whether a threshold on |v'| with the sensor's true velocity
//! could see them (|v'| above `baselines.mos_threshold`) or not. Where the learned MOS
//! stands against the threshold is then a matter of which points it gets right.

use super::method::{MethodId, MosRows, Scored};
use super::samples::RawSample;
use crate::data::origins::Origin;
use crate::data::Dataset;
use crate::egomotion::Doppler;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};

/// Points of one kind and how many of them a row gets wrong.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Count {
    pub points: usize,
    pub wrong: usize,
}

impl Count {
    fn add(&mut self, wrong: bool) {
        self.points += 1;
        self.wrong += wrong as usize;
    }

    /// The share wrong; NaN where there is no point.
    pub fn share(&self) -> f64 {
        if self.points == 0 {
            f64::NAN
        } else {
            self.wrong as f64 / self.points as f64
        }
    }
}

/// One MOS row's errors by origin.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct OriginErrors {
    pub id: MethodId,
    pub method: String,
    /// Points labelled static, by origin (every origin but `Mover`): wrong = called moving.
    pub false_moving: BTreeMap<Origin, Count>,
    /// Movers whose |v'| with the true velocity is at most the threshold: wrong = missed.
    pub movers_below: Count,
    /// Movers above it: wrong = missed.
    pub movers_above: Count,
    /// The points scored that were not found in their frame (none but for a sample
    /// drawn with augmentation), or whose frame has no origins or true motion.
    pub unmatched: usize,
}

/// The table, where the dataset records each point's origin and the sensor's true motion
/// (the synthetic data does); none otherwise.
pub fn table(
    ds: &Dataset,
    samples: &[RawSample],
    mos: &[MosRows],
    threshold: f64,
    doppler: Doppler,
) -> Option<Vec<OriginErrors>> {
    if ds.origins.is_empty() || ds.motion.is_empty() {
        return None;
    }
    let by_frame: HashMap<u32, &RawSample> = samples.iter().map(|x| (x.frame, x)).collect();
    // Each frame's |v'| with the true velocity, computed once for every row.
    let mut true_speed: HashMap<u32, Vec<f32>> = HashMap::new();
    let mut out = Vec::new();
    for m in mos {
        let mut e = OriginErrors {
            id: m.id,
            method: m.name.clone(),
            false_moving: BTreeMap::new(),
            movers_below: Count::default(),
            movers_above: Count::default(),
            unmatched: 0,
        };
        for (frame, predicted, _) in &m.rows {
            let (Some(origins), Some(motion), Some(f)) =
                (ds.origins.get(frame), ds.motion.get(frame), ds.frames.get(frame))
            else {
                e.unmatched += predicted.len();
                continue;
            };
            let v = true_speed
                .entry(*frame)
                .or_insert_with(|| doppler.compensated_planar(&f.points, [motion.lateral, motion.forward]));
            let identity: Vec<usize>;
            let index: Option<&[usize]> = match m.scored {
                Scored::Frame => {
                    identity = (0..f.points.len()).collect();
                    Some(&identity)
                }
                Scored::Sampled => by_frame.get(frame).and_then(|x| x.index.as_deref()),
            };
            let Some(index) = index.filter(|i| i.len() == predicted.len()) else {
                e.unmatched += predicted.len();
                continue;
            };
            for (&i, &p) in index.iter().zip(predicted) {
                match origins[i] {
                    Origin::Mover if (v[i].abs() as f64) <= threshold => e.movers_below.add(p == 0),
                    Origin::Mover => e.movers_above.add(p == 0),
                    o => e.false_moving.entry(o).or_default().add(p == 1),
                }
            }
        }
        out.push(e);
    }
    Some(out)
}

/// The static origins in the table's order.
pub const STATIC: [Origin; 5] = [Origin::World, Origin::Slow, Origin::Ghost, Origin::Clutter, Origin::Spurious];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::motion::Motion;
    use crate::data::{Frame, LayoutMeta};

    /// A hand-built frame, the sensor still: a wall point, a ghost and a spurious point
    /// (both with Doppler), a fast mover and a crossing one (no radial speed).
    #[test]
    fn each_point_is_counted_under_its_origin() {
        let points = vec![
            [0.0, 10.0, 0.0, 0.0],
            [5.0, 10.0, 0.0, 3.0],
            [0.0, 5.0, 0.0, -4.0],
            [0.0, 20.0, 0.0, 5.0],
            [2.0, 8.0, 0.0, 0.1],
        ];
        let origins = vec![Origin::World, Origin::Ghost, Origin::Spurious, Origin::Mover, Origin::Mover];
        let frame =
            Frame { number: 7, points: points.clone(), labels: Some(vec![0, 0, 0, 1, 1]), ego_speed: Some(0.0) };
        let still = Motion { forward: 0.0, lateral: 0.0, vertical: 0.0, yaw_rate: 0.0 };
        let ds = Dataset {
            root: "<memory>".into(),
            meta: LayoutMeta::default(),
            frames: [(7, frame)].into(),
            splits: Default::default(),
            categories: Default::default(),
            motion: [(7, still)].into(),
            origins: [(7, origins)].into(),
        };
        // The threshold's calls on every point: the ghost and the spurious point moving,
        // the crossing mover static. A sampled row sees points 3, 1 and 1 again.
        let threshold = MosRows {
            id: MethodId::ThresholdTrueVelocity,
            name: "threshold".into(),
            rows: vec![(7, vec![0, 1, 1, 1, 0], vec![0, 0, 0, 1, 1])],
            scored: Scored::Frame,
        };
        let sample = RawSample {
            frame: 7,
            full: points.clone(),
            cur: vec![points[3], points[1], points[1]],
            prev: vec![],
            speed: 0.0,
            seg: vec![1, 0, 0],
            index: Some(vec![3, 1, 1]),
            seed: 0,
        };
        let sampled = MosRows {
            id: MethodId::LearnedMos,
            name: "learned".into(),
            rows: vec![(7, vec![1, 0, 1], vec![1, 0, 0])],
            scored: Scored::Sampled,
        };
        let t = table(&ds, &[sample], &[threshold, sampled], 0.6, Doppler::Radial).unwrap();
        let c = |points, wrong| Count { points, wrong };
        assert_eq!(t[0].false_moving[&Origin::World], c(1, 0));
        assert_eq!(t[0].false_moving[&Origin::Ghost], c(1, 1));
        assert_eq!(t[0].false_moving[&Origin::Spurious], c(1, 1));
        assert_eq!((t[0].movers_below, t[0].movers_above), (c(1, 1), c(1, 0)));
        assert_eq!(t[1].false_moving[&Origin::Ghost], c(2, 1));
        assert_eq!((t[1].movers_below, t[1].movers_above, t[1].unmatched), (c(0, 0), c(1, 0), 0));
        // Without origins there is no table.
        let bare = Dataset { origins: Default::default(), ..ds };
        assert!(table(&bare, &[], &[], 0.6, Doppler::Radial).is_none());
    }
}
