//! The paper's metrics (Tables 1–2; docs/reference.md, Metrics): EVE speed errors and MOS IoU, F1 and accuracy.

mod logged;

pub use logged::{value, Direction, Metric, Selection, Values};
use serde::{Deserialize, Deserializer, Serialize};

/// JSON writes NaN as null (a metric of no frames, say): read null back as NaN.
pub fn nan_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Speed errors over a split's frames (m/s).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct EveMetrics {
    pub frames: usize,
    #[serde(deserialize_with = "nan_if_null")]
    pub mae: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub mse: f64,
    /// Share of frames with |error| below 0.1, 0.3 and 0.5 m/s.
    #[serde(deserialize_with = "nan_if_null")]
    pub precision_0_1: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub precision_0_3: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub precision_0_5: f64,
}

impl EveMetrics {
    pub fn compute(pred: &[f32], truth: &[f32]) -> EveMetrics {
        assert_eq!(pred.len(), truth.len());
        // No frames: every number is undefined, not zero.
        let n = if pred.is_empty() { f64::NAN } else { pred.len() as f64 };
        let err: Vec<f64> = pred.iter().zip(truth).map(|(p, t)| (p - t).abs() as f64).collect();
        let within = |th: f64| err.iter().filter(|e| **e < th).count() as f64 / n;
        EveMetrics {
            frames: pred.len(),
            mae: err.iter().sum::<f64>() / n,
            mse: err.iter().map(|e| e * e).sum::<f64>() / n,
            precision_0_1: within(0.1),
            precision_0_3: within(0.3),
            precision_0_5: within(0.5),
        }
    }
}

/// How well a σ describes the errors: the share of frames with |error| below 1σ and 2σ
/// (about 68 % and 95 % for a calibrated Gaussian σ), and of the frames an estimator is
/// confidently wrong on: off by more than `CONFIDENTLY_WRONG` m/s and more than 3σ.
///
/// An estimator whose errors are heavy-tailed gives two σ: σ for 1σ, and σ₂ = tail · σ
/// for 2σ and 3σ (`compute_with_tail`), since one Gaussian cannot hold both shares.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct Calibration {
    #[serde(deserialize_with = "nan_if_null")]
    pub within_1_sigma: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub within_2_sigma: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub confidently_wrong: f64,
}

/// The error (m/s) above which a frame outside 3σ counts as confidently wrong: a robot
/// compensating with it mistakes static points for movers.
pub const CONFIDENTLY_WRONG: f32 = 0.3;

impl Calibration {
    /// None when a frame has no σ (NaN) or there are no frames.
    pub fn compute(pred: &[f32], truth: &[f32], sigma: &[f32]) -> Option<Calibration> {
        Calibration::compute_with_tail(pred, truth, sigma, 1.0)
    }

    /// The same for an estimator whose 2σ and 3σ are `tail` times its 1σ.
    pub fn compute_with_tail(pred: &[f32], truth: &[f32], sigma: &[f32], tail: f32) -> Option<Calibration> {
        assert!(pred.len() == truth.len() && pred.len() == sigma.len());
        if pred.is_empty() || sigma.iter().any(|s| s.is_nan()) {
            return None;
        }
        let n = pred.len() as f64;
        let within = |k: f32| {
            pred.iter().zip(truth).zip(sigma).filter(|((p, t), s)| (*p - *t).abs() < k * **s).count() as f64 / n
        };
        let wrong = pred
            .iter()
            .zip(truth)
            .zip(sigma)
            .filter(|((p, t), s)| (*p - *t).abs() > CONFIDENTLY_WRONG && (*p - *t).abs() > 3.0 * tail * **s)
            .count() as f64
            / n;
        Some(Calibration { within_1_sigma: within(1.0), within_2_sigma: within(2.0 * tail), confidently_wrong: wrong })
    }

    /// The factor s for σ under which a new frame from the same distribution as these lies
    /// within sσ with probability `share`: the |error| / σ at rank share · (n + 1), the
    /// rank a new frame's ratio has in expectation, interpolated between the two frames
    /// about it (below the first, the first; past the last, the last). Split-conformal
    /// prediction takes the rank above it instead, which guarantees at least `share`: for
    /// a σ that is to mean what it says, not cover more, with the 10–80 frames a
    /// calibration group has, that rounding alone over-covers 1σ by 1–5 points (10
    /// frames: rank 8, so 8/11 = 0.727 of new frames).
    /// None without frames with a σ.
    pub fn quantile(pred: &[f32], truth: &[f32], sigma: &[f32], share: f64) -> Option<f64> {
        let ratios = error_ratios(pred, truth, sigma)?;
        let rank = (share * (ratios.len() + 1) as f64).clamp(1.0, ratios.len() as f64);
        let (below, frac) = (rank.floor() as usize, rank.fract());
        let above = (below + 1).min(ratios.len());
        let value = ratios[below - 1] + frac * (ratios[above - 1] - ratios[below - 1]);
        Some((value * (1.0 + 1e-6)).clamp(SCALE_RANGE.0, SCALE_RANGE.1))
    }

    /// The factor s for σ under which these frames' shares outside sσ and outside 2sσ
    /// are each as near a Gaussian's (31.73 % and 4.55 %) as one factor allows, nearness
    /// measured as the log of the ratio of shares, so that missing 2σ's 4.55 % by a few
    /// frames weighs as much as missing 1σ's 31.73 % by many. The errors are heavy-tailed
    /// (most frames exact to centimetres, a few that take a convoy off by metres): a factor
    /// that covers 2σ in full leaves 1σ covering nearly every frame, which tells a filter
    /// that fuses it to all but ignore the radar, and one for 1σ alone leaves 2σ short.
    /// Of equally near factors the largest. None without frames with a σ.
    pub fn scale(pred: &[f32], truth: &[f32], sigma: &[f32]) -> Option<f64> {
        let ratios = error_ratios(pred, truth, sigma)?;
        let n = ratios.len() as f64;
        let outside = |bound: f64| (n - ratios.partition_point(|r| *r < bound) as f64) / n;
        let distance = |s: f64| gaussian_distance(outside(s), outside(2.0 * s), n);
        // The shares change only where sσ or 2sσ passes a frame's error: just above each.
        let candidates = ratios.iter().flat_map(|r| [*r, r / 2.0]).map(|s| (s * (1.0 + 1e-6)).max(f64::MIN_POSITIVE));
        let best = candidates
            .map(|s| (distance(s), s))
            .min_by(|a, b| a.0.total_cmp(&b.0).then(b.1.total_cmp(&a.1)))
            .map(|(_, s)| s)?;
        Some(best.clamp(SCALE_RANGE.0, SCALE_RANGE.1))
    }

    /// The floor f (m/s) under which these frames' errors are most likely as Gaussians of
    /// σ² = a² (σ² + f²), a fitted to them: the part of the error that does not shrink
    /// with a least-squares σ. Fitted on the frames whose |error| is below `core` (m/s),
    /// since the tail's errors, a wrong set taken, have other causes (the tail has a σ of
    /// its own). Of `FLOORS` the likeliest, with the number of frames it was fitted on; 0
    /// with fewer than `FLOOR_FRAMES` such frames.
    pub fn floor(pred: &[f32], truth: &[f32], sigma: &[f32], core: f64) -> (f64, usize) {
        let frames: Vec<(f64, f64)> = (pred.iter().zip(truth).zip(sigma))
            .map(|((p, t), s)| ((*p - *t) as f64, *s as f64))
            .filter(|(e, s)| e.abs() < core && s.is_finite() && *s >= 0.0)
            .collect();
        if frames.len() < FLOOR_FRAMES {
            return (0.0, frames.len());
        }
        let n = frames.len() as f64;
        // The negative log likelihood with a at its best for f: Σ ln v + n ln(mean e² / v).
        let nll = |f: f64| {
            let v = |s: f64| (s * s + f * f).max(1e-12);
            let a2 = frames.iter().map(|(e, s)| e * e / v(*s)).sum::<f64>() / n;
            frames.iter().map(|(_, s)| v(*s).ln()).sum::<f64>() + n * a2.max(1e-300).ln()
        };
        let likeliest = FLOORS.iter().copied().map(|f| (nll(f), f)).min_by(|a, b| a.0.total_cmp(&b.0));
        (likeliest.map_or(0.0, |(_, f)| f), frames.len())
    }
}

/// The floors `Calibration::floor` tries (m/s): none, then 1 mm/s to 0.26 m/s in steps of
/// √2, past the largest error a fit of a static world makes.
const FLOORS: [f64; 18] = [
    0.0, 0.001, 0.0014, 0.002, 0.0028, 0.004, 0.0057, 0.008, 0.0113, 0.016, 0.0226, 0.032, 0.0453, 0.064, 0.0905,
    0.128, 0.181, 0.256,
];

/// The fewest frames `Calibration::floor` fits a floor on: two parameters from fewer say
/// little.
const FLOOR_FRAMES: usize = 10;

/// Every frame's |error| / σ, ascending, over the frames with a finite positive σ; None
/// without any.
fn error_ratios(pred: &[f32], truth: &[f32], sigma: &[f32]) -> Option<Vec<f64>> {
    assert!(pred.len() == truth.len() && pred.len() == sigma.len());
    let mut ratios: Vec<f64> = (pred.iter().zip(truth).zip(sigma))
        .filter(|(_, s)| s.is_finite() && **s > 0.0)
        .map(|((p, t), s)| ((p - t).abs() / s) as f64)
        .filter(|r| r.is_finite())
        .collect();
    ratios.sort_by(f64::total_cmp);
    (!ratios.is_empty()).then_some(ratios)
}

/// The larger of |log(share outside 1σ / a Gaussian's)| and the same at 2σ, over `n`
/// frames; a share of 0 has no log, and half a frame stands in for it.
fn gaussian_distance(outside_1: f64, outside_2: f64, n: f64) -> f64 {
    let miss = |outside: f64, gaussian: f64| (outside.max(0.5 / n) / (1.0 - gaussian)).ln().abs();
    miss(outside_1, GAUSSIAN_1_SIGMA).max(miss(outside_2, GAUSSIAN_2_SIGMA))
}

/// A Gaussian's shares within 1σ and 2σ.
pub const GAUSSIAN_1_SIGMA: f64 = 0.6827;
pub const GAUSSIAN_2_SIGMA: f64 = 0.9545;
/// The scales `Calibration::scale` gives: exact frames (error 0) must not make σ vanish.
const SCALE_RANGE: (f64, f64) = (1e-2, 1e2);

/// Per-class numbers for static (0) and moving (1).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Default)]
pub struct PerClass {
    #[serde(deserialize_with = "nan_if_null")]
    pub static_: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub moving: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub mean: f64,
}

impl PerClass {
    fn new(static_: f64, moving: f64) -> Self {
        PerClass { static_, moving, mean: (static_ + moving) / 2.0 }
    }
}

/// MOS metrics over a split.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct MosMetrics {
    pub frames: usize,
    pub points: u64,
    /// The reference's IoU: per frame (1 when a class is absent from both prediction and
    /// label), averaged over frames.
    pub iou_per_frame: PerClass,
    /// IoU from the confusion matrix of the whole split.
    pub iou_confusion: PerClass,
    /// F1 from the confusion matrix of the whole split.
    pub f1: PerClass,
    /// The reference's per-class accuracy: the class recall over all points.
    pub accuracy: PerClass,
    /// Correct points over all points, the reference's "test Accuracy".
    #[serde(deserialize_with = "nan_if_null")]
    pub overall_accuracy: f64,
}

impl MosMetrics {
    /// The metrics of frames' (predicted, true) classes.
    pub fn of_frames<'a>(frames: impl IntoIterator<Item = (&'a [i64], &'a [i64])>) -> MosMetrics {
        let mut acc = MosAccumulator::default();
        for (pred, truth) in frames {
            acc.add_frame(pred, truth);
        }
        acc.finish()
    }
}

/// Accumulates frames' predictions and labels.
#[derive(Debug, Clone, Default)]
pub struct MosAccumulator {
    /// confusion[truth][pred]
    confusion: [[u64; 2]; 2],
    iou_sum: [f64; 2],
    frames: usize,
}

impl MosAccumulator {
    #[allow(clippy::needless_range_loop)]
    pub fn add_frame(&mut self, pred: &[i64], truth: &[i64]) {
        let mut c = [[0u64; 2]; 2];
        // An ignored point (unknown label) is scored as neither class.
        for (p, t) in pred.iter().zip(truth).filter(|(_, t)| **t != crate::loss::IGNORED) {
            c[(*t != 0) as usize][(*p != 0) as usize] += 1;
        }
        for class in 0..2 {
            let other = 1 - class;
            let tp = c[class][class];
            let union = tp + c[class][other] + c[other][class];
            self.iou_sum[class] += if union == 0 { 1.0 } else { tp as f64 / union as f64 };
            for p in 0..2 {
                self.confusion[class][p] += c[class][p];
            }
        }
        self.frames += 1;
    }

    pub fn finish(&self) -> MosMetrics {
        let c = &self.confusion;
        if self.frames == 0 {
            let nan = PerClass::new(f64::NAN, f64::NAN);
            return MosMetrics {
                frames: 0,
                points: 0,
                iou_per_frame: nan,
                iou_confusion: nan,
                f1: nan,
                accuracy: nan,
                overall_accuracy: f64::NAN,
            };
        }
        let ratio = |a: u64, b: u64| if b == 0 { 1.0 } else { a as f64 / b as f64 };
        let per = |f: &dyn Fn(usize) -> f64| PerClass::new(f(0), f(1));
        let n = self.frames as f64;
        MosMetrics {
            frames: self.frames,
            points: c.iter().flatten().sum(),
            iou_per_frame: per(&|k| self.iou_sum[k] / n),
            iou_confusion: per(&|k| ratio(c[k][k], c[k][k] + c[k][1 - k] + c[1 - k][k])),
            f1: per(&|k| ratio(2 * c[k][k], 2 * c[k][k] + c[k][1 - k] + c[1 - k][k])),
            accuracy: per(&|k| ratio(c[k][k], c[k][k] + c[k][1 - k])),
            overall_accuracy: ratio(c[0][0] + c[1][1], c.iter().flatten().sum()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames whose least-squares σ spans 2–20 mm/s and whose errors are Gaussian with
    /// σ² = 9 (σ² + f²): the floor found is f's step of the grid, and without a floor 0.
    /// Frames past the core do not move it.
    #[test]
    fn the_floor_is_the_error_that_does_not_shrink_with_sigma() {
        let frames = |floor: f64| {
            let mut rng = crate::rng::Rng::new(17);
            let sigma: Vec<f32> = (0..2000).map(|i| 0.002 + 0.018 * (i % 100) as f32 / 99.0).collect();
            let mut pred: Vec<f32> = sigma
                .iter()
                .map(|s| (3.0 * ((*s as f64).powi(2) + floor * floor).sqrt() * rng.normal()) as f32)
                .collect();
            // A tenth of the frames took a wrong set: metres off, whatever their σ.
            pred.iter_mut().step_by(10).for_each(|p| *p += 2.0);
            (pred, vec![0.0f32; sigma.len()], sigma)
        };
        for (floor, expected) in [(0.016, 0.016), (0.0, 0.0)] {
            let (p, t, s) = frames(floor);
            assert_eq!(Calibration::floor(&p, &t, &s, 0.3), (expected, 1800), "floor {floor}: the 200 off left out");
        }
        let (p, t, s) = frames(0.016);
        assert_eq!(Calibration::floor(&p[..10], &t[..10], &s[..10], 0.3), (0.0, 9), "too few frames to say");
    }

    #[test]
    fn the_scale_brings_both_levels_near_a_gaussians_shares() {
        // 100 frames of σ 1: 60 exact to 1 cm, 40 spread from 0.2 to 2.15 m/s. Covering
        // 2σ in full (the largest error inside 2s) puts 78 % inside 1σ; covering 1σ's
        // 68 % alone (s 0.6) leaves 2σ at 84 %.
        let truth = vec![0.0f32; 100];
        let pred: Vec<f32> = (0..100).map(|i| if i < 60 { 0.01 } else { 0.2 + 0.05 * (i - 60) as f32 }).collect();
        let sigma = [1.0f32; 100];
        let coverage = |s: f64| {
            let scaled: Vec<f32> = sigma.iter().map(|x| x * s as f32).collect();
            let c = Calibration::compute(&pred, &truth, &scaled).unwrap();
            (c.within_1_sigma, c.within_2_sigma)
        };
        // The distance the scale minimises, computed here from the shares outside.
        let distance = |s: f64| {
            let (c1, c2) = coverage(s);
            let miss = |c: f64, g: f64| (((1.0 - c) * 100.0).max(0.5) / 100.0 / (1.0 - g)).ln().abs();
            miss(c1, GAUSSIAN_1_SIGMA).max(miss(c2, GAUSSIAN_2_SIGMA))
        };
        let s = Calibration::scale(&pred, &truth, &sigma).unwrap();
        for k in 1..400 {
            let other = k as f64 / 100.0;
            assert!(
                distance(s) <= distance(other) + 1e-9,
                "s {s} ({:?}) is farther than {other} ({:?})",
                coverage(s),
                coverage(other)
            );
        }
        let (c1, c2) = coverage(s);
        assert!(c1 < 0.78 && c2 > 0.84, "between the two one-level scales: {c1}, {c2} at s {s}");
        // Gaussian-like errors keep s near 1: the 68th and 95th errors near 1 and 2.
        let gaussian: Vec<f32> = (1..=100).map(|i| normal_quantile(i as f64 / 101.0).abs() as f32).collect();
        let s = Calibration::scale(&gaussian, &truth, &sigma).unwrap();
        assert!((0.85..1.2).contains(&s), "{s}");
    }

    /// The standard normal's quantile by bisection of erf's series (enough for a test).
    fn normal_quantile(p: f64) -> f64 {
        let cdf = |x: f64| {
            let (mut term, mut sum, mut k) = (x, x, 0.0);
            while term.abs() > 1e-12 {
                k += 1.0;
                term *= -x * x / 2.0 / k;
                sum += term / (2.0 * k + 1.0);
            }
            0.5 + sum / (2.0 * std::f64::consts::PI).sqrt()
        };
        let (mut lo, mut hi) = (-6.0, 6.0);
        for _ in 0..60 {
            let mid = (lo + hi) / 2.0;
            if cdf(mid) < p {
                lo = mid
            } else {
                hi = mid
            }
        }
        lo
    }

    #[test]
    fn the_scale_leaves_out_frames_without_a_sigma_and_never_vanishes() {
        let s = Calibration::scale(&[0.0, 5.0], &[0.0, 0.0], &[1.0, f32::NAN]).unwrap();
        assert_eq!(s, SCALE_RANGE.0, "an exact frame alone gives the smallest scale");
        assert_eq!(Calibration::scale(&[1.0], &[0.0], &[f32::NAN]), None);
    }

    #[test]
    fn two_sigmas_hold_both_levels_where_one_scale_cannot() {
        // The heavy-tailed frames above: σ scaled for 1σ, σ₂ for 2σ.
        let truth = vec![0.0f32; 100];
        let pred: Vec<f32> = (0..100).map(|i| if i < 60 { 0.01 } else { 0.2 + 0.05 * (i - 60) as f32 }).collect();
        let sigma = [1.0f32; 100];
        let s1 = Calibration::quantile(&pred, &truth, &sigma, GAUSSIAN_1_SIGMA).unwrap();
        let scaled: Vec<f32> = sigma.iter().map(|x| x * s1 as f32).collect();
        let tail = Calibration::quantile(&pred, &truth, &scaled, GAUSSIAN_2_SIGMA).unwrap() / 2.0;
        let c = Calibration::compute_with_tail(&pred, &truth, &scaled, tail as f32).unwrap();
        // Rank 0.6827 · 101 = 68.95: 68 frames within 1σ, and the bound 0.95 of the way
        // to the 69th; rank 0.9545 · 101 = 96.4: 96 within 2σ₂.
        assert_eq!((c.within_1_sigma, c.within_2_sigma), (0.68, 0.96));
        assert!(tail > 1.3, "the tail is heavier than a Gaussian's: {tail}");
        // With one σ (tail 1) the same scale leaves 2σ short, and calls more frames
        // confidently wrong.
        let one = Calibration::compute(&pred, &truth, &scaled).unwrap();
        assert!(one.within_2_sigma < 0.9 && one.confidently_wrong > c.confidently_wrong, "{one:?} {c:?}");
    }

    #[test]
    fn the_quantile_is_of_the_frames_with_a_sigma() {
        let q = |share| Calibration::quantile(&[1.0, 2.0, 3.0, 9.0], &[0.0; 4], &[1.0, 1.0, 1.0, f32::NAN], share);
        assert!((q(0.5).unwrap() - 2.0).abs() < 1e-5, "rank 0.5 · 4 = 2 of 3");
        assert!((q(0.625).unwrap() - 2.5).abs() < 1e-5, "rank 2.5: halfway between the 2nd and 3rd");
        assert!((q(0.99).unwrap() - 3.0).abs() < 1e-5, "past n: the largest");
        assert!((q(0.1).unwrap() - 1.0).abs() < 1e-5, "below the first: the first");
        assert_eq!(Calibration::quantile(&[1.0], &[0.0], &[f32::NAN], 0.5), None);
    }

    #[test]
    fn the_quantile_covers_new_frames_at_its_share_on_average() {
        // 20 calibration frames, then 200 new ones from the same distribution, many times:
        // the mean share of new frames within the bound is the share asked for (where the
        // conformal rank ⌈0.6827 · 21⌉ = 15 of 20 would give 15/21 = 0.714).
        let mut rng = crate::rng::Rng::new(7);
        let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.f64() as f32).collect() };
        let (mut covered, trials) = (0.0, 400);
        for _ in 0..trials {
            let cal = draw(20);
            let s = Calibration::quantile(&cal, &[0.0; 20], &[1.0; 20], GAUSSIAN_1_SIGMA).unwrap() as f32;
            covered += draw(200).iter().filter(|e| **e < s).count() as f64 / 200.0;
        }
        let mean = covered / trials as f64;
        assert!((mean - GAUSSIAN_1_SIGMA).abs() < 0.01, "{mean}");
    }
}
