//! `radarmoseve data calibrate`: the statistics that tie the synthetic sensor to real
//! recordings, measured the same way on any source. Per frame, a RANSAC ego-velocity fit
//! to the Doppler (Kellner et al. 2013, as the EVE baseline); then the spread of the
//! residuals within 0.5 m/s of it (a robust standard deviation, 1.4826 × the median
//! absolute deviation, so that moving points and clutter do not inflate it), the share of points
//! far off the fit, points per frame and the range distribution; and the same fit with the
//! Doppler read as horizontal, which some radars' fits better (`Doppler`).

use crate::data::Frame;
use crate::egomotion::{ransac_ego_velocity, robust_residual_sigma, Doppler, OFF_FIT};
use serde::Serialize;

const CORE: f64 = 0.3;
const THRESHOLD: f64 = 0.25;
const ITERATIONS: usize = 200;

#[derive(Debug, Clone, Serialize)]
pub struct Calibration {
    pub frames: usize,
    /// Points per frame: 10th percentile, median, 90th percentile.
    pub points: [f64; 3],
    /// Range (m): median and 90th percentile over all points.
    pub range: [f64; 2],
    /// Robust standard deviation (1.4826 × MAD) of the Doppler residuals within ±OFF_FIT
    /// of the fit (m/s), median over frames.
    pub residual_sigma: f64,
    /// Plain standard deviation of the residuals within ±CORE (m/s), median over frames:
    /// with the robust one, it shows a sharp core with wider tails (as View-of-Delft has).
    pub residual_std: f64,
    /// Share of all points with |residual| > OFF_FIT.
    pub off_fit: f64,
    /// |Forward ego speed| of the fit (m/s), which needs no odometry: median and 90th
    /// percentile over the frames.
    pub speed: [f64; 2],
    /// The same fit with v read as the horizontal component of the velocity
    /// (`Doppler::Horizontal`): its residual σ and share off the fit, to set beside
    /// `residual_sigma` and `off_fit`, which read it as radial (`data.doppler`'s default).
    pub horizontal: [f64; 2],
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// A frame's RANSAC ego-velocity fit's |forward speed| and the Doppler residuals around
/// it, with v read as `reading` says.
fn residuals(f: &Frame, reading: Doppler) -> Option<(f64, Vec<f64>)> {
    let pts = reading.xy_plane_points(&f.points);
    let fit = ransac_ego_velocity(&pts, THRESHOLD, ITERATIONS, f.number as u64)?;
    Some((fit.forward_speed().abs(), pts.iter().filter_map(|p| fit.residual(p)).collect()))
}

pub fn measure(frames: &[Frame]) -> Calibration {
    let mut counts: Vec<f64> = frames.iter().map(|f| f.points.len() as f64).collect();
    let mut ranges: Vec<f64> = frames
        .iter()
        .flat_map(|f| f.points.iter().map(|p| (p[0] as f64).hypot(p[1] as f64).hypot(p[2] as f64)))
        .collect();
    let fitted = |reading| frames.iter().filter(|f| f.points.len() >= 10).filter_map(move |f| residuals(f, reading));
    let (mut stds, mut speeds) = (Vec::new(), Vec::new());
    let radial = Spread::of(fitted(Doppler::Radial).map(|(speed, r)| {
        speeds.push(speed);
        let near: Vec<f64> = r.iter().copied().filter(|x| x.abs() <= CORE).collect();
        let mean = near.iter().sum::<f64>() / near.len().max(1) as f64;
        stds.push((near.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / near.len().max(1) as f64).sqrt());
        r
    }));
    let horizontal = Spread::of(fitted(Doppler::Horizontal).map(|(_, r)| r));
    Calibration {
        frames: frames.len(),
        points: [quantile(&mut counts, 0.1), quantile(&mut counts, 0.5), quantile(&mut counts, 0.9)],
        range: [quantile(&mut ranges, 0.5), quantile(&mut ranges, 0.9)],
        residual_sigma: radial.sigma,
        residual_std: quantile(&mut stds, 0.5),
        off_fit: radial.off_fit,
        speed: [quantile(&mut speeds, 0.5), quantile(&mut speeds, 0.9)],
        horizontal: [horizontal.sigma, horizontal.off_fit],
    }
}

/// How the frames' residuals spread around their fits, under one reading of v.
struct Spread {
    /// The frames' robust residual σ, median over frames.
    sigma: f64,
    /// The share of all points with |residual| > OFF_FIT.
    off_fit: f64,
}

impl Spread {
    fn of(frames: impl Iterator<Item = Vec<f64>>) -> Spread {
        let (mut sigmas, mut off, mut total) = (Vec::new(), 0usize, 0usize);
        for r in frames {
            sigmas.push(robust_residual_sigma(&r));
            off += r.iter().filter(|x| x.abs() > OFF_FIT).count();
            total += r.len();
        }
        Spread { sigma: quantile(&mut sigmas, 0.5), off_fit: off as f64 / total.max(1) as f64 }
    }
}

/// The line under the row that sets the two readings of v side by side.
pub fn readings(c: &Calibration) -> String {
    format!(
        "Doppler read as radial (the project's reading, v / cos φ in the XY plane): residual σ {:.3} m/s, {:.1} % off the fit; read as horizontal (v as it is): {:.3} m/s, {:.1} % off the fit (docs/data.md#the-doppler-velocity)",
        c.residual_sigma,
        100.0 * c.off_fit,
        c.horizontal[0],
        100.0 * c.horizontal[1]
    )
}

pub const HEADER: &str = "| source | frames | points / frame (p10, median, p90) | range m (median, p90) | static Doppler residual σ, robust (m/s) | std within ±0.3 (m/s) | points off the fit (> 0.5 m/s) | ego speed of the fit m/s (median, p90) |\n|---|---|---|---|---|---|---|---|";

pub fn row(name: &str, c: &Calibration) -> String {
    format!(
        "| {name} | {} | {:.0}, {:.0}, {:.0} | {:.1}, {:.1} | {:.3} | {:.3} | {:.1} % | {:.1}, {:.1} |",
        c.frames,
        c.points[0],
        c.points[1],
        c.points[2],
        c.range[0],
        c.range[1],
        c.residual_sigma,
        c.residual_std,
        100.0 * c.off_fit,
        c.speed[0],
        c.speed[1]
    )
}

/// `radarmoseve data calibrate`: one table row of a recording's statistics.
pub fn command(
    format: crate::data::source::SourceFormat,
    src: &std::path::Path,
    read: &crate::data::source::ReadOptions,
    name: Option<String>,
    header: bool,
) -> anyhow::Result<()> {
    let rec = crate::data::source::read(format, src, read)?;
    let name = name.unwrap_or_else(|| src.file_name().map_or("?".into(), |n| n.to_string_lossy().into_owned()));
    if header {
        println!("{}", HEADER);
    }
    let c = measure(&rec.frames);
    println!("{}", row(&name, &c));
    // On stderr, so that the row on stdout stays a table row to paste or collect.
    eprintln!("{}", readings(&c));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Static points ahead at up to 30° of elevation, for a sensor moving forward at 15 m/s,
    /// with v the velocity along the 3-D line of sight or its horizontal component.
    fn frames(reading: Doppler) -> Vec<Frame> {
        (0..3)
            .map(|n| {
                let points = (0..60)
                    .map(|i| {
                        let (x, y) = (-20.0 + (i as f32) * 0.7, 8.0 + ((i * 7 + n) % 13) as f32);
                        let z = (i % 5) as f32 * 0.15 * y.hypot(x);
                        let along = match reading {
                            Doppler::Radial => (x * x + y * y + z * z).sqrt(),
                            Doppler::Horizontal => x.hypot(y),
                        };
                        [x, y, z, -15.0 * y / along]
                    })
                    .collect();
                Frame { number: n as u32, points, labels: None, ego_speed: None }
            })
            .collect()
    }

    #[test]
    fn the_doppler_is_measured_in_both_readings_and_the_right_one_fits() {
        let radial = measure(&frames(Doppler::Radial));
        assert!(radial.residual_sigma < 1e-3 && radial.off_fit == 0.0, "{radial:?}");
        assert!(radial.horizontal[1] > 0.2, "elevated points are off the horizontal fit: {radial:?}");
        let horizontal = measure(&frames(Doppler::Horizontal));
        assert!(horizontal.horizontal[0] < 1e-3 && horizontal.horizontal[1] == 0.0, "{horizontal:?}");
        assert!(horizontal.off_fit > 0.2, "elevated points are off the radial fit: {horizontal:?}");
        let line = readings(&horizontal);
        assert!(line.contains("read as horizontal (v as it is): 0.000 m/s, 0.0 % off the fit"), "{line}");
    }
}
