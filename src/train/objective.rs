//! What differs between the two stages: the loss, the validation metrics, the value that
//! selects the best epoch, and the summary on the epoch line.

use crate::config::{MosHead, MosSelection};
use crate::data::sampling::Batch;
use crate::data::{LabelKind, Speeds};
use crate::egomotion::FALLBACK_SIGMA;
use crate::loss::{eve_objective_loss, mos_loss};
use crate::metrics::{value, Calibration, Direction, Metric, Selection, Values};
use crate::model::Model;
use crate::predict::{evaluate_eve, evaluate_mos, SpeedRow};
use crate::run::Session;
use crate::task::Task;
use anyhow::Result;
use std::sync::Arc;
use tch::{Device, Tensor};

/// One stage's training objective.
pub trait Objective {
    fn task(&self) -> Task;
    fn selection(&self) -> Selection;
    /// MOS trains on frames compensated with these speeds.
    fn speeds(&self) -> Option<&Arc<Speeds>>;
    /// The batch loss, and its parts worth logging. `x1` and `seg` are on the device.
    fn loss(&self, out: &Tensor, batch: &Batch, x1: &Tensor, seg: &Tensor) -> (Tensor, Vec<(Metric, f64)>);
    /// Validation metrics of `model` over `pairs` (over every rank's share of them).
    fn validate(&self, s: &Session, model: &Model, pairs: Vec<(u32, u32)>) -> Result<Values>;
    /// The metrics part of the epoch line.
    fn summary(&self, values: &Values) -> String;
    /// What the untrained model is, where it is a baseline worth keeping (the residual
    /// MOS head is the threshold at step 0): validated as epoch 0, it can be the best.
    fn untrained(&self) -> Option<&'static str> {
        None
    }
}

/// The objective of `task` for a session (MOS reads the velocity predictions).
pub fn objective(s: &Session, task: Task) -> Result<Box<dyn Objective>> {
    Ok(match task {
        Task::Eve => Box::new(EveObjective { device: s.device(), doppler_weight: s.cfg().train.doppler_loss_weight }),
        Task::Mos => Box::new(MosObjective {
            untrained: residual_baseline(s).then_some(if s.cfg().model.mos_support {
                "the threshold on |v'|, unsupported points static, as the residual head starts"
            } else {
                "the threshold on |v'|, as the residual head starts"
            }),
            selection: s.cfg().train.mos_selection,
            speeds: s.predicted_speeds()?,
            class_weights: Tensor::from_slice(&s.cfg().train.class_weights.map(|w| w as f32)).to_device(s.device()),
        }),
    })
}

/// Whether MOS validates the model it starts from as epoch 0, a baseline a trained epoch
/// must beat: the residual head's threshold, on true labels. Not on pseudo-labels: they
/// hold that model's own decisions (the teacher's vetoes of `adapt`, or the threshold the
/// View-of-Delft reader labels with), so it scores best on them by construction, and a
/// trained epoch that corrects it would be thrown away.
fn residual_baseline(s: &Session) -> bool {
    s.cfg().model.mos_head == MosHead::Residual && s.data().meta.labels != LabelKind::Pseudo
}

struct EveObjective {
    device: Device,
    doppler_weight: f64,
}

impl Objective for EveObjective {
    fn task(&self) -> Task {
        Task::Eve
    }

    fn selection(&self) -> Selection {
        Selection { metric: Metric::ValMae, direction: Direction::Lowest }
    }

    fn speeds(&self) -> Option<&Arc<Speeds>> {
        None
    }

    fn loss(&self, out: &Tensor, batch: &Batch, x1: &Tensor, seg: &Tensor) -> (Tensor, Vec<(Metric, f64)>) {
        let l = eve_objective_loss(out, &batch.speed.to_device(self.device), x1, seg, self.doppler_weight);
        let mut parts =
            vec![(Metric::TrainMse, l.mse.double_value(&[])), (Metric::TrainDoppler, l.doppler.double_value(&[]))];
        if let Some((fit, nll)) = &l.fit {
            parts.extend([(Metric::TrainFit, fit.double_value(&[])), (Metric::TrainNll, nll.double_value(&[]))]);
        }
        (l.total, parts)
    }

    /// With a σ, also calibrates it: the scale is chosen on the validation split's errors
    /// under the layers' own σ, then set in the model, so that the checkpoint of this epoch
    /// carries it (`Calibration::scale`).
    fn validate(&self, s: &Session, model: &Model, pairs: Vec<(u32, u32)>) -> Result<Values> {
        let has_sigma = model.set_sigma_scale(1.0);
        let (metrics, rows) = evaluate_eve(s, model, pairs)?;
        let mut values = metrics.logged();
        // Fallback frames keep their σ, which says "no estimate": they do not calibrate it.
        let calibrating: Vec<&SpeedRow> = rows.iter().filter(|r| r.sigma < FALLBACK_SIGMA as f32).collect();
        let column = |f: fn(&SpeedRow) -> f32| calibrating.iter().map(|r| f(r)).collect::<Vec<f32>>();
        let (p, t, sigma) = (column(|r| r.speed), column(|r| r.truth), column(|r| r.sigma));
        if let Some(scale) = has_sigma.then(|| Calibration::scale(&p, &t, &sigma)).flatten() {
            model.set_sigma_scale(scale);
            values.insert(Metric::ValSigmaScale, scale);
        }
        Ok(values)
    }

    fn summary(&self, v: &Values) -> String {
        let sigma = v.get(&Metric::ValSigmaScale).map_or_else(String::new, |x| format!(", σ scale {x:.2}"));
        format!(
            "val MAE {:.3} m/s, MSE {:.3}, prec@0.3 {:.2}{sigma}",
            value(v, Metric::ValMae),
            value(v, Metric::ValMse),
            value(v, Metric::ValPrec03)
        )
    }
}

/// The logged value `train.mos_selection` names, highest best.
fn mos_selection(choice: MosSelection) -> Selection {
    let metric = match choice {
        MosSelection::Frame => Metric::ValMiou,
        MosSelection::Split => Metric::ValMiouConfusion,
    };
    Selection { metric, direction: Direction::Highest }
}

struct MosObjective {
    /// What the residual head is at step 0; `None` for the paper's head.
    untrained: Option<&'static str>,
    selection: MosSelection,
    speeds: Arc<Speeds>,
    class_weights: Tensor,
}

impl Objective for MosObjective {
    fn task(&self) -> Task {
        Task::Mos
    }

    fn selection(&self) -> Selection {
        mos_selection(self.selection)
    }

    fn speeds(&self) -> Option<&Arc<Speeds>> {
        Some(&self.speeds)
    }

    fn loss(&self, out: &Tensor, _: &Batch, _: &Tensor, seg: &Tensor) -> (Tensor, Vec<(Metric, f64)>) {
        (mos_loss(out, seg, Some(&self.class_weights)), vec![])
    }

    fn validate(&self, s: &Session, model: &Model, pairs: Vec<(u32, u32)>) -> Result<Values> {
        Ok(evaluate_mos(s, model, pairs, &self.speeds)?.logged())
    }

    fn summary(&self, v: &Values) -> String {
        // Both mIoUs, so that the epoch `train.mos_selection` marks best can be read off.
        format!(
            "val mIoU {:.3} (moving IoU {:.3}; over the split {:.3}), F1 moving {:.3}",
            value(v, Metric::ValMiou),
            value(v, Metric::ValIouMoving),
            value(v, Metric::ValMiouConfusion),
            value(v, Metric::ValF1Moving)
        )
    }

    fn untrained(&self) -> Option<&'static str> {
        self.untrained
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The epoch (from 1) the checkpoint policy keeps over a history under `choice`.
    fn kept(choice: MosSelection, history: &[Values]) -> Option<i64> {
        let policy = super::super::checkpoint::Policy { selection: mos_selection(choice), has_val: true };
        let mut state = crate::run::StageState::default();
        for (epoch, values) in history.iter().enumerate() {
            policy.after_epoch(epoch as i64, values, &mut state);
        }
        state.best_epoch.map(|e| e + 1)
    }

    #[test]
    fn the_split_selection_skips_an_epoch_that_labels_nothing_moving() {
        // Epoch 1 labels nothing: every frame without movers scores 1, so its mean over
        // frames is the highest, while the split's moving IoU is 0. Epoch 2 finds movers.
        let epoch =
            |frame: f64, split: f64| Values::from([(Metric::ValMiou, frame), (Metric::ValMiouConfusion, split)]);
        let history = [epoch(0.767, 0.437), epoch(0.716, 0.562), epoch(0.690, 0.540)];
        assert_eq!(kept(MosSelection::Frame, &history), Some(1));
        assert_eq!(kept(MosSelection::Split, &history), Some(2));
    }
}
