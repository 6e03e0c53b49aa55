//! Point-transformer attention: self-attention over a ball or dilated-kNN neighbourhood,
//! and cross-attention from the current frame to the previous one.

use super::layers::{products_kind, Linear, Mlp, Mode};
use crate::neighbours::NeighbourSearch;
use crate::ops::{offsets, relative_features, softmax_weighted_sum, Offset};
use tch::nn::Path;
use tch::Tensor;

/// Which neighbours a query attends to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Neighbourhood {
    /// Object attention: the first K points within the radius (metres).
    Ball(f64),
    /// Scenario attention: every second of the 2K nearest.
    Dilated,
    /// The original Point Transformer's: the K nearest.
    Knn,
}

/// The shared block behind SelfAttention and CrossAttention (state_dict names `fc1`, `fc2`,
/// `fc_delta`, `fc_gamma`, `w_qs`, `w_ks`, `w_vs`).
#[derive(Debug)]
pub struct PointAttention {
    fc1: Linear,
    fc2: Linear,
    fc_delta: Mlp,
    fc_gamma: [Linear; 2],
    w_qs: Linear,
    w_ks: Linear,
    w_vs: Linear,
    dim: i64,
    k: i64,
    hood: Neighbourhood,
}

/// Output features (`B×N×d_points`, with the residual) and the attention map (`B×N×K'×D`),
/// where the pass computed it (`ops::softmax_weighted_sum`).
pub type Attended = (Tensor, Option<Tensor>);

impl PointAttention {
    /// SelfAttention(d_points, D, K, mode).
    pub fn self_attention(p: &Path, d_points: i64, dim: i64, k: i64, hood: Neighbourhood) -> Self {
        Self::new(p, d_points, dim, k, hood, Mlp::new(&(p / "fc_delta"), &[3, dim, dim], false))
    }

    /// CrossAttention(d_points, D, K, task): the MOS variant has a deeper position encoding.
    pub fn cross_attention(p: &Path, d_points: i64, dim: i64, k: i64, deep_position: bool) -> Self {
        let fc_delta = if deep_position {
            Mlp::new(&(p / "fc_delta"), &[3, dim, dim, dim], true)
        } else {
            Mlp::new(&(p / "fc_delta"), &[3, dim, dim], false)
        };
        Self::new(p, d_points, dim, k, Neighbourhood::Dilated, fc_delta)
    }

    fn new(p: &Path, d_points: i64, dim: i64, k: i64, hood: Neighbourhood, fc_delta: Mlp) -> Self {
        let fg = p / "fc_gamma";
        PointAttention {
            fc1: Linear::new(&(p / "fc1" / 0), d_points, dim, true),
            fc2: Linear::new(&(p / "fc2" / 0), dim, d_points, true),
            fc_delta,
            fc_gamma: [Linear::new(&(&fg / 0), dim, dim, true), Linear::new(&(&fg / 3), dim, dim, true)],
            w_qs: Linear::new(&(p / "w_qs" / 0), dim, dim, false),
            w_ks: Linear::new(&(p / "w_ks" / 0), dim, dim, false),
            w_vs: Linear::new(&(p / "w_vs" / 0), dim, dim, false),
            dim,
            k,
            hood,
        }
    }

    /// Each point of `xyz` (`B×N×3`, features `f`) attends to its own neighbourhood.
    pub fn forward_self(&self, xyz: &Tensor, f: &Tensor, nb: &NeighbourSearch, mode: Mode) -> Attended {
        let idx = match self.hood {
            Neighbourhood::Ball(r) => nb.ball_query(xyz, xyz, r, self.k),
            Neighbourhood::Dilated => nb.dilated_knn(xyz, xyz, self.k),
            Neighbourhood::Knn => nb.knn(xyz, xyz, self.k),
        };
        let x = mode.dropout(self.fc1.forward(f));
        self.attend(xyz, &x, f, xyz, &x, &idx, mode)
    }

    /// Each point of the current frame (`xyz1`, `f1`) attends to its dilated kNN in the
    /// previous frame (`xyz2`, `f2`), through the same `fc1`.
    pub fn forward_cross(
        &self,
        (xyz1, f1): (&Tensor, &Tensor),
        (xyz2, f2): (&Tensor, &Tensor),
        nb: &NeighbourSearch,
        mode: Mode,
    ) -> Attended {
        let idx = nb.dilated_knn(xyz1, xyz2, self.k);
        let x1 = mode.dropout(self.fc1.forward(f1));
        let x2 = mode.dropout(self.fc1.forward(f2));
        self.attend(xyz1, &x1, f1, xyz2, &x2, &idx, mode)
    }

    #[allow(clippy::too_many_arguments)]
    fn attend(
        &self,
        xyz_q: &Tensor,
        x_q: &Tensor,
        residual: &Tensor,
        xyz_kv: &Tensor,
        x_kv: &Tensor,
        idx: &Tensor,
        mode: Mode,
    ) -> Attended {
        let q = mode.dropout(self.w_qs.forward(x_q));
        let keys = mode.dropout(self.w_ks.forward(x_kv));
        let values = mode.dropout(self.w_vs.forward(x_kv));
        let pos = self.fc_delta.forward(&offsets(xyz_q, xyz_kv, idx, products_kind(), Offset::FromNeighbour));
        let (qk, vp) = relative_features(&q, (&keys, &values), idx, &pos, mode.fused);
        // ReLU and dropout commute (the kept values are scaled by a positive factor).
        let a = mode.dropout(self.fc_gamma[0].forward_relu(&qk));
        let logits = mode.dropout(self.fc_gamma[1].forward(&a));
        let (r, a) = softmax_weighted_sum(logits, &vp, (self.dim as f64).sqrt(), mode.fused, mode.maps);
        (mode.dropout(self.fc2.forward(&r)) + residual, a)
    }
}
