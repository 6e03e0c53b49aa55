//! Weighted least squares of the planar Doppler equation, batched and differentiable in
//! the weights: the fit the Doppler-fit EVE head ends in.
//!
//! A static point i with unit XY direction u_i = (c_x, c_y) seen from a sensor moving at
//! v = (v_lateral, v_forward) has radial velocity v_i = −(v · u_i). With weights w_i ≥ 0
//! the normal equations are (Σ w u uᵀ + λI) v = −Σ w v_i u_i + λ v₀: a 2×2 system solved
//! in closed form, with a small ridge λ toward a prior v₀ so that the system is never
//! singular (no NaN in the forward pass or its gradient) and the solution moves to the
//! prior as the weights vanish.

use tch::Tensor;

/// The ridge toward the prior, in units of one fully weighted point straight ahead: at a
/// normal frame's support (tens to hundreds) it moves the solution by well under 1 %.
pub const RIDGE: f64 = 1e-2;

/// Below this forward support Σ w c_y² (about two fully weighted points straight ahead)
/// the fit is not trusted: the estimate is the prior and its σ is `FALLBACK_SIGMA`.
pub const MIN_SUPPORT: f64 = 2.0;

/// The σ (m/s) of a frame whose fit fell back to the prior: far above any flag bound.
pub const FALLBACK_SIGMA: f64 = 100.0;

/// Unit XY directions `…×N×2` of `…×N×3` positions; zero for points on the vertical axis.
pub fn unit_xy(xyz: &Tensor) -> Tensor {
    let xy = xyz.narrow(-1, 0, 2);
    let norm = xy.square().sum_dim_intlist(-1, true, xyz.kind()).sqrt();
    let unit = &xy / norm.clamp_min(super::doppler::MIN_XY_NORM);
    unit.where_self(&norm.ge(super::doppler::MIN_XY_NORM), &unit.zeros_like())
}

/// The result of one weighted fit, per frame of the batch.
#[derive(Debug)]
pub struct WeightedFit {
    /// (lateral, forward) velocity `B×2`: the prior where the fit fell back.
    pub velocity: Tensor,
    /// The forward speed's standard deviation from the fit `B` (m/s): the weighted
    /// residual variance through the normal equations; `FALLBACK_SIGMA` where it fell back.
    pub sigma: Tensor,
    /// The lateral speed's, alike `B` (m/s).
    pub lateral_sigma: Tensor,
    /// Σ w c_y² `B`: how much the weights say about the forward speed.
    pub support: Tensor,
    /// Each point's Doppler residual v_i + v · u_i under the solution `B×N`.
    pub residual: Tensor,
    /// Whether the frame fell back to the prior `B` (bool).
    pub fallback: Tensor,
}

/// Solves the weighted planar Doppler equation for every frame: `u` `B×N×2`, `v` `B×N`
/// (radial velocity in the XY plane), `w` `B×N`, `prior` `B×2`.
pub fn weighted_fit(u: &Tensor, v: &Tensor, w: &Tensor, prior: &Tensor) -> WeightedFit {
    let (ux, uy) = (u.select(-1, 0), u.select(-1, 1));
    let sum = |t: Tensor| {
        let kind = t.kind();
        t.sum_dim_intlist(-1, false, kind)
    };
    let a = sum(w * &ux * &ux) + RIDGE;
    let b = sum(w * &ux * &uy);
    let d = sum(w * &uy * &uy) + RIDGE;
    let g0 = -sum(w * v * &ux) + prior.select(-1, 0) * RIDGE;
    let g1 = -sum(w * v * &uy) + prior.select(-1, 1) * RIDGE;
    // det ≥ RIDGE² > 0 by Cauchy–Schwarz.
    let det = &a * &d - &b * &b;
    let lateral = (&d * &g0 - &b * &g1) / &det;
    let forward = (&a * &g1 - &b * &g0) / &det;
    let fitted = Tensor::stack(&[&lateral, &forward], -1);
    let residual = v + &lateral.unsqueeze(-1) * &ux + &forward.unsqueeze(-1) * &uy;
    // Unbiased weighted residual variance (two unknowns), times [(AᵀWA + λI)⁻¹]_ff and _ll.
    let dof = (sum(w.shallow_clone()) - 2.0).clamp_min(1.0);
    let residual_variance = sum(w * residual.square()) / dof;
    let variance = &residual_variance * (&a / &det);
    let lateral_variance = residual_variance * (&d / &det);
    let support = &d - RIDGE;
    let fallback = support.lt(MIN_SUPPORT);
    let velocity = fitted.where_self(&fallback.unsqueeze(-1).logical_not(), prior);
    // The small floor keeps the square root's gradient finite at an exact fit.
    let sigma_of =
        |v: Tensor| (v + 1e-12).sqrt().where_self(&fallback.logical_not(), &support.full_like(FALLBACK_SIGMA));
    let (sigma, lateral_sigma) = (sigma_of(variance), sigma_of(lateral_variance));
    WeightedFit { velocity, sigma, lateral_sigma, support, residual, fallback }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn t(v: &[f32], shape: &[i64]) -> Tensor {
        Tensor::from_slice(v).view(shape)
    }

    /// Three points straight ahead, ahead-left and ahead-right of a sensor at (0.5, 10)
    /// m/s; by hand, Σ w u uᵀ = [[1, 0], [0, 2]] and the right-hand side is exact.
    #[test]
    fn the_fit_solves_a_hand_computed_frame() {
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let u = t(&[0.0, 1.0, -h, h, h, h], &[1, 3, 2]);
        let (vx, vy) = (0.5f32, 10.0f32);
        let v: Vec<f32> = [(0.0, 1.0), (-h, h), (h, h)].iter().map(|(x, y)| -(vx * x + vy * y)).collect();
        let v = t(&v, &[1, 3]);
        let fit = weighted_fit(&u, &v, &v.ones_like(), &t(&[0.0, 0.0], &[1, 2]));
        // With the ridge: lateral = 0.5 · 1 / (1 + λ), forward = 10 · 2 / (2 + λ).
        let got = Vec::<f64>::try_from(fit.velocity.flatten(0, -1).to_kind(Kind::Double)).unwrap();
        assert!((got[0] - 0.5 / (1.0 + RIDGE)).abs() < 1e-5, "lateral {}", got[0]);
        assert!((got[1] - 20.0 / (2.0 + RIDGE)).abs() < 1e-4, "forward {}", got[1]);
        assert!((fit.support.double_value(&[0]) - 2.0).abs() < 1e-5);
        // The forward-only closed form s = −Σ w v c / Σ w c², when there is no lateral motion.
        let v0: Vec<f32> = [1.0f32, h, h].iter().map(|c| -vy * c).collect();
        let only = weighted_fit(&u, &t(&v0, &[1, 3]), &t(&[1.0; 3], &[1, 3]), &t(&[0.0, 0.0], &[1, 2]));
        let closed = -(v0[0] + v0[1] * h + v0[2] * h) as f64 / (1.0 + 0.5 + 0.5 + RIDGE);
        assert!((only.velocity.double_value(&[0, 1]) - closed).abs() < 1e-4);
        assert!(only.velocity.double_value(&[0, 0]).abs() < 1e-5);
    }

    #[test]
    fn the_fit_ignores_zero_weighted_outliers_and_its_sigma_grows_with_noise() {
        let n = 40;
        let angles: Vec<f64> = (0..n).map(|i| -1.2 + 2.4 * i as f64 / (n - 1) as f64).collect();
        let u: Vec<f32> = angles.iter().flat_map(|a| [a.sin() as f32, a.cos() as f32]).collect();
        let u = t(&u, &[1, n, 2]);
        let speed = 8.0;
        let noise = |i: usize, scale: f64| scale * ((i * 7919 % 13) as f64 / 6.0 - 1.0);
        let frame = |scale: f64| {
            let v: Vec<f32> = angles
                .iter()
                .enumerate()
                .map(|(i, a)| if i % 4 == 0 { 3.0 } else { (-speed * a.cos() + noise(i, scale)) as f32 })
                .collect();
            t(&v, &[1, n])
        };
        let w: Vec<f32> = (0..n).map(|i| if i % 4 == 0 { 0.0 } else { 1.0 }).collect();
        let w = t(&w, &[1, n]);
        let prior = t(&[0.0, 0.0], &[1, 2]);
        let exact = weighted_fit(&u, &frame(0.0), &w, &prior);
        assert!((exact.velocity.double_value(&[0, 1]) - speed).abs() < 0.01);
        assert!(exact.sigma.double_value(&[0]) < 1e-3);
        let noisy = weighted_fit(&u, &frame(0.2), &w, &prior);
        let (s1, s2) =
            (noisy.sigma.double_value(&[0]), weighted_fit(&u, &frame(0.4), &w, &prior).sigma.double_value(&[0]));
        assert!(s1 > 0.01 && (s2 / s1 - 2.0).abs() < 0.05, "σ {s1} then {s2} at twice the noise");
    }

    #[test]
    fn vanishing_weights_fall_back_to_the_prior_and_are_flagged() {
        let u = t(&[0.0, 1.0, 0.6, 0.8, -0.6, 0.8], &[1, 3, 2]);
        let v = t(&[-5.0, -4.0, -4.0], &[1, 3]);
        let prior = t(&[0.0, 7.5], &[1, 2]);
        for w in [0.0f32, 1e-3, 0.5] {
            let fit = weighted_fit(&u, &v, &t(&[w; 3], &[1, 3]), &prior);
            assert!(bool::try_from(fit.fallback.get(0)).unwrap(), "support {}", fit.support.double_value(&[0]));
            assert_eq!(fit.velocity.double_value(&[0, 1]), 7.5);
            assert_eq!(fit.sigma.double_value(&[0]), FALLBACK_SIGMA);
        }
        let fit = weighted_fit(&u, &v, &t(&[1.0; 3], &[1, 3]), &prior);
        assert!(!bool::try_from(fit.fallback.get(0)).unwrap());
        assert!((fit.velocity.double_value(&[0, 1]) - 5.0).abs() < 0.05);
    }

    /// The gradient of the solved forward speed and of σ with respect to every weight,
    /// against central finite differences in float64.
    #[test]
    fn the_fit_gradients_match_finite_differences() {
        let opts = (Kind::Double, Device::Cpu);
        let n = 12;
        let u: Vec<f64> =
            (0..n).flat_map(|i| [(-0.9 + 0.15 * i as f64).sin(), (-0.9 + 0.15 * i as f64).cos()]).collect();
        let u = Tensor::from_slice(&u).view([1, n, 2]);
        let v = Tensor::from_slice(&(0..n).map(|i| -6.0 + 0.37 * (i % 5) as f64).collect::<Vec<_>>()).view([1, n]);
        let prior = Tensor::zeros([1, 2], opts);
        let w0: Vec<f64> = (0..n).map(|i| 0.3 + 0.05 * i as f64).collect();
        let outputs = |w: &Tensor| {
            let f = weighted_fit(&u, &v, w, &prior);
            (f.velocity.select(-1, 1).sum(Kind::Double), f.sigma.sum(Kind::Double))
        };
        let w = Tensor::from_slice(&w0).view([1, n]).set_requires_grad(true);
        let (speed, sigma) = outputs(&w);
        let g_speed = Tensor::run_backward(&[&speed], &[&w], true, false).remove(0);
        let g_sigma = Tensor::run_backward(&[&sigma], &[&w], false, false).remove(0);
        let eps = 1e-6;
        for i in 0..n as usize {
            let shifted = |d: f64| {
                let mut x = w0.clone();
                x[i] += d;
                let (s, g) = outputs(&Tensor::from_slice(&x).view([1, n]));
                (s.double_value(&[]), g.double_value(&[]))
            };
            let ((sp, gp), (sm, gm)) = (shifted(eps), shifted(-eps));
            let (fd_speed, fd_sigma) = ((sp - sm) / (2.0 * eps), (gp - gm) / (2.0 * eps));
            let (an_speed, an_sigma) = (g_speed.double_value(&[0, i as i64]), g_sigma.double_value(&[0, i as i64]));
            assert!((fd_speed - an_speed).abs() < 1e-6 * (1.0 + fd_speed.abs()), "speed {i}: {fd_speed} vs {an_speed}");
            assert!((fd_sigma - an_sigma).abs() < 1e-6 * (1.0 + fd_sigma.abs()), "σ {i}: {fd_sigma} vs {an_sigma}");
        }
    }
}
