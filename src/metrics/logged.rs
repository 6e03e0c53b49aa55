//! The scalars an epoch logs, by typed name: the losses, the validation metrics and the
//! schedule. Each has one spelling (`Metric::name`) in metrics.jsonl, state.json and
//! TensorBoard, and a misspelt one does not compile. Model selection names its metric and
//! the direction that is better.

use super::{EveMetrics, MosMetrics};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::collections::BTreeMap;

macro_rules! metrics {
    ($($(#[$doc:meta])* $variant:ident => $name:literal,)*) => {
        /// One logged scalar.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum Metric {
            $($(#[$doc])* $variant,)*
        }

        impl Metric {
            pub const ALL: &'static [Metric] = &[$(Metric::$variant,)*];

            /// The name in metrics.jsonl, state.json and TensorBoard.
            pub const fn name(self) -> &'static str {
                match self {
                    $(Metric::$variant => $name,)*
                }
            }
        }
    };
}

metrics! {
    /// The mean training loss of an epoch.
    TrainLoss => "train_loss",
    /// EVE's loss parts: the MSE on the speed and the Doppler term.
    TrainMse => "train_mse",
    TrainDoppler => "train_doppler",
    /// The Doppler-fit head's terms: smooth L1 on its speed and the NLL of its σ.
    TrainFit => "train_fit",
    TrainNll => "train_nll",
    /// MOS's mean-teacher consistency term (`train.consistency_weight`), unweighted.
    TrainConsistency => "train_consistency",
    TrainSamplesPerS => "train_samples_per_s",
    /// Time spent averaging gradients over ranks, per step (distributed runs).
    AllreduceMsPerStep => "allreduce_ms_per_step",
    ValMae => "val_mae",
    ValMse => "val_mse",
    ValPrec01 => "val_prec_0.1",
    ValPrec03 => "val_prec_0.3",
    ValPrec05 => "val_prec_0.5",
    /// The Doppler-fit head's σ scale chosen on the validation split (`Calibration::scale`).
    ValSigmaScale => "val_sigma_scale",
    ValMiou => "val_miou",
    ValIouMoving => "val_iou_moving",
    ValIouStatic => "val_iou_static",
    ValMiouConfusion => "val_miou_confusion",
    ValF1Moving => "val_f1_moving",
    ValF1Mean => "val_f1_mean",
    ValAccMoving => "val_acc_moving",
    ValAccStatic => "val_acc_static",
    ValAcc => "val_acc",
    Lr => "lr",
    BnMomentum => "bn_momentum",
    EpochTimeS => "epoch_time_s",
    /// Of an epoch's time: how long the training loop waited for its next batch (the
    /// loader's share), and how long validation took.
    DataWaitS => "data_wait_s",
    ValTimeS => "val_time_s",
}

impl Metric {
    pub fn from_name(name: &str) -> Option<Metric> {
        Metric::ALL.iter().copied().find(|m| m.name() == name)
    }
}

impl std::fmt::Display for Metric {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Ordered by name, so that files list them alphabetically, as they always have.
impl Ord for Metric {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.name().cmp(other.name())
    }
}

impl PartialOrd for Metric {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Serialize for Metric {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for Metric {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        Metric::from_name(&name).ok_or_else(|| serde::de::Error::custom(format!("unknown metric `{name}`")))
    }
}

/// The scalars of one epoch.
pub type Values = BTreeMap<Metric, f64>;

/// `metric`'s value, NaN where the epoch did not log it (printed as such, never as 0).
pub fn value(values: &Values, metric: Metric) -> f64 {
    values.get(&metric).copied().unwrap_or(f64::NAN)
}

impl EveMetrics {
    /// The validation scalars of an epoch.
    pub fn logged(&self) -> Values {
        Values::from([
            (Metric::ValMae, self.mae),
            (Metric::ValMse, self.mse),
            (Metric::ValPrec01, self.precision_0_1),
            (Metric::ValPrec03, self.precision_0_3),
            (Metric::ValPrec05, self.precision_0_5),
        ])
    }
}

impl MosMetrics {
    /// The validation scalars of an epoch.
    pub fn logged(&self) -> Values {
        Values::from([
            (Metric::ValMiou, self.iou_per_frame.mean),
            (Metric::ValIouMoving, self.iou_per_frame.moving),
            (Metric::ValIouStatic, self.iou_per_frame.static_),
            (Metric::ValMiouConfusion, self.iou_confusion.mean),
            (Metric::ValF1Moving, self.f1.moving),
            (Metric::ValF1Mean, self.f1.mean),
            (Metric::ValAccMoving, self.accuracy.moving),
            (Metric::ValAccStatic, self.accuracy.static_),
            (Metric::ValAcc, self.overall_accuracy),
        ])
    }
}

/// Which way a metric improves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    Lowest,
    Highest,
}

/// The metric model selection looks at, and which way is better.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Selection {
    pub metric: Metric,
    pub direction: Direction,
}

impl Selection {
    /// The epoch's score: its metric where it is defined.
    pub fn score(self, values: &Values) -> Option<f64> {
        values.get(&self.metric).copied().filter(|v| v.is_finite())
    }

    /// Whether an epoch scoring `score` replaces the best so far. Ties go to the later
    /// epoch, as the reference selects. Without validation pairs every epoch is "better",
    /// so that `best` is the last epoch.
    pub fn better(self, score: Option<f64>, best: Option<f64>, has_val: bool) -> bool {
        match (score, best) {
            (_, None) => true,
            (Some(v), Some(b)) => match self.direction {
                Direction::Highest => v >= b,
                Direction::Lowest => v <= b,
            },
            (None, Some(_)) => !has_val,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAE: Selection = Selection { metric: Metric::ValMae, direction: Direction::Lowest };
    const MIOU: Selection = Selection { metric: Metric::ValMiou, direction: Direction::Highest };

    /// The epoch a selection keeps over a history, as the trainer applies it.
    fn best_epoch(sel: Selection, history: &[Values]) -> Option<usize> {
        let (mut best, mut value) = (None, None);
        for (epoch, values) in history.iter().enumerate() {
            let score = sel.score(values);
            if sel.better(score, value, true) {
                (best, value) = (Some(epoch), score);
            }
        }
        best
    }

    #[test]
    fn selection_picks_by_its_metric_and_direction() {
        // MAE is lowest at epoch 1, mIoU highest at epoch 2; the other metric disagrees.
        let history: Vec<Values> = [(0.9, 0.5), (0.3, 0.6), (0.5, 0.8), (0.6, 0.7)]
            .iter()
            .map(|&(mae, miou)| Values::from([(Metric::ValMae, mae), (Metric::ValMiou, miou)]))
            .collect();
        assert_eq!(best_epoch(MAE, &history), Some(1));
        assert_eq!(best_epoch(MIOU, &history), Some(2));
        let reversed = Selection { direction: Direction::Highest, ..MAE };
        assert_eq!(best_epoch(reversed, &history), Some(0));
        // A metric no epoch defines selects the last epoch, as without validation.
        let absent = Selection { metric: Metric::ValAcc, ..MIOU };
        assert_eq!(best_epoch(absent, &history), Some(3));
    }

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
        assert_eq!(MIOU.score(&Values::from([(Metric::ValMiou, f64::NAN)])), None);
    }

    #[test]
    fn names_round_trip_and_are_distinct() {
        let names: std::collections::BTreeSet<&str> = Metric::ALL.iter().map(|m| m.name()).collect();
        assert_eq!(names.len(), Metric::ALL.len());
        for m in Metric::ALL {
            assert_eq!(Metric::from_name(m.name()), Some(*m));
            assert_eq!(serde_json::to_string(m).unwrap(), format!("\"{}\"", m.name()));
        }
        assert!(serde_json::from_str::<Metric>("\"val_mea\"").is_err());
    }
}
