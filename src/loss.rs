//! Training losses of the authors' code (docs/reference.md, Losses).

use crate::egomotion::forward_projection;
use crate::model::fit_head::{sigma, speed, FIRST_PASS, PRIOR};
use tch::{Kind, Reduction, Tensor};

/// The EVE loss and its terms.
pub struct EveLoss {
    pub total: Tensor,
    /// The paper's terms, on the paper head's speed (the Doppler-fit head's prior).
    pub mse: Tensor,
    pub doppler: Tensor,
    /// The Doppler-fit head's terms: smooth L1 on its speed, Gaussian NLL of its σ.
    pub fit: Option<(Tensor, Tensor)>,
}

/// The loss of either head's output (`B×1` or the Doppler-fit head's `B×(6 + N)`).
pub fn eve_objective_loss(out: &Tensor, target: &Tensor, x1: &Tensor, seg: &Tensor, doppler_weight: f64) -> EveLoss {
    if sigma(out).is_none() {
        return eve_loss(out, target, x1, seg, doppler_weight);
    }
    fit_loss(out, target, x1, seg, doppler_weight)
}

/// The Doppler-fit head's loss: the paper's loss on its prior (the paper head's speed),
/// smooth L1 on the fitted speed of each pass, averaged (β = 1 m/s: quadratic near the
/// truth, robust to the convoy frames' large errors), and the Gaussian NLL of σ on the fitted speed's error.
/// The NLL sees the error detached (and the head detaches the fit's part of σ), so that it
/// trains the learned variance and never the fitted speed.
fn fit_loss(out: &Tensor, target: &Tensor, x1: &Tensor, seg: &Tensor, doppler_weight: f64) -> EveLoss {
    let prior = eve_loss(&out.narrow(-1, PRIOR, 1), target, x1, seg, doppler_weight);
    let s = speed(out);
    let first = out.narrow(-1, FIRST_PASS, 1).smooth_l1_loss(target, Reduction::Mean, 1.0);
    let fit = (s.smooth_l1_loss(target, Reduction::Mean, 1.0) + first) * 0.5;
    let variance = sigma(out).expect("a σ column").square().clamp_min(1e-6);
    let error = (s - target).detach().square();
    let nll = ((variance.log() + error / &variance) * 0.5).mean(Kind::Float);
    let total = &prior.total + &fit + &nll;
    EveLoss { total, mse: prior.mse, doppler: prior.doppler, fit: Some((fit, nll)) }
}

/// MSE of the speed plus the Doppler loss: the mean over all static points of the batch of
/// |v + ŝ · y / |xy||, i.e. the predicted speed must explain the static points' Doppler.
/// `x1` is the current frame (`B×N×4`, v already divided by cos φ), `seg` its labels.
/// `doppler_weight` scales the Doppler term (1 as the reference).
pub fn eve_loss(pred: &Tensor, target: &Tensor, x1: &Tensor, seg: &Tensor, doppler_weight: f64) -> EveLoss {
    let mse = pred.mse_loss(target, Reduction::Mean);
    let v = x1.select(-1, 3);
    let residual = (v + pred * forward_projection(&x1.narrow(-1, 0, 3))).abs();
    let static_mask = seg.eq(0);
    let doppler = residual.masked_select(&static_mask).mean(Kind::Float);
    // The reference's sum exactly when the weight is 1.
    let total = if doppler_weight == 1.0 { &mse + &doppler } else { &mse + &doppler * doppler_weight };
    EveLoss { total, mse, doppler, fit: None }
}

/// The label of a point that no loss or metric counts (a pseudo-label's unknown point).
pub const IGNORED: i64 = -100;

/// Cross entropy over all labelled points with per-class weights (static, moving).
pub fn mos_loss(logits: &Tensor, seg: &Tensor, class_weights: Option<&Tensor>) -> Tensor {
    logits.reshape([-1, 2]).cross_entropy_loss(&seg.reshape([-1]), class_weights, Reduction::Mean, IGNORED, 0.0)
}
