//! The learned model chooses, geometry measures. A frame's candidates are its consistent
//! sets of Doppler measurements (sequential full-frame RANSAC: the best-supported set,
//! refitted by least squares, then the best of the points left, and so on), and the
//! network's own estimate as one more. A conditional logit over each candidate's geometric
//! features picks one; the estimate is the chosen candidate's own fit. Where one of the
//! sets is the static world, its refit is as exact as RANSAC's; where none is (a convoy
//! outnumbers the world, or sea clutter spreads every set), the network's estimate can
//! win. σ is the chosen fit's, widened by how much the scorer hesitated: where two
//! candidates score close, σ covers both.

use super::ransac::{ransac_adaptive, Adaptive, EgoFit};
use serde::{Deserialize, Serialize};

/// How the consistent sets are found: RANSAC's settings (its threshold is a set's
/// inlier band), the most sets a frame gives, and the fewest points a set may hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sets {
    pub ransac: Adaptive,
    pub max_sets: usize,
    pub min_points: usize,
}

/// The network's estimate of a frame: (lateral, forward) velocity and the forward σ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    pub velocity: [f64; 2],
    pub sigma: f64,
}

/// What the scorer sees of a candidate, each scaled to about unit size: its share of the
/// frame's points, its size against the largest set's, whether it is the largest, the
/// spread and span of its azimuths (rad), how compact it is (mean distance to its centroid
/// / 50 m), its mean range (/ 50 m), its height spread (/ 5 m), its forward and lateral
/// speed (/ 10 m/s), its mean residual (/ the inlier band), the share of the whole frame
/// its velocity explains, its forward speed's distance to the network's estimate
/// (log(1 + |Δ| / 0.3 m/s)), and whether it is the network's estimate.
pub const FEATURES: usize = 14;

/// The scale (m/s) of the distance to the network's estimate: an error a robot notices.
const DISTANCE_SCALE: f64 = 0.3;

#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// (lateral, forward) m/s.
    pub velocity: [f64; 2],
    /// Its forward σ: the least-squares refit's, or the network's.
    pub sigma: f64,
    pub from_network: bool,
    pub features: [f64; FEATURES],
}

/// The consistent sets of `points` (v in the XY plane), largest first as RANSAC finds
/// them, each with its refit and the indices of its points: until `max_sets`, or until
/// the best set of the points left holds fewer than `min_points`.
pub fn consistent_sets(points: &[[f32; 4]], sets: &Sets, seed: u64) -> Vec<(EgoFit, Vec<usize>)> {
    let band = sets.ransac.threshold;
    let mut left: Vec<usize> = (0..points.len()).collect();
    let mut found = Vec::new();
    while found.len() < sets.max_sets && left.len() >= sets.min_points {
        let remaining: Vec<[f32; 4]> = left.iter().map(|&i| points[i]).collect();
        let Some(fit) = ransac_adaptive(&remaining, &sets.ransac, seed.wrapping_add(found.len() as u64)) else {
            break;
        };
        let (members, rest): (Vec<usize>, Vec<usize>) =
            left.iter().partition(|&&i| fit.residual(&points[i]).is_some_and(|r| r.abs() < band));
        if members.len() < sets.min_points {
            break;
        }
        found.push((fit, members));
        left = rest;
    }
    found
}

/// The candidates of a frame: its consistent sets, then the network's estimate where
/// there is one. Empty where no set has `min_points` points and there is no estimate.
pub fn candidates(points: &[[f32; 4]], prior: Option<Prior>, sets: &Sets, seed: u64) -> Vec<Candidate> {
    let band = sets.ransac.threshold;
    let found = consistent_sets(points, sets, seed);
    let largest = found.iter().map(|(_, m)| m.len()).max().unwrap_or(0);
    let frame = Frame { points, band, largest, prior };
    let mut out: Vec<Candidate> = found
        .iter()
        .map(|(fit, members)| Candidate {
            velocity: fit.velocity,
            sigma: fit.sigma,
            from_network: false,
            features: frame.features(fit.velocity, members, false),
        })
        .collect();
    if let Some(p) = prior {
        let explained: Vec<usize> = (0..points.len()).filter(|&i| frame.explains(p.velocity, i)).collect();
        out.push(Candidate {
            velocity: p.velocity,
            sigma: p.sigma,
            from_network: true,
            features: frame.features(p.velocity, &explained, true),
        });
    }
    out
}

/// What every candidate of one frame is measured against.
struct Frame<'a> {
    points: &'a [[f32; 4]],
    band: f64,
    largest: usize,
    prior: Option<Prior>,
}

impl Frame<'_> {
    fn residual(&self, v: [f64; 2], i: usize) -> Option<f64> {
        EgoFit { velocity: v, inliers: 0, sigma: 0.0 }.residual(&self.points[i])
    }

    fn explains(&self, v: [f64; 2], i: usize) -> bool {
        self.residual(v, i).is_some_and(|r| r.abs() < self.band)
    }

    fn features(&self, v: [f64; 2], members: &[usize], from_network: bool) -> [f64; FEATURES] {
        let n = self.points.len().max(1) as f64;
        let m = members.len();
        let of = |f: &dyn Fn(&[f32; 4]) -> f64| members.iter().map(|&i| f(&self.points[i])).collect::<Vec<f64>>();
        let azimuth = of(&|p| (p[0] as f64).atan2(p[1] as f64));
        let (x, y) = (of(&|p| p[0] as f64), of(&|p| p[1] as f64));
        let (cx, cy) = (mean(&x), mean(&y));
        let compact = x.iter().zip(&y).map(|(a, b)| (a - cx).hypot(b - cy)).collect::<Vec<f64>>();
        let range = of(&|p| (p[0] as f64).hypot(p[1] as f64));
        let residual = members.iter().filter_map(|&i| self.residual(v, i)).map(f64::abs).collect::<Vec<f64>>();
        let span = azimuth.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - azimuth.iter().copied().fold(f64::INFINITY, f64::min);
        let support = (0..self.points.len()).filter(|&i| self.explains(v, i)).count() as f64 / n;
        // In m/s, not in the network's σ: that σ is fitted on the training frames, where the
        // network is right more often than on frames it has never seen.
        let distance = self.prior.map_or(0.0, |p| (1.0 + (v[1] - p.velocity[1]).abs() / DISTANCE_SCALE).ln());
        [
            m as f64 / n,
            m as f64 / self.largest.max(1) as f64,
            (!from_network && m == self.largest) as u8 as f64,
            spread(&azimuth),
            if m > 0 { span } else { 0.0 },
            mean(&compact) / 50.0,
            mean(&range) / 50.0,
            spread(&of(&|p| p[2] as f64)) / 5.0,
            v[1] / 10.0,
            v[0] / 10.0,
            mean(&residual) / self.band,
            support,
            distance,
            from_network as u8 as f64,
        ]
    }
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

fn spread(v: &[f64]) -> f64 {
    let m = mean(v);
    mean(&v.iter().map(|x| (x - m).powi(2)).collect::<Vec<f64>>()).sqrt()
}

/// A conditional logit over candidates: score w · (f − mean) / scale, the choice a softmax
/// over a frame's scores. Trained on frames whose right candidate is known, as a JSON
/// file it is a few dozen numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scorer {
    pub mean: Vec<f64>,
    pub scale: Vec<f64>,
    pub weights: Vec<f64>,
    /// σ's calibration factor, chosen on the validation split (1 leaves it as computed).
    pub sigma_scale: f64,
}

/// A frame's choice: the chosen candidate's velocity, σ widened by the scorer's
/// hesitation (not yet scaled), and the probability of each candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Selection {
    pub velocity: [f64; 2],
    pub sigma: f64,
    pub chosen: usize,
    pub probabilities: Vec<f64>,
}

/// Full-batch gradient steps of the training: the loss is convex, so enough steps at a
/// fixed rate reach its minimum whatever the start, and the result is deterministic.
const STEPS: usize = 400;
const RATE: f64 = 0.5;

impl Scorer {
    /// The weights that maximise the mean log probability of each frame's `target`
    /// candidate, less `l2` · |w|², over features standardised on these frames.
    pub fn fit(frames: &[(Vec<Candidate>, usize)], l2: f64) -> Scorer {
        let all: Vec<&[f64; FEATURES]> = frames.iter().flat_map(|(c, _)| c.iter().map(|c| &c.features)).collect();
        let column = |j: usize| all.iter().map(|f| f[j]).collect::<Vec<f64>>();
        let mean_: Vec<f64> = (0..FEATURES).map(|j| mean(&column(j))).collect();
        let scale: Vec<f64> = (0..FEATURES).map(|j| spread(&column(j)).max(1e-6)).collect();
        let mut s = Scorer { mean: mean_, scale, weights: vec![0.0; FEATURES], sigma_scale: 1.0 };
        let used: Vec<&(Vec<Candidate>, usize)> = frames.iter().filter(|(c, _)| c.len() > 1).collect();
        if used.is_empty() {
            return s;
        }
        for _ in 0..STEPS {
            let mut grad: Vec<f64> = s.weights.iter().map(|w| 2.0 * l2 * w).collect();
            for (c, target) in &used {
                let p = s.probabilities(c);
                for (k, cand) in c.iter().enumerate() {
                    let z = s.standardised(&cand.features);
                    let g = p[k] - (k == *target) as u8 as f64;
                    for j in 0..FEATURES {
                        grad[j] += g * z[j] / used.len() as f64;
                    }
                }
            }
            for (w, g) in s.weights.iter_mut().zip(&grad) {
                *w -= RATE * g;
            }
        }
        s
    }

    fn standardised(&self, f: &[f64; FEATURES]) -> [f64; FEATURES] {
        std::array::from_fn(|j| (f[j] - self.mean[j]) / self.scale[j])
    }

    /// The softmax of the candidates' scores.
    pub fn probabilities(&self, candidates: &[Candidate]) -> Vec<f64> {
        let scores: Vec<f64> = candidates
            .iter()
            .map(|c| self.standardised(&c.features).iter().zip(&self.weights).map(|(z, w)| z * w).sum())
            .collect();
        let top = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let e: Vec<f64> = scores.iter().map(|s| (s - top).exp()).collect();
        let sum: f64 = e.iter().sum();
        e.iter().map(|x| x / sum).collect()
    }

    /// The most probable candidate, with σ² its own σ² plus the probability-weighted
    /// squared distance of every candidate's forward speed from it; none without candidates.
    pub fn choose(&self, candidates: &[Candidate]) -> Option<Selection> {
        let p = self.probabilities(candidates);
        let chosen = (0..candidates.len()).max_by(|&a, &b| p[a].total_cmp(&p[b]))?;
        let c = &candidates[chosen];
        let hesitation: f64 = candidates.iter().zip(&p).map(|(o, q)| q * (o.velocity[1] - c.velocity[1]).powi(2)).sum();
        let sigma = (c.sigma.powi(2) + hesitation).sqrt();
        Some(Selection { velocity: c.velocity, sigma, chosen, probabilities: p })
    }
}

/// The candidate nearest the true forward speed: what training teaches the scorer to pick.
pub fn nearest(candidates: &[Candidate], truth: f64) -> Option<usize> {
    (0..candidates.len()).min_by(|&a, &b| {
        (candidates[a].velocity[1] - truth).abs().total_cmp(&(candidates[b].velocity[1] - truth).abs())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const SETS: Sets = Sets {
        ransac: Adaptive { threshold: 0.15, confidence: 0.9999, max_iterations: 2000 },
        max_sets: 4,
        min_points: 5,
    };

    /// `n` points over ±57° at `range` whose Doppler is what a sensor moving forward at
    /// `speed` sees of static points.
    fn points(n: usize, speed: f64, range: f64) -> Vec<[f32; 4]> {
        (0..n)
            .map(|i| {
                let a = -1.0 + 2.0 * i as f64 / n as f64;
                [(range * a.sin()) as f32, (range * a.cos()) as f32, 0.0, (-speed * a.cos()) as f32]
            })
            .collect()
    }

    #[test]
    fn two_consistent_sets_give_two_candidates_with_their_own_refits() {
        let mut frame = points(40, 9.0, 20.0);
        // A convoy driving 8.5 m/s beside and ahead of the sensor: consistent with 0.5 m/s.
        frame.extend(points(25, 0.5, 30.0));
        let sets = consistent_sets(&frame, &SETS, 1);
        assert_eq!(sets.len(), 2, "{sets:?}");
        assert!((sets[0].0.forward_speed() - 9.0).abs() < 1e-6 && sets[0].1.len() == 40);
        assert_eq!(sets[1].1.len(), 25);
        let c = candidates(&frame, Some(Prior { velocity: [0.0, 8.5], sigma: 0.4 }), &SETS, 1);
        assert_eq!(c.len(), 3);
        assert!(c[2].from_network && c[2].features[13] == 1.0 && c[0].features[2] == 1.0 && c[1].features[2] == 0.0);
        assert!((c[0].features[0] - 40.0 / 65.0).abs() < 1e-12, "the world's share: {:?}", c[0].features);
    }

    #[test]
    fn too_few_points_leave_only_the_network_or_nothing() {
        let frame = points(4, 9.0, 20.0);
        assert!(candidates(&frame, None, &SETS, 1).is_empty());
        let prior = Prior { velocity: [0.0, 8.0], sigma: 0.5 };
        let c = candidates(&frame, Some(prior), &SETS, 1);
        assert_eq!(c.len(), 1);
        let s = Scorer::fit(&[(c.clone(), 0)], 0.01).choose(&c).unwrap();
        assert_eq!((s.velocity, s.sigma), (prior.velocity, 0.5), "the network's estimate and σ");
    }

    /// Frames where a convoy outnumbers the world: the larger set is the convoy's, the
    /// world's is smaller but spread over the whole field of view and close to the
    /// network's estimate. Trained on such frames (and on frames where the world is the
    /// larger set), the scorer picks the world in a new convoy frame.
    #[test]
    fn the_scorer_learns_to_pass_over_a_larger_convoy() {
        let frame = |k: usize, convoy_first: bool| {
            let speed = 6.0 + k as f64 * 0.37;
            let (world, convoy) = if convoy_first { (20, 45) } else { (50, 15) };
            let mut f = points(world, speed, 25.0);
            // The convoy: a narrow group ahead, moving with the sensor.
            f.extend((0..convoy).map(|i| {
                let a = -0.1 + 0.2 * i as f64 / convoy as f64;
                [(15.0 * a.sin()) as f32, (15.0 * a.cos()) as f32, 0.5, (-0.2 * a.cos()) as f32]
            }));
            let prior = Prior { velocity: [0.0, speed + 0.3], sigma: 0.5 };
            (candidates(&f, Some(prior), &SETS, k as u64), speed)
        };
        let train: Vec<(Vec<Candidate>, usize)> = (0..12)
            .map(|k| {
                let (c, truth) = frame(k, k % 2 == 0);
                let target = nearest(&c, truth).unwrap();
                (c, target)
            })
            .collect();
        let scorer = Scorer::fit(&train, 0.01);
        let (c, truth) = frame(20, true);
        assert!(c[0].velocity[1].abs() < 1.0, "RANSAC's largest set is the convoy: {:?}", c[0].velocity);
        let s = scorer.choose(&c).unwrap();
        assert!(
            (s.velocity[1] - truth).abs() < 1e-6,
            "chose {:?} with {:?}, truth {truth}",
            s.velocity,
            s.probabilities
        );
        assert!(!c[s.chosen].from_network, "the world's refit, not the network's estimate");
    }

    #[test]
    fn sigma_covers_both_sets_where_the_scorer_hesitates() {
        let frame = [points(30, 9.0, 20.0), points(30, 4.0, 40.0)].concat();
        let c = candidates(&frame, None, &SETS, 3);
        assert_eq!(c.len(), 2);
        // Equal weights: the two score alike.
        let even = Scorer {
            mean: vec![0.0; FEATURES],
            scale: vec![1.0; FEATURES],
            weights: vec![0.0; FEATURES],
            sigma_scale: 1.0,
        };
        let s = even.choose(&c).unwrap();
        let gap = (c[0].velocity[1] - c[1].velocity[1]).abs();
        assert!((gap - 5.0).abs() < 1e-6);
        // Half the probability 5 m/s away: σ = sqrt(σ_fit² + 0.5 · 25) ≥ 3.5 m/s.
        assert!(s.sigma >= 0.7 * gap && (s.velocity[1] - c[s.chosen].velocity[1]).abs() < 1e-12, "{s:?}");
    }
}
