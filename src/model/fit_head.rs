//! The Doppler-fit EVE head (`model.eve_head: doppler_fit`): a static weight for every
//! point of the current frame, and the ego velocity as the weighted least squares of the
//! Doppler equation over them (`egomotion::weighted_fit`).
//!
//! Per-point features come from the point itself: a small point-wise MLP on its position,
//! direction and Doppler (no normalisation layers), joined with the frame's context: the
//! max over those point features and the pooled, cross-attended transformer features,
//! which say what kind of scene it is and what the previous frame showed. The encoder's
//! own full-resolution features were tried first: through their batch normalisation,
//! whose batch statistics in training and running statistics in evaluation differ, the
//! weights they gave swung between epochs (validation MAE 0.19 to 2.3 m/s on the demo's
//! data), and 0.29 to 1.11 with the features detached; the point MLP gave 0.31 to 0.40
//! after the first epoch.
//! Interpolating the coarsest features back up would smear the very boundary between a
//! convoy and the world that the weights must draw.
//! Two passes: the first sees the point and the frame's soft Hough histogram of consistent
//! sets, the second also its residual under the first fit. The paper head's speed is only
//! the fallback: its errors (above 1 m/s) would make residuals under it meaningless, and
//! a first pass fed them learned to trust it. IRLS steps then reweight by the residual,
//! keeping the frame's total weight, so that they sharpen the consensus without ever
//! starving the fit. A small σ head adds a learned variance to the fit's own, for what the
//! fit cannot see (a wrong consensus set).

use super::layers::{Linear, Mlp};
use crate::egomotion::{unit_xy, weighted_fit, WeightedFit};
use tch::nn::Path;
use tch::{Kind, Tensor};

/// Channels of the point features and of the context.
const POINT_CHANNELS: i64 = 32;
/// What the point MLP sees: x, y, z, range, unit direction (2), radial velocity, and the
/// forward speed the point implies if it is static.
const POINT_INPUTS: i64 = 8;
/// Geometry the passes see again beside the features: the direction, v and implied speed.
const GEOMETRY: i64 = 4;
/// Positions are divided by these (m) before the point MLP sees them: the detection range
/// horizontally, a few metres vertically.
const RANGE_SCALE: f64 = 50.0;
const HEIGHT_SCALE: f64 = 5.0;
/// Residual encodings: a signed squash and three kernels at the noise, clutter and
/// object scales (m/s).
const RESIDUAL_SCALES: [f64; 3] = [0.1, 0.3, 1.0];
const RESIDUAL: i64 = 1 + RESIDUAL_SCALES.len() as i64;
/// Radial velocities and speeds are divided by this (m/s) before the layers see them.
const SPEED_SCALE: f64 = 10.0;
/// The soft Hough transform of the first pass: candidate forward speeds from −5 to 35 m/s
/// every 0.5 m/s, and the kernel width (m/s) with which a point supports each.
const HOUGH_LOW: f64 = -5.0;
const HOUGH_STEP: f64 = 0.5;
const HOUGH_BINS: i64 = 81;
const HOUGH_WIDTH: f64 = 0.3;
/// The speeds around the fit that σ sees: every 0.5 m/s within ±10 m/s.
const RIVAL_BINS: i64 = 41;
const RIVAL_REACH: f64 = 10.0;

/// The columns of the head's output `B×(6 + N)`.
pub const FORWARD: i64 = 0;
pub const LATERAL: i64 = 1;
pub const SIGMA: i64 = 2;
/// The paper head's speed, the fit's prior and fallback (trained with the paper's loss).
pub const PRIOR: i64 = 3;
/// The first pass's forward speed (its own loss term trains the first pass directly).
pub const FIRST_PASS: i64 = 4;
/// The lateral speed's σ: the fit's own with the same learned term and scale as σ's.
pub const LATERAL_SIGMA: i64 = 5;
/// The first of the N columns that give each point of the current frame the static
/// weight of the final fit (mean 1 over the frame): what MOS's `model.mos_static_weight`
/// input reads.
pub const WEIGHTS: i64 = 6;

#[derive(Debug)]
pub struct DopplerFitHead {
    points: Mlp,
    context: Linear,
    passes: [Mlp; 2],
    sigma: Mlp,
    /// σ's scale, chosen on the validation split after every epoch (`set_sigma_scale`):
    /// the NLL fits σ to the training errors, which are smaller than unseen frames' where
    /// the network has learned the training set, and larger where it has not yet. A buffer
    /// (not trained), so that checkpoints and exported models carry it.
    sigma_scale: Tensor,
    irls: Irls,
}

/// Reweighting after the learned passes: w ← w · 1 / (1 + (r / width)²), rescaled to the
/// frame's total weight before it, then a new fit.
#[derive(Debug, Clone, Copy)]
pub struct Irls {
    pub steps: i64,
    pub width: f64,
}

impl DopplerFitHead {
    pub fn new(p: &Path, top: i64, irls: Irls) -> Self {
        let input = 2 * POINT_CHANNELS + GEOMETRY + 2 * HOUGH_BINS;
        let pass = |i: i64, extra: i64| Mlp::new(&(p / "passes" / i), &[input + extra, 64, 64, 1], false);
        DopplerFitHead {
            points: Mlp::new(&(p / "points"), &[POINT_INPUTS, 32, POINT_CHANNELS], true),
            context: Linear::new(&(p / "context"), top, POINT_CHANNELS, true),
            passes: [pass(0, 0), pass(1, RESIDUAL)],
            sigma: Mlp::new(&(p / "sigma"), &[POINT_CHANNELS + 4 + RIVAL_BINS, 32, 1], false),
            sigma_scale: p.ones_no_train("sigma_scale", &[1]),
            irls,
        }
    }

    /// `frame` `B×N×4` (v in the XY plane), `pooled` the cross-attended context `B×C`,
    /// `prior` the paper head's speed `B×1` → (forward, lateral, σ, prior, first pass,
    /// lateral σ) and the N points' static weights, `B×(6 + N)`.
    /// σ is scaled by the validation split's calibration outside training only: its loss
    /// always sees the σ layers' own.
    pub fn forward(&self, frame: &Tensor, pooled: &Tensor, prior: &Tensor, train: bool) -> Tensor {
        let frame = frame.to_kind(Kind::Float);
        let prior = prior.to_kind(Kind::Float);
        let xyz = frame.narrow(-1, 0, 3);
        let u = unit_xy(&xyz);
        let v = frame.select(-1, 3);
        let n = v.size()[1];
        let uy = u.select(-1, 1);
        // The forward speed a point implies if it is static, bounded where it sees little of it.
        let implied = (-&v * &uy / (uy.square() + 0.1)) / SPEED_SCALE;
        let (ux, v_scaled) = (u.select(-1, 0), &v / SPEED_SCALE);
        let range = xyz.square().sum_dim_intlist(-1, false, Kind::Float).sqrt() / RANGE_SCALE;
        let inputs = [
            xyz.select(-1, 0) / RANGE_SCALE,
            xyz.select(-1, 1) / RANGE_SCALE,
            xyz.select(-1, 2) / HEIGHT_SCALE,
            range,
            ux.shallow_clone(),
            uy.shallow_clone(),
            v_scaled.shallow_clone(),
            implied.shallow_clone(),
        ];
        let features = self.points.forward(&Tensor::stack(&inputs, -1));
        let context = self.context.forward_relu(pooled).to_kind(Kind::Float) + features.amax([1i64], false);
        let per_point = Tensor::cat(&[features, context.unsqueeze(1).expand([-1, n, -1], false)], -1);
        let geometry = Tensor::stack(&[ux, uy.shallow_clone(), v_scaled, implied], -1);
        let votes = hough(&v, &uy);
        let per_point =
            Tensor::cat(&[per_point, geometry, votes.mean_dim(1, true, Kind::Float).expand_as(&votes), votes], -1);
        let prior_velocity = Tensor::cat(&[prior.zeros_like(), prior.shallow_clone()], -1);
        let weigh = |pass: &Mlp, x: &Tensor| {
            pass.forward(x).to_kind(Kind::Float).squeeze_dim(-1).softmax(-1, Kind::Float) * n as f64
        };
        let mut weights = weigh(&self.passes[0], &per_point);
        let mut fits = vec![weighted_fit(&u, &v, &weights, &prior_velocity)];
        let x = Tensor::cat(&[&per_point, &residual_features(&fits[0].residual)], -1);
        weights = weigh(&self.passes[1], &x);
        fits.push(weighted_fit(&u, &v, &weights, &prior_velocity));
        for _ in 0..self.irls.steps {
            let last = fits.last().expect("two passes");
            let kept = &weights / ((&last.residual / self.irls.width).square() + 1.0);
            weights = &kept * (n as f64 / kept.sum_dim_intlist(-1, true, Kind::Float).clamp_min(1e-12));
            fits.push(weighted_fit(&u, &v, &weights, &prior_velocity));
        }
        let fit = fits.last().expect("two passes");
        let rivals = rival_support(&v, &uy, &fit.velocity.select(-1, 1));
        let learned = self.learned_sigma(&context, fit, &prior, &rivals);
        let combined = |own: &Tensor| {
            let s = (own.detach().square() + learned.square()).sqrt();
            if train {
                s
            } else {
                s.where_self(&fit.fallback, &(&s * &self.sigma_scale))
            }
        };
        let (sigma, lateral_sigma) = (combined(&fit.sigma), combined(&fit.lateral_sigma));
        let first = fits[0].velocity.select(-1, 1);
        let estimate = Tensor::stack(
            &[
                fit.velocity.select(-1, 1),
                fit.velocity.select(-1, 0),
                sigma,
                prior.squeeze_dim(-1),
                first,
                lateral_sigma,
            ],
            -1,
        );
        Tensor::cat(&[estimate, weights], -1)
    }

    /// Sets σ's calibration scale (1 leaves σ as the layers give it).
    pub fn set_sigma_scale(&self, scale: f64) {
        tch::no_grad(|| {
            let _ = self.sigma_scale.shallow_clone().fill_(scale);
        });
    }

    /// σ_learned, with σ² = σ_fit² + σ_learned² for each speed: from the context and the
    /// fit's summary (its own σ, its support, how far it moved from the prior, and the
    /// support of the speeds around it, `rival_support`). Fallback frames keep theirs.
    /// Its inputs are detached: σ's loss trains the σ layers alone, never the weights (the
    /// fit is not paid for looking uncertain) nor the shared features.
    fn learned_sigma(&self, context: &Tensor, fit: &WeightedFit, prior: &Tensor, rivals: &Tensor) -> Tensor {
        let fit_sigma = fit.sigma.detach();
        let moved = (fit.velocity.select(-1, 1) - prior.squeeze_dim(-1)).abs().detach() / SPEED_SCALE;
        let support = (fit.support.detach() + 1.0).log();
        let summary =
            Tensor::stack(&[fit_sigma.clamp_min(1e-4).log(), support, moved, fit.fallback.to_kind(Kind::Float)], -1);
        let context = context.detach().to_kind(Kind::Float);
        let learned = self.sigma.forward(&Tensor::cat(&[context, summary, rivals.detach()], -1)).to_kind(Kind::Float);
        learned.squeeze_dim(-1).softplus() + 1e-3
    }
}

/// A soft Hough transform over forward speed: how much each point `B×N` supports each
/// candidate speed s_k (a kernel on its residual v + s_k c_y) `B×N×K`. Its mean over the
/// frame is a histogram of the consistent sets: the largest is RANSAC's choice, and the
/// layers see all of them to pick the world's.
fn hough(v: &Tensor, uy: &Tensor) -> Tensor {
    let candidates = Tensor::arange(HOUGH_BINS, (Kind::Float, v.device())) * HOUGH_STEP + HOUGH_LOW;
    let r = v.unsqueeze(-1) + uy.unsqueeze(-1) * candidates;
    (-(r / HOUGH_WIDTH).square()).exp()
}

/// How much of the frame supports each forward speed around the fitted one, `B×RIVAL_BINS`
/// (the soft Hough kernel at offsets of ±RIVAL_REACH m/s): a frame whose fit sits on a
/// consistent set while another, as large, lies metres per second away is one where the
/// fit may have taken a convoy for the world, however small its own residuals. σ needs
/// that to say so; the fit's own σ cannot see it.
fn rival_support(v: &Tensor, uy: &Tensor, forward: &Tensor) -> Tensor {
    let offsets = Tensor::linspace(-RIVAL_REACH, RIVAL_REACH, RIVAL_BINS, (Kind::Float, v.device()));
    let candidates = forward.detach().unsqueeze(-1) + offsets;
    let r = v.unsqueeze(-1) + uy.unsqueeze(-1) * candidates.unsqueeze(1);
    (-(r / HOUGH_WIDTH).square()).exp().mean_dim(1, false, Kind::Float)
}

/// Each point's residual as the layers see it: a squash at a few m/s and three kernels.
fn residual_features(r: &Tensor) -> Tensor {
    let mut parts = vec![(r / 3.0).tanh()];
    parts.extend(RESIDUAL_SCALES.iter().map(|s| (-(r / *s).square()).exp()));
    Tensor::stack(&parts, -1)
}

/// The forward speed `B×1` of either head's output.
pub fn speed(out: &Tensor) -> Tensor {
    out.narrow(-1, FORWARD, 1)
}

/// The σ `B×1` of the Doppler-fit head's output; none for the paper's head.
pub fn sigma(out: &Tensor) -> Option<Tensor> {
    (out.size()[1] > SIGMA).then(|| out.narrow(-1, SIGMA, 1))
}

/// The lateral speed's σ `B×1` of the Doppler-fit head's output; none for the paper's head.
pub fn lateral_sigma(out: &Tensor) -> Option<Tensor> {
    (out.size()[1] > LATERAL_SIGMA).then(|| out.narrow(-1, LATERAL_SIGMA, 1))
}

/// The static weight of each point of the current frame `B×N` in the Doppler-fit head's
/// output; none for the paper's head.
pub fn static_weights(out: &Tensor) -> Option<Tensor> {
    let width = out.size()[1];
    (width > WEIGHTS).then(|| out.narrow(-1, WEIGHTS, width - WEIGHTS))
}

/// The lateral speed `B×1` of the Doppler-fit head's output; none for the paper's head.
pub fn lateral(out: &Tensor) -> Option<Tensor> {
    (out.size()[1] > LATERAL).then(|| out.narrow(-1, LATERAL, 1))
}
