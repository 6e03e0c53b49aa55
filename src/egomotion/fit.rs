//! Least squares of the Doppler equation: the ego velocity that explains the radial
//! velocities of static points.

/// Least-squares ego velocity from per-point ego-motion Doppler `delta_i = −v_ego · u_i`
/// (u the unit direction of each point). Returns the velocity and the median |residual|.
pub fn fit_ego_velocity<const D: usize>(dirs: &[[f64; D]], delta: &[f64]) -> Option<([f64; D], f64)> {
    // Normal equations (AᵀA) v = Aᵀb with A = −u.
    let mut ata = [[0f64; D]; D];
    let mut atb = [0f64; D];
    for (u, d) in dirs.iter().zip(delta) {
        for r in 0..D {
            atb[r] += -u[r] * d;
            for c in 0..D {
                ata[r][c] += u[r] * u[c];
            }
        }
    }
    let v = solve(ata, atb)?;
    let mut res: Vec<f64> =
        dirs.iter().zip(delta).map(|(u, d)| (-(0..D).map(|k| u[k] * v[k]).sum::<f64>() - d).abs()).collect();
    res.sort_by(f64::total_cmp);
    Some((v, res[res.len() / 2]))
}

/// Gaussian elimination with partial pivoting for the small normal equations.
#[allow(clippy::needless_range_loop)]
fn solve<const D: usize>(mut a: [[f64; D]; D], mut b: [f64; D]) -> Option<[f64; D]> {
    for col in 0..D {
        let pivot = (col..D).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-9 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..D {
            let f = a[row][col] / a[col][col];
            for k in col..D {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0f64; D];
    for row in (0..D).rev() {
        let s: f64 = (row + 1..D).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// Residuals beyond this (m/s) of a fit are off it: moving points, ghosts and clutter
/// (about 3σ of the noisiest sensor).
pub const OFF_FIT: f64 = 0.5;

/// The robust standard deviation (1.4826 × the median absolute deviation) of the Doppler
/// residuals within ±[`OFF_FIT`] of a fit, which what lies off the fit does not inflate.
/// NaN when none is within.
pub fn robust_residual_sigma(residuals: &[f64]) -> f64 {
    let mut core: Vec<f64> = residuals.iter().copied().filter(|x| x.abs() <= OFF_FIT).collect();
    let m = median(&mut core);
    let mut dev: Vec<f64> = core.iter().map(|x| (x - m).abs()).collect();
    1.4826 * median(&mut dev)
}

/// The middle value (the upper one of an even count), NaN of none.
fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}
