//! Whole-frame predictions for recordings: every point of frame t gets a moving
//! probability, although the networks see `num_point` points at a time.
//!
//! Frame t is cut into chunks of `num_point` points from a random permutation (the last
//! chunk filled up with random points of the frame), and each chunk goes through MOS with
//! a fresh resample of frame t − a. This is repeated `votes` times with new permutations,
//! and each point's moving probability is the mean over all the chunks it appeared in:
//! every point gets at least `votes` predictions. The ego speed of a frame is the mean of
//! `votes` EVE predictions on independent resamples of (t, t − a).

use super::Deployable;
use crate::config::Config;
use crate::data::{sampling, Frame, Weighed};
use crate::egomotion::static_weights_at;
use crate::model::{EgoEstimate, EveOutput};
use crate::points::{points_to_tensor, tensor_to_points};
use crate::rng::Rng;
use tch::{Device, Kind, Tensor};

/// How many times `infer --frames` predicts every point, unless `--votes` says otherwise.
pub const DEFAULT_VOTES: usize = 3;

/// The estimates made so far, by frame number.
pub type Estimates = std::collections::BTreeMap<u32, FrameEstimate>;

/// A frame's ego estimate and, where MOS takes the Doppler-fit head's static weights
/// (`model.mos_static_weight`), the points the head weighed in it, with their weights.
#[derive(Debug, Clone)]
pub struct FrameEstimate {
    ego: EgoEstimate,
    weighed: Option<std::sync::Arc<Weighed>>,
}

/// `n` points of `frame` drawn uniformly with replacement, as training samples them.
fn resample(frame: &Frame, n: usize, rng: &mut Rng) -> Tensor {
    let (xs, _) = sampling::resample(&frame.points, None, n, rng);
    Tensor::from_slice(&xs).view([-1, 4])
}

/// Frames t − a and t − 2a of `cur`, as `get` finds them by number, each with points, as a
/// whole-frame prediction of `cur` needs them (and points in `cur`); else what is missing.
pub fn history<'f>(
    cur: &Frame,
    a: u32,
    get: impl Fn(u32) -> Option<&'f Frame>,
) -> Result<(&'f Frame, &'f Frame), String> {
    let n = cur.number;
    if n < a.saturating_mul(2) {
        return Err(format!(
            "frame {n} has no history: the networks need frames t-{a} and t-{}, before frame 0",
            2 * a
        ));
    }
    let back = |k: u32| get(n - k).ok_or_else(|| format!("frame {n} has no history: it needs frame {} (t-{k})", n - k));
    let (prev, older) = (back(a)?, back(2 * a)?);
    if let Some(empty) = [cur, prev, older].iter().find(|f| f.points.is_empty()) {
        return Err(format!(
            "frame {n} has no history with points: frame {} has none, and frames t, t-{a} and t-{} need them",
            empty.number,
            2 * a
        ));
    }
    Ok((prev, older))
}

/// Whole-frame predictions from a run's networks.
pub struct Predictor<'a> {
    net: &'a Deployable,
    n: usize,
    votes: usize,
    batch: usize,
    device: Device,
}

impl<'a> Predictor<'a> {
    pub fn new(net: &'a Deployable, cfg: &Config, device: Device, votes: usize) -> Self {
        Predictor { net, n: cfg.num_point as usize, votes: votes.max(1), batch: cfg.batch_size.max(1) as usize, device }
    }

    /// The ego estimate of `cur` and the moving probability of each of its points, from the
    /// frames t − a (`prev`) and t − 2a (`older`). Repeatable for a given `seed`. Estimates
    /// already made go in `known` and come out of it, so that each frame's speed is
    /// computed once and compensates it identically as current and as previous frame.
    pub fn frame(
        &self,
        (cur, prev, older): (&Frame, &Frame, &Frame),
        seed: u64,
        known: &mut Estimates,
    ) -> (EgoEstimate, Vec<f32>) {
        tch::no_grad(|| {
            let mut estimate_of = |f: &Frame, before: &Frame| {
                known.entry(f.number).or_insert_with(|| self.estimate(f, before, seed)).clone()
            };
            let (e0, e1) = (estimate_of(cur, prev), estimate_of(prev, older));
            let mut rng = Rng::derive(seed, &[cur.number as u64, 2]);
            let moving = self.moving(cur, prev, (&e0, &e1), &mut rng);
            (e0.ego, moving)
        })
    }

    /// The mean EVE speed of `votes` resamples of (current, previous), and (for the
    /// Doppler-fit head) the root mean square of their σs, or the learned selection's
    /// estimate given that one: a function of the frame and the seed alone. With the
    /// points the head weighed in those resamples, where MOS takes their static weights.
    fn estimate(&self, cur: &Frame, prev: &Frame, seed: u64) -> FrameEstimate {
        let mut rng = Rng::derive(seed, &[cur.number as u64, 1]);
        let x1 = Tensor::stack(&(0..self.votes).map(|_| resample(cur, self.n, &mut rng)).collect::<Vec<_>>(), 0);
        let x2 = Tensor::stack(&(0..self.votes).map(|_| resample(prev, self.n, &mut rng)).collect::<Vec<_>>(), 0);
        let s = self
            .net
            .eve(&self.net.to_xy_plane(&x1.to_device(self.device)), &self.net.to_xy_plane(&x2.to_device(self.device)));
        let s = EveOutput::of(&s);
        let weighed = s.static_weight.as_ref().filter(|_| self.net.takes_static_weights()).map(|w| {
            let points = Tensor::cat(&[x1.narrow(-1, 0, 3), w.to_device(Device::Cpu).unsqueeze(-1)], -1);
            std::sync::Arc::new(tensor_to_points(&points))
        });
        let network = EgoEstimate {
            speed: s.forward.mean(Kind::Float).double_value(&[]) as f32,
            sigma: s.sigma.map(|x| x.square().mean(Kind::Float).sqrt().double_value(&[]) as f32),
            lateral: s.lateral.map(|x| x.mean(Kind::Float).double_value(&[]) as f32),
            lateral_sigma: s.lateral_sigma.map(|x| x.square().mean(Kind::Float).sqrt().double_value(&[]) as f32),
        };
        if !self.net.selects() {
            return FrameEstimate { ego: network, weighed };
        }
        // The selection sees every point of the frame and the network's mean estimate.
        let full = self.net.frame_points(&cur.points).unsqueeze(0).to_device(self.device);
        FrameEstimate { ego: self.net.estimate(&full, EveOutput::of_estimate(network)).row(0), weighed }
    }

    /// A frame's estimate for each of the samples `x` (`b×n×4`, on the CPU) of it, with
    /// the static weights of their points where MOS takes them.
    fn estimate_for(&self, e: &FrameEstimate, x: &Tensor) -> EveOutput {
        let b = x.size()[0];
        let mut out = EveOutput::repeated(e.ego, b, self.device);
        if let Some(weighed) = &e.weighed {
            let w = static_weights_at(&tensor_to_points(x), weighed);
            out.static_weight = Some(Tensor::from_slice(&w).view([b, -1]).to_device(self.device));
        }
        out
    }

    /// Moving probability of every point of `cur`, each frame compensated with its own
    /// estimate (forward, and lateral for planar ego-motion).
    fn moving(
        &self,
        cur: &Frame,
        prev: &Frame,
        estimates: (&FrameEstimate, &FrameEstimate),
        rng: &mut Rng,
    ) -> Vec<f32> {
        let m = cur.points.len();
        let mut chunks: Vec<Vec<usize>> = Vec::new();
        for _ in 0..self.votes {
            let mut order: Vec<usize> = (0..m).collect();
            rng.shuffle(&mut order);
            for c in order.chunks(self.n) {
                let mut idx = c.to_vec();
                while idx.len() < self.n {
                    idx.push(rng.below(m));
                }
                chunks.push(idx);
            }
        }
        // The support comes from every point of each frame.
        let whole = [cur, prev].map(|f| self.net.frame_points(&f.points).unsqueeze(0).to_device(self.device));
        let (mut sum, mut count) = (vec![0f64; m], vec![0u32; m]);
        for group in chunks.chunks(self.batch) {
            let x1 = Tensor::stack(
                &group
                    .iter()
                    .map(|idx| points_to_tensor(&idx.iter().map(|&i| cur.points[i]).collect::<Vec<_>>()))
                    .collect::<Vec<_>>(),
                0,
            );
            let x2 = Tensor::stack(&group.iter().map(|_| resample(prev, self.n, rng)).collect::<Vec<_>>(), 0);
            let (s1, s2) = (self.estimate_for(estimates.0, &x1), self.estimate_for(estimates.1, &x2));
            let g = group.len() as i64;
            let c1 = self.net.mos_input(
                &self.net.to_xy_plane(&x1.to_device(self.device)),
                &s1,
                &whole[0].expand([g, -1, -1], false),
            );
            let c2 = self.net.mos_input(
                &self.net.to_xy_plane(&x2.to_device(self.device)),
                &s2,
                &whole[1].expand([g, -1, -1], false),
            );
            let prob = self.net.mos(&c1, &c2).softmax(-1, Kind::Float).select(-1, 1).to_device(Device::Cpu);
            let prob = Vec::<f32>::try_from(prob.flatten(0, -1)).unwrap();
            for (j, &i) in group.iter().flatten().enumerate() {
                sum[i] += prob[j] as f64;
                count[i] += 1;
            }
        }
        sum.iter().zip(&count).map(|(s, c)| (s / *c as f64) as f32).collect()
    }
}
