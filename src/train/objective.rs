//! What differs between the two stages: the loss, the validation metrics, the value that
//! selects the best epoch, and the summary on the epoch line.

use crate::data::sampling::Batch;
use crate::loss::{eve_loss, mos_loss};
use crate::metrics::{EveMetrics, MosMetrics};
use crate::model::Model;
use crate::predict::{evaluate_eve, evaluate_mos};
use crate::run::Session;
use crate::task::Task;
use anyhow::Result;
use std::collections::BTreeMap;
use std::sync::Arc;
use tch::{Device, Tensor};

/// Named scalars of one epoch, as logged.
pub type Values = BTreeMap<String, f64>;

/// The value model selection looks at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Selection {
    pub key: &'static str,
    pub higher_is_better: bool,
}

impl Selection {
    /// Whether an epoch scoring `score` replaces the best so far. Ties go to the later
    /// epoch, as the reference selects. Without validation pairs every epoch is "better",
    /// so that `best` is the last epoch.
    pub fn better(self, score: Option<f64>, best: Option<f64>, has_val: bool) -> bool {
        match (score, best) {
            (_, None) => true,
            (Some(v), Some(b)) if self.higher_is_better => v >= b,
            (Some(v), Some(b)) => v <= b,
            (None, Some(_)) => !has_val,
        }
    }
}

/// One stage's training objective.
pub trait Objective {
    fn task(&self) -> Task;
    fn selection(&self) -> Selection;
    /// MOS trains on frames compensated with these speeds.
    fn speeds(&self) -> Option<&Arc<BTreeMap<u32, f32>>>;
    /// The batch loss, and its parts worth logging. `x1` and `seg` are on the device.
    fn loss(&self, out: &Tensor, batch: &Batch, x1: &Tensor, seg: &Tensor) -> (Tensor, Vec<(&'static str, f64)>);
    /// Validation metrics of `model` over `pairs` (over every rank's share of them).
    fn validate(&self, s: &Session, model: &Model, pairs: Vec<(u32, u32)>) -> Result<Values>;
    /// The metrics part of the epoch line.
    fn summary(&self, values: &Values) -> String;
}

/// The objective of `task` for a session (MOS reads the velocity predictions).
pub fn objective(s: &Session, task: Task) -> Result<Box<dyn Objective>> {
    Ok(match task {
        Task::Eve => Box::new(EveObjective { device: s.device, doppler_weight: s.cfg.train.doppler_loss_weight }),
        Task::Mos => Box::new(MosObjective {
            speeds: s.predicted_speeds()?,
            class_weights: Tensor::from_slice(&s.cfg.train.class_weights.map(|w| w as f32)).to_device(s.device),
        }),
    })
}

fn named<const N: usize>(pairs: [(&str, f64); N]) -> Values {
    pairs.into_iter().map(|(k, v)| (k.to_string(), v)).collect()
}

fn value(values: &Values, key: &str) -> f64 {
    values.get(key).copied().unwrap_or(f64::NAN)
}

struct EveObjective {
    device: Device,
    doppler_weight: f64,
}

pub fn eve_values(m: &EveMetrics) -> Values {
    named([
        ("val_mae", m.mae),
        ("val_mse", m.mse),
        ("val_prec_0.1", m.precision_0_1),
        ("val_prec_0.3", m.precision_0_3),
        ("val_prec_0.5", m.precision_0_5),
    ])
}

impl Objective for EveObjective {
    fn task(&self) -> Task {
        Task::Eve
    }

    fn selection(&self) -> Selection {
        Selection { key: "val_mae", higher_is_better: false }
    }

    fn speeds(&self) -> Option<&Arc<BTreeMap<u32, f32>>> {
        None
    }

    fn loss(&self, out: &Tensor, batch: &Batch, x1: &Tensor, seg: &Tensor) -> (Tensor, Vec<(&'static str, f64)>) {
        let l = eve_loss(out, &batch.speed.to_device(self.device), x1, seg, self.doppler_weight);
        let parts = vec![("train_mse", l.mse.double_value(&[])), ("train_doppler", l.doppler.double_value(&[]))];
        (l.total, parts)
    }

    fn validate(&self, s: &Session, model: &Model, pairs: Vec<(u32, u32)>) -> Result<Values> {
        Ok(eve_values(&evaluate_eve(s, model, pairs)?.0))
    }

    fn summary(&self, v: &Values) -> String {
        format!(
            "val MAE {:.3} m/s, MSE {:.3}, prec@0.3 {:.2}",
            value(v, "val_mae"),
            value(v, "val_mse"),
            value(v, "val_prec_0.3")
        )
    }
}

struct MosObjective {
    speeds: Arc<BTreeMap<u32, f32>>,
    class_weights: Tensor,
}

pub fn mos_values(m: &MosMetrics) -> Values {
    named([
        ("val_miou", m.iou_per_frame.mean),
        ("val_iou_moving", m.iou_per_frame.moving),
        ("val_iou_static", m.iou_per_frame.static_),
        ("val_miou_confusion", m.iou_confusion.mean),
        ("val_f1_moving", m.f1.moving),
        ("val_f1_mean", m.f1.mean),
        ("val_acc_moving", m.accuracy.moving),
        ("val_acc_static", m.accuracy.static_),
        ("val_acc", m.overall_accuracy),
    ])
}

impl Objective for MosObjective {
    fn task(&self) -> Task {
        Task::Mos
    }

    fn selection(&self) -> Selection {
        Selection { key: "val_miou", higher_is_better: true }
    }

    fn speeds(&self) -> Option<&Arc<BTreeMap<u32, f32>>> {
        Some(&self.speeds)
    }

    fn loss(&self, out: &Tensor, _: &Batch, _: &Tensor, seg: &Tensor) -> (Tensor, Vec<(&'static str, f64)>) {
        (mos_loss(out, seg, Some(&self.class_weights)), vec![])
    }

    fn validate(&self, s: &Session, model: &Model, pairs: Vec<(u32, u32)>) -> Result<Values> {
        Ok(mos_values(&evaluate_mos(s, model, pairs, &self.speeds)?))
    }

    fn summary(&self, v: &Values) -> String {
        format!(
            "val mIoU {:.3} (moving IoU {:.3}), F1 moving {:.3}",
            value(v, "val_miou"),
            value(v, "val_iou_moving"),
            value(v, "val_f1_moving")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::Selection;

    const MAE: Selection = Selection { key: "val_mae", higher_is_better: false };
    const MIOU: Selection = Selection { key: "val_miou", higher_is_better: true };

    #[test]
    fn the_first_epoch_is_always_the_best_so_far() {
        assert!(MAE.better(Some(3.0), None, true));
        assert!(MAE.better(None, None, true));
    }

    #[test]
    fn lower_mae_and_higher_miou_win_and_ties_go_to_the_later_epoch() {
        assert!(MAE.better(Some(0.4), Some(0.5), true));
        assert!(!MAE.better(Some(0.6), Some(0.5), true));
        assert!(MAE.better(Some(0.5), Some(0.5), true));
        assert!(MIOU.better(Some(0.8), Some(0.7), true));
        assert!(!MIOU.better(Some(0.6), Some(0.7), true));
        assert!(MIOU.better(Some(0.7), Some(0.7), true));
    }

    #[test]
    fn an_undefined_score_never_replaces_a_defined_best_unless_there_is_no_validation() {
        assert!(!MIOU.better(None, Some(0.7), true));
        assert!(MIOU.better(None, Some(0.7), false));
    }
}
