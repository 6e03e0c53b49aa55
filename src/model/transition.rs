//! Down-sampling (PointNet set abstraction with kNN grouping) and up-sampling (inverse
//! squared-distance interpolation from the 3 nearest coarse points).

use super::layers::{products_kind, BatchNorm, BnSettings, Linear, Mode};
use crate::neighbours::{square_distance, NeighbourSearch};
use crate::ops::{gather, offsets, Offset};
use tch::nn::Path;
use tch::Tensor;

/// TransitionDown(S, K, [c_in + 3, c, c]); state_dict prefix `sa.`.
#[derive(Debug)]
pub struct TransitionDown {
    convs: Vec<Linear>,
    bns: Vec<BatchNorm>,
    npoint: i64,
    k: i64,
}

impl TransitionDown {
    pub fn new(p: &Path, npoint: i64, k: i64, channels: &[i64], bn: &BnSettings) -> Self {
        let sa = p / "sa";
        let convs = channels
            .windows(2)
            .enumerate()
            .map(|(i, w)| Linear::conv1x1(&(&sa / "mlp_convs" / i), w[0], w[1]))
            .collect();
        let bns =
            channels[1..].iter().enumerate().map(|(i, &c)| BatchNorm::new(&(&sa / "mlp_bns" / i), c, bn)).collect();
        TransitionDown { convs, bns, npoint, k }
    }

    /// Returns the sampled centres (`B×S×3`) and their pooled features (`B×S×c`).
    pub fn forward(&self, xyz: &Tensor, f: &Tensor, nb: &NeighbourSearch, mode: Mode) -> (Tensor, Tensor) {
        let new_xyz = gather(xyz, &nb.fps(xyz, self.npoint));
        let idx = nb.knn(&new_xyz, xyz, self.k);
        let centred = offsets(&new_xyz, xyz, &idx, products_kind(), Offset::ToNeighbour);
        let mut g = Tensor::cat(&[centred, gather(f, &idx)], -1);
        for (conv, bn) in self.convs.iter().zip(&self.bns) {
            g = conv.forward_bn_relu(&g, bn, mode);
        }
        // max (not amax) so that tied maxima send the gradient to one neighbour, as the reference.
        let (pooled, _) = g.max_dim(2, false);
        (new_xyz, pooled)
    }
}

/// TransitionUp(dim1, dim2, dim_out): `fc1` on the coarse level, `fc2` on the skip.
#[derive(Debug)]
pub struct TransitionUp {
    fc1: (Linear, BatchNorm),
    fc2: (Linear, BatchNorm),
}

impl TransitionUp {
    pub fn new(p: &Path, dim1: i64, dim2: i64, dim_out: i64, bn: &BnSettings) -> Self {
        let branch = |name: &str, c_in: i64| {
            let q = p / name;
            (Linear::new(&(&q / 0), c_in, dim_out, true), BatchNorm::new(&(&q / 2), dim_out, bn))
        };
        TransitionUp { fc1: branch("fc1", dim1), fc2: branch("fc2", dim2) }
    }

    pub fn forward(
        &self,
        (xyz_coarse, f_coarse): (&Tensor, &Tensor),
        (xyz_fine, f_fine): (&Tensor, &Tensor),
        nb: &NeighbourSearch,
        mode: Mode,
    ) -> Tensor {
        let a = self.fc1.0.forward_bn_relu(f_coarse, &self.fc1.1, mode);
        let b = self.fc2.0.forward_bn_relu(f_fine, &self.fc2.1, mode);
        interpolate(xyz_fine, xyz_coarse, &a, nb) + b
    }
}

/// Features of `coarse` carried to each fine point with weights 1 / (d² + 1e-8).
fn interpolate(xyz_fine: &Tensor, xyz_coarse: &Tensor, f_coarse: &Tensor, nb: &NeighbourSearch) -> Tensor {
    let (b, n, _) = xyz_fine.size3().unwrap();
    let (_, s, c) = f_coarse.size3().unwrap();
    if s == 1 {
        return f_coarse.expand([b, n, c], false);
    }
    let idx = nb.knn(xyz_fine, xyz_coarse, 3);
    let neighbours = gather(xyz_coarse, &idx);
    // Distances of each fine point to its own neighbours, in the shared rounding order.
    let d2 = square_distance(&xyz_fine.reshape([b * n, 1, 3]), &neighbours.reshape([b * n, -1, 3])).view([b, n, -1]);
    let recip = (d2 + 1e-8).reciprocal();
    let w = &recip / recip.sum_dim_intlist(-1, true, recip.kind());
    // bf16 features times float32 weights promote to float32 (two conversions a call), as
    // torch.autocast computes this sum.
    (gather(f_coarse, &idx) * w.unsqueeze(-1)).sum_dim_intlist(2, false, f_coarse.kind())
}
