//! RANSAC over the planar Doppler equation (Kellner et al. 2013): minimal samples of two
//! points, inliers within a threshold of the residual, a least-squares refit on the
//! inliers. Three ways of choosing the consensus set share the hypotheses: a fixed number
//! of them (the paper's protocol), as many as the observed inlier ratio needs (as REVE
//! does), and the best-supported one near a learned prior.

use crate::rng::Rng;

/// The ego velocity in the XY plane, (lateral, forward), that best explains the Doppler of
/// a consensus set: v_i ≈ −(v_x x_i + v_y y_i) / |xy_i|, with v already in the XY plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoFit {
    pub velocity: [f64; 2],
    pub inliers: usize,
    /// The forward speed's standard deviation from the least-squares refit (m/s): the
    /// inliers' residual variance through the normal equations.
    pub sigma: f64,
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

/// A point as the fit sees it: its unit XY direction and its radial velocity.
type Row = ([f64; 2], f64);

fn unit_xy(p: &[f32; 4]) -> Option<[f64; 2]> {
    let n = (p[0] as f64).hypot(p[1] as f64);
    (n > 1e-6).then(|| [p[0] as f64 / n, p[1] as f64 / n])
}

/// The rows of points whose v is in the XY plane (points on the vertical axis left out).
fn rows(points: &[[f32; 4]]) -> Vec<Row> {
    points.iter().filter_map(|p| unit_xy(p).map(|u| (u, p[3] as f64))).collect()
}

fn residual(v: [f64; 2], (u, d): &Row) -> f64 {
    (d + v[0] * u[0] + v[1] * u[1]).abs()
}

fn count(rows: &[Row], v: [f64; 2], threshold: f64) -> usize {
    rows.iter().filter(|r| residual(v, r) < threshold).count()
}

/// Least squares over the rows, with the forward speed's σ (infinite with two rows).
fn least_squares(rows: &[Row]) -> Option<([f64; 2], f64)> {
    let (dirs, v): (Vec<[f64; 2]>, Vec<f64>) = rows.iter().copied().unzip();
    let (x, _) = super::fit_ego_velocity(&dirs, &v)?;
    let (mut a, mut b, mut d) = (0.0, 0.0, 0.0);
    for (u, _) in rows {
        a += u[0] * u[0];
        b += u[0] * u[1];
        d += u[1] * u[1];
    }
    let variance = rows.iter().map(|r| residual(x, r).powi(2)).sum::<f64>() / (rows.len() as f64 - 2.0);
    Some((x, (variance * a / (a * d - b * b)).sqrt()))
}

/// The two-point hypotheses of a frame, deterministic in the seed.
struct Hypotheses<'a> {
    rows: &'a [Row],
    rng: Rng,
}

impl Iterator for Hypotheses<'_> {
    type Item = Option<[f64; 2]>;

    /// The next hypothesis; `None` inside when the sample was degenerate.
    fn next(&mut self) -> Option<Self::Item> {
        let (i, j) = (self.rng.below(self.rows.len()), self.rng.below(self.rows.len()));
        Some((i != j).then(|| least_squares(&[self.rows[i], self.rows[j]]).map(|(v, _)| v)).flatten())
    }
}

fn hypotheses(rows: &[Row], seed: u64) -> Hypotheses<'_> {
    Hypotheses { rows, rng: Rng::new(seed) }
}

/// The least-squares refit on the inliers of `v`.
fn refit(rows: &[Row], v: [f64; 2], threshold: f64) -> EgoFit {
    let inliers: Vec<Row> = rows.iter().copied().filter(|r| residual(v, r) < threshold).collect();
    let (velocity, sigma) = least_squares(&inliers).unwrap_or((v, f64::INFINITY));
    EgoFit { velocity, inliers: count(rows, velocity, threshold), sigma }
}

/// The paper's protocol: a fixed number of hypotheses, the largest consensus set, its
/// refit. Deterministic in `seed`.
pub fn ransac_ego_velocity(points: &[[f32; 4]], threshold: f64, iterations: usize, seed: u64) -> Option<EgoFit> {
    let rows = rows(points);
    if rows.len() < 2 {
        return None;
    }
    let mut best: Option<([f64; 2], usize)> = None;
    for v in hypotheses(&rows, seed).take(iterations).flatten() {
        let n = count(&rows, v, threshold);
        if best.is_none_or(|(_, m)| n > m) {
            best = Some((v, n));
        }
    }
    Some(refit(&rows, best?.0, threshold))
}

/// RANSAC that draws as many hypotheses as the best inlier ratio ε seen so far needs for
/// a clean two-point sample with probability `confidence`: log(1 − p) / log(1 − ε²),
/// at most `max_iterations`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Adaptive {
    pub threshold: f64,
    pub confidence: f64,
    pub max_iterations: usize,
}

/// The hypotheses `Adaptive` asks for at inlier ratio `ratio`.
pub fn iterations_needed(ratio: f64, confidence: f64, max_iterations: usize) -> usize {
    let clean = ratio * ratio;
    if clean >= 1.0 {
        return 1;
    }
    let k = (1.0 - confidence).ln() / (1.0 - clean).ln();
    if k.is_finite() {
        (k.ceil() as usize).clamp(1, max_iterations)
    } else {
        max_iterations
    }
}

pub fn ransac_adaptive(points: &[[f32; 4]], a: &Adaptive, seed: u64) -> Option<EgoFit> {
    let rows = rows(points);
    if rows.len() < 2 {
        return None;
    }
    let mut best: Option<([f64; 2], usize)> = None;
    let mut needed = a.max_iterations;
    for (drawn, v) in hypotheses(&rows, seed).enumerate() {
        if drawn >= needed {
            break;
        }
        let Some(v) = v else { continue };
        let n = count(&rows, v, a.threshold);
        if best.is_none_or(|(_, m)| n > m) {
            best = Some((v, n));
            needed = iterations_needed(n as f64 / rows.len() as f64, a.confidence, a.max_iterations);
        }
    }
    Some(refit(&rows, best?.0, a.threshold))
}

/// The learned-prior consensus: of `hypotheses` two-point hypotheses, those whose forward
/// speed lies within `window` of `prior`; the best-supported one, refitted on its inliers.
/// `None` when none of them has `min_inliers` inliers: the caller keeps the prior.
pub fn consensus_near(
    points: &[[f32; 4]],
    prior: f64,
    window: f64,
    min_inliers: usize,
    a: &Adaptive,
    seed: u64,
) -> Option<EgoFit> {
    let rows = rows(points);
    if rows.len() < 2 {
        return None;
    }
    let mut best: Option<([f64; 2], usize)> = None;
    for v in hypotheses(&rows, seed).take(a.max_iterations).flatten() {
        if (v[1] - prior).abs() > window {
            continue;
        }
        let n = count(&rows, v, a.threshold);
        if best.is_none_or(|(_, m)| n > m) {
            best = Some((v, n));
        }
    }
    let (v, n) = best?;
    (n >= min_inliers).then(|| refit(&rows, v, a.threshold))
}

/// A learned estimate refitted on the whole frame, with no hypotheses: the points within
/// `window` of the learned forward speed (no lateral motion assumed), their least squares,
/// then `rounds` refits on the inliers within `threshold` of the last. Where the estimate
/// is on the world's set, the refit reads the speed from every point of it (the network
/// sees a resample of the frame); it cannot jump to a convoy's set the estimate is not
/// near, as the best-supported hypothesis may. `None` below `min_inliers` inliers.
pub fn refine_near(
    points: &[[f32; 4]],
    prior: f64,
    window: f64,
    min_inliers: usize,
    threshold: f64,
    rounds: usize,
) -> Option<EgoFit> {
    let rows = rows(points);
    let near: Vec<Row> = rows.iter().copied().filter(|r| residual([0.0, prior], r) < window).collect();
    if near.len() < min_inliers.max(3) {
        return None;
    }
    let mut fit = refit(&rows, least_squares(&near)?.0, threshold);
    for _ in 1..rounds {
        fit = refit(&rows, fit.velocity, threshold);
    }
    (fit.inliers >= min_inliers).then_some(fit)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame of `world` static points seen at `speed` and a convoy of `convoy` points
    /// moving with radial velocity `convoy_v`, spread over ±60°.
    fn frame(world: usize, convoy: usize, speed: f64, convoy_v: f64) -> Vec<[f32; 4]> {
        let point = |i: usize, n: usize, v: &dyn Fn(f64) -> f64| {
            let a = -1.0 + 2.0 * i as f64 / n as f64;
            let (x, y) = (20.0 * a.sin(), 20.0 * a.cos());
            [x as f32, y as f32, 0.0, v(a.cos()) as f32]
        };
        (0..world)
            .map(|i| point(i, world, &|c| -speed * c))
            .chain((0..convoy).map(|i| point(i, convoy, &|_| convoy_v)))
            .collect()
    }

    #[test]
    fn adaptive_iterations_follow_the_inlier_ratio() {
        assert_eq!(iterations_needed(1.0, 0.9999, 1000), 1);
        // log(1e-4) / log(0.75) = 32.02.
        assert_eq!(iterations_needed(0.5, 0.9999, 1000), 33);
        assert_eq!(iterations_needed(0.1, 0.9999, 1000), 917);
        assert_eq!(iterations_needed(0.0, 0.9999, 1000), 1000);
    }

    #[test]
    fn each_consensus_finds_its_own_set() {
        let a = Adaptive { threshold: 0.15, confidence: 0.9999, max_iterations: 2000 };
        let normal = frame(60, 20, 9.0, -1.0);
        let fit = ransac_adaptive(&normal, &a, 1).unwrap();
        assert!((fit.forward_speed() - 9.0).abs() < 1e-6 && fit.inliers == 60, "{fit:?}");
        // A convoy that outnumbers the world: RANSAC takes it, a prior near the world's
        // speed finds the world.
        let convoy = frame(20, 60, 9.0, -0.5);
        assert!((ransac_adaptive(&convoy, &a, 1).unwrap().forward_speed() - 0.5).abs() < 0.2);
        let near = consensus_near(&convoy, 8.0, 2.0, 10, &a, 1).unwrap();
        assert!((near.forward_speed() - 9.0).abs() < 1e-6, "{near:?}");
        assert!(consensus_near(&convoy, 8.0, 2.0, 21, &a, 1).is_none(), "too few inliers near the prior");
        // The refit of an estimate 0.3 m/s off the world's speed finds it exactly; one far
        // from every set finds nothing.
        let refined = refine_near(&convoy, 8.7, 0.6, 10, 0.15, 3).unwrap();
        assert!((refined.forward_speed() - 9.0).abs() < 1e-6 && refined.inliers == 20, "{refined:?}");
        assert!(refine_near(&convoy, 4.0, 0.6, 10, 0.15, 3).is_none());
    }
}
