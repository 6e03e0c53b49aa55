//! The paper's metrics (Tables 1–2; docs/reference.md, Metrics): EVE speed errors and MOS IoU, F1 and accuracy.

mod logged;

pub use logged::{value, Direction, Metric, Selection, Values};
use serde::Serialize;

/// Speed errors over a split's frames (m/s).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct EveMetrics {
    pub frames: usize,
    pub mae: f64,
    pub mse: f64,
    /// Share of frames with |error| below 0.1, 0.3 and 0.5 m/s.
    pub precision_0_1: f64,
    pub precision_0_3: f64,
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
/// (about 68 % and 95 % for a calibrated Gaussian σ).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Calibration {
    pub within_1_sigma: f64,
    pub within_2_sigma: f64,
}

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
        Some(Calibration { within_1_sigma: within(1.0), within_2_sigma: within(2.0) })
    }
}

/// Per-class numbers for static (0) and moving (1).
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Default)]
pub struct PerClass {
    pub static_: f64,
    pub moving: f64,
    pub mean: f64,
}

impl PerClass {
    fn new(static_: f64, moving: f64) -> Self {
        PerClass { static_, moving, mean: (static_ + moving) / 2.0 }
    }
}

/// MOS metrics over a split.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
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
