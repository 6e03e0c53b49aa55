//! Training losses of the authors' code (docs/reference.md, Losses).

use crate::egomotion::forward_projection;
use tch::{Kind, Reduction, Tensor};

/// The EVE loss and its two terms.
pub struct EveLoss {
    pub total: Tensor,
    pub mse: Tensor,
    pub doppler: Tensor,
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
    EveLoss { total, mse, doppler }
}

/// Cross entropy over all points with per-class weights (static, moving).
pub fn mos_loss(logits: &Tensor, seg: &Tensor, class_weights: Option<&Tensor>) -> Tensor {
    logits.reshape([-1, 2]).cross_entropy_loss(&seg.reshape([-1]), class_weights, Reduction::Mean, -100, 0.0)
}
