//! Ego-motion and Doppler: a static point straight ahead of a sensor moving forward at
//! speed s has radial velocity (in the XY plane) v = −s · y / |xy|.

use tch::Tensor;

/// Points closer than this to the sensor's vertical axis get no Doppler projection rather
/// than a NaN.
const MIN_XY_NORM: f64 = 1e-6;

/// y / |xy| for `…×3` positions: how much of a forward ego speed a point's radial velocity sees.
pub fn forward_projection(xyz: &Tensor) -> Tensor {
    let xy_norm = xyz
        .narrow(-1, 0, 2)
        .square()
        .sum_dim_intlist(-1, false, xyz.kind())
        .sqrt();
    xyz.select(-1, 1) / xy_norm.clamp_min(MIN_XY_NORM)
}
