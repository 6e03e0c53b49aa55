//! The paper's metrics (Tables 1–2; docs/reference.md, Metrics): EVE speed errors and MOS IoU, F1 and accuracy.

mod logged;

pub use logged::{value, Direction, Metric, Selection, Values};
use serde::{Deserialize, Deserializer, Serialize};

/// JSON writes NaN as null (a metric of no frames, say): read null back as NaN.
fn nan_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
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
            .filter(|((p, t), s)| (*p - *t).abs() > CONFIDENTLY_WRONG && (*p - *t).abs() > 3.0 * **s)
            .count() as f64
            / n;
        Some(Calibration { within_1_sigma: within(1.0), within_2_sigma: within(2.0), confidently_wrong: wrong })
    }

    /// The smallest factor s for σ under which these frames are at least as well covered as
    /// a Gaussian's: |error| < sσ for 68.27 % of them and < 2sσ for 95.45 %. Both levels
    /// count because the errors are heavy-tailed (a frame that takes a convoy is off by
    /// metres): a scale for 1σ alone would leave 2σ short. None without frames with a σ.
    pub fn scale(pred: &[f32], truth: &[f32], sigma: &[f32]) -> Option<f64> {
        assert!(pred.len() == truth.len() && pred.len() == sigma.len());
        let mut ratios: Vec<f64> = (pred.iter().zip(truth).zip(sigma))
            .filter(|(_, s)| s.is_finite() && **s > 0.0)
            .map(|((p, t), s)| ((p - t).abs() / s) as f64)
            .filter(|r| r.is_finite())
            .collect();
        if ratios.is_empty() {
            return None;
        }
        ratios.sort_by(f64::total_cmp);
        // The k-th smallest ratio must lie strictly inside k·s·σ: s just above r_(k) / level.
        let needed = |share: f64, multiple: f64| {
            let k = ((share * ratios.len() as f64).ceil() as usize).clamp(1, ratios.len());
            ratios[k - 1] / multiple
        };
        let s = needed(GAUSSIAN_1_SIGMA, 1.0).max(needed(GAUSSIAN_2_SIGMA, 2.0));
        Some((s * (1.0 + 1e-6)).clamp(SCALE_RANGE.0, SCALE_RANGE.1))
    }
}

/// A Gaussian's shares within 1σ and 2σ.
const GAUSSIAN_1_SIGMA: f64 = 0.6827;
const GAUSSIAN_2_SIGMA: f64 = 0.9545;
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
        for (p, t) in pred.iter().zip(truth) {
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

    #[test]
    fn the_scale_covers_both_gaussian_levels() {
        // 10 frames of σ 1 with errors 0.1 … 1.0: 1σ needs the 7th smallest (0.7) inside,
        // 2σ the 10th (1.0) inside 2s, so s = max(0.7, 0.5) = 0.7.
        let truth = vec![0.0f32; 10];
        let pred: Vec<f32> = (1..=10).map(|i| i as f32 / 10.0).collect();
        let s = Calibration::scale(&pred, &truth, &[1.0; 10]).unwrap();
        assert!((s - 0.7).abs() < 1e-5, "{s}");
        let scaled: Vec<f32> = vec![s as f32; 10];
        let c = Calibration::compute(&pred, &truth, &scaled).unwrap();
        assert_eq!((c.within_1_sigma, c.within_2_sigma), (0.7, 1.0));
        // One frame far off: 2σ then decides, and 1σ is over-covered.
        let mut heavy = pred.clone();
        heavy[9] = 30.0;
        let s = Calibration::scale(&heavy, &truth, &[1.0; 10]).unwrap();
        assert!((s - 15.0).abs() < 1e-3, "{s}");
    }

    #[test]
    fn the_scale_leaves_out_frames_without_a_sigma_and_never_vanishes() {
        let s = Calibration::scale(&[0.0, 5.0], &[0.0, 0.0], &[1.0, f32::NAN]).unwrap();
        assert_eq!(s, SCALE_RANGE.0, "an exact frame alone gives the smallest scale");
        assert_eq!(Calibration::scale(&[1.0], &[0.0], &[f32::NAN]), None);
    }
}
