//! The paper's classical baselines (spec section 9): RANSAC ego speed from the static
//! majority's Doppler (Kellner et al. 2013), and MOS by a threshold on the compensated
//! velocity.

use crate::rng::Rng;

/// The ego velocity in the XY plane, (lateral, forward), that best explains the Doppler of
/// the static majority: v_i ≈ −(v_x x_i + v_y y_i) / |xy_i|, with v already in the XY plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoFit {
    pub velocity: [f64; 2],
    pub inliers: usize,
}

impl EgoFit {
    pub fn forward_speed(&self) -> f64 {
        self.velocity[1]
    }
}

fn unit_xy(p: &[f32; 4]) -> Option<[f64; 2]> {
    let n = (p[0] as f64).hypot(p[1] as f64);
    (n > 1e-6).then(|| [p[0] as f64 / n, p[1] as f64 / n])
}

/// Least squares over the given (direction, Doppler) rows.
fn least_squares(rows: &[([f64; 2], f64)]) -> Option<[f64; 2]> {
    let (dirs, v): (Vec<[f64; 2]>, Vec<f64>) = rows.iter().copied().unzip();
    crate::data::fit_ego_velocity(&dirs, &v).map(|(x, _)| x)
}

/// RANSAC over points whose v is in the XY plane: minimal samples of two points, inliers
/// within `threshold` m/s, then a least-squares refit on the inliers. Deterministic in `seed`.
pub fn ransac_ego_velocity(points: &[[f32; 4]], threshold: f64, iterations: usize, seed: u64) -> Option<EgoFit> {
    let rows: Vec<([f64; 2], f64)> = points.iter().filter_map(|p| unit_xy(p).map(|u| (u, p[3] as f64))).collect();
    if rows.len() < 2 {
        return None;
    }
    let residual = |v: [f64; 2], (u, d): &([f64; 2], f64)| (d + v[0] * u[0] + v[1] * u[1]).abs();
    let count = |v: [f64; 2]| rows.iter().filter(|r| residual(v, r) < threshold).count();
    let mut rng = Rng::new(seed);
    let mut best: Option<([f64; 2], usize)> = None;
    for _ in 0..iterations {
        let (i, j) = (rng.below(rows.len()), rng.below(rows.len()));
        if i == j {
            continue;
        }
        let Some(v) = least_squares(&[rows[i], rows[j]]) else {
            continue;
        };
        let n = count(v);
        if best.is_none_or(|(_, m)| n > m) {
            best = Some((v, n));
        }
    }
    let (v, _) = best?;
    let inliers: Vec<([f64; 2], f64)> = rows.iter().copied().filter(|r| residual(v, r) < threshold).collect();
    let refit = least_squares(&inliers).unwrap_or(v);
    Some(EgoFit { velocity: refit, inliers: count(refit) })
}

/// MOS baseline: moving where the compensated |v'| exceeds `threshold`.
pub fn threshold_moving(compensated_v: &[f32], threshold: f64) -> Vec<i64> {
    compensated_v.iter().map(|v| (v.abs() as f64 > threshold) as i64).collect()
}
