//! The paper's classical baselines (Tables 1–2; docs/reference.md): RANSAC ego speed from the static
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

    /// A point's Doppler residual (m/s) around the fit, v in the XY plane; none for a
    /// point on the sensor's vertical axis.
    pub fn residual(&self, p: &[f32; 4]) -> Option<f64> {
        unit_xy(p).map(|u| p[3] as f64 + self.velocity[0] * u[0] + self.velocity[1] * u[1])
    }
}

fn unit_xy(p: &[f32; 4]) -> Option<[f64; 2]> {
    let n = (p[0] as f64).hypot(p[1] as f64);
    (n > 1e-6).then(|| [p[0] as f64 / n, p[1] as f64 / n])
}

/// Least squares over the given (direction, Doppler) rows.
fn least_squares(rows: &[([f64; 2], f64)]) -> Option<[f64; 2]> {
    let (dirs, v): (Vec<[f64; 2]>, Vec<f64>) = rows.iter().copied().unzip();
    crate::egomotion::fit_ego_velocity(&dirs, &v).map(|(x, _)| x)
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

/// Point-to-point ICP in the XY plane aligning the current frame onto the previous one.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpFit {
    /// Rotation (rad) and translation (m) taking current-frame points into the previous frame.
    pub angle: f64,
    pub translation: [f64; 2],
    /// Distance of each current point to its nearest previous point after alignment.
    pub residuals: Vec<f64>,
}

impl IcpFit {
    /// Forward speed over `dt` seconds: static points seen from a sensor that moved d
    /// forward sit d closer, so the alignment shifts them forward by d.
    pub fn forward_speed(&self, dt: f64) -> f64 {
        self.translation[1] / dt
    }
}

/// A current-frame point and its nearest previous-frame point.
type Match = ([f64; 2], [f64; 2]);

fn nearest(p: [f64; 2], cloud: &[[f64; 2]]) -> (usize, f64) {
    cloud
        .iter()
        .enumerate()
        .map(|(j, q)| (j, (p[0] - q[0]).hypot(p[1] - q[1])))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("a non-empty cloud")
}

/// ICP with pairs farther than `max_distance` rejected; the closed-form 2-D rigid fit per
/// iteration. `None` when too few pairs remain.
pub fn icp(cur: &[[f32; 4]], prev: &[[f32; 4]], iterations: usize, max_distance: f64) -> Option<IcpFit> {
    let xy = |c: &[[f32; 4]]| c.iter().map(|p| [p[0] as f64, p[1] as f64]).collect::<Vec<_>>();
    let (src, dst) = (xy(cur), xy(prev));
    if src.len() < 3 || dst.len() < 3 {
        return None;
    }
    let (mut angle, mut t) = (0.0f64, [0.0f64; 2]);
    let apply = |p: [f64; 2], a: f64, t: [f64; 2]| {
        [a.cos() * p[0] - a.sin() * p[1] + t[0], a.sin() * p[0] + a.cos() * p[1] + t[1]]
    };
    for _ in 0..iterations {
        let pairs: Vec<Match> = src
            .iter()
            .filter_map(|&p| {
                let (j, d) = nearest(apply(p, angle, t), &dst);
                (d < max_distance).then_some((p, dst[j]))
            })
            .collect();
        if pairs.len() < 3 {
            return None;
        }
        let n = pairs.len() as f64;
        let mean = |f: &dyn Fn(&Match) -> [f64; 2]| {
            pairs.iter().map(f).fold([0.0, 0.0], |a, b| [a[0] + b[0] / n, a[1] + b[1] / n])
        };
        let (ms, md) = (mean(&|p| p.0), mean(&|p| p.1));
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for (s, d) in &pairs {
            let (a, b) = ([s[0] - ms[0], s[1] - ms[1]], [d[0] - md[0], d[1] - md[1]]);
            sxx += a[0] * b[0] + a[1] * b[1];
            sxy += a[0] * b[1] - a[1] * b[0];
        }
        angle = sxy.atan2(sxx);
        let r = apply(ms, angle, [0.0, 0.0]);
        t = [md[0] - r[0], md[1] - r[1]];
    }
    let residuals = src.iter().map(|&p| nearest(apply(p, angle, t), &dst).1).collect();
    Some(IcpFit { angle, translation: t, residuals })
}
