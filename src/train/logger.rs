//! Where a stage's progress goes: the console, TensorBoard and `metrics.jsonl`, each a
//! `Logger` that the trainer calls at the same points (as Lightning's loggers are).

use crate::metrics::{value, Metric};
use crate::run::board::Board;
use crate::run::{EpochRecord, RunDir, StageState};
use crate::task::Task;
use anyhow::Result;

/// One finished epoch, after its checkpoints were committed.
pub struct EpochEnd<'a> {
    pub record: &'a EpochRecord,
    /// The stage's epochs in all.
    pub epochs: i64,
    /// The objective's summary of the epoch's validation ("val MAE 0.500 m/s").
    pub summary: String,
    /// Whether this epoch is the new best.
    pub best: bool,
    /// Every epoch of the stage so far, this one included.
    pub history: &'a [EpochRecord],
}

/// Hooks a stage calls; each does nothing unless a logger wants it. A logger's failure
/// stops the stage: what it writes is part of the run.
pub trait Logger {
    /// One optimiser step: its loss (the mean over ranks) and learning rate, the step
    /// counted over the stage's epochs.
    fn step(&mut self, _task: Task, _step: usize, _loss: f64, _lr: f64) -> Result<()> {
        Ok(())
    }

    fn epoch(&mut self, _end: &EpochEnd) -> Result<()> {
        Ok(())
    }

    /// The stage has run its last epoch; `key` is its selection metric.
    fn done(&mut self, _task: Task, _key: Metric, _state: &StageState) -> Result<()> {
        Ok(())
    }
}

/// The epoch lines and the closing line on stdout (silenced on all ranks but 0).
pub struct Console;

impl Logger for Console {
    fn epoch(&mut self, e: &EpochEnd) -> Result<()> {
        let done = e.record.epoch + 1;
        println!("{}{}", epoch_line(e.record, e.epochs, &e.summary, e.best), stage_left(e.history, e.epochs - done));
        Ok(())
    }

    fn done(&mut self, task: Task, key: Metric, state: &StageState) -> Result<()> {
        println!("{}", done_line(task, key, state));
        Ok(())
    }
}

/// Per-step loss and learning rate (`<task>/step/…`) and per-epoch scalars in `tb/`.
pub struct TensorBoard(pub Board);

impl Logger for TensorBoard {
    fn step(&mut self, task: Task, step: usize, loss: f64, lr: f64) -> Result<()> {
        self.0.scalar(&format!("{task}/step/train_loss"), loss, step);
        self.0.scalar(&format!("{task}/step/lr"), lr, step);
        Ok(())
    }

    fn epoch(&mut self, e: &EpochEnd) -> Result<()> {
        self.0.epoch(e.record);
        Ok(())
    }
}

/// `metrics.jsonl`, rewritten from the stage states after each commit, so that a resumed
/// stage never duplicates or loses a line (`RunDir::recover` rewrites it too, where a
/// crash came between a commit and this).
pub struct MetricsFile<'a>(pub &'a RunDir);

impl Logger for MetricsFile<'_> {
    fn epoch(&mut self, _: &EpochEnd) -> Result<()> {
        self.0.write_metrics()
    }

    fn done(&mut self, _: Task, _: Metric, _: &StageState) -> Result<()> {
        self.0.write_metrics()
    }
}

/// "; about 3.2 min left in the stage": the epochs to go at the mean epoch time so far
/// (nothing after the last).
fn stage_left(history: &[EpochRecord], epochs_left: i64) -> String {
    let times: Vec<f64> =
        history.iter().map(|r| value(&r.values, Metric::EpochTimeS)).filter(|t| t.is_finite()).collect();
    if epochs_left <= 0 || times.is_empty() {
        return String::new();
    }
    let left = times.iter().sum::<f64>() / times.len() as f64 * epochs_left as f64;
    format!("; about {} left in the stage", crate::progress::duration(left))
}

/// The console line of one epoch.
fn epoch_line(r: &EpochRecord, epochs: i64, summary: &str, best: bool) -> String {
    let v = |k: Metric| value(&r.values, k);
    format!(
        "{} epoch {}/{epochs}: loss {:.4}, {summary}, lr {:.1e}, bn {:.3}, {:.1}s{}",
        r.stage,
        r.epoch + 1,
        v(Metric::TrainLoss),
        v(Metric::Lr),
        v(Metric::BnMomentum),
        v(Metric::EpochTimeS),
        if best { " *best" } else { "" }
    )
}

/// What training bought: the selection metric after the first epoch and at the best.
fn done_line(task: Task, key: Metric, state: &StageState) -> String {
    let first = state.history.first().map_or(f64::NAN, |r| value(&r.values, key));
    let epochs = state.epochs_done;
    format!(
        "{task}: done after {epochs} epoch{}; {key} {first:.4} after epoch 1, best {:.4} (epoch {} of {epochs})",
        if epochs == 1 { "" } else { "s" },
        state.best_value.unwrap_or(f64::NAN),
        state.best_epoch.map_or(0, |e| e + 1)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(values: &[(Metric, f64)]) -> EpochRecord {
        EpochRecord { stage: Task::Eve, epoch: 2, values: values.iter().copied().collect() }
    }

    #[test]
    fn the_epoch_line_counts_from_one_and_marks_the_best() {
        let r = record(&[
            (Metric::TrainLoss, 1.23456),
            (Metric::Lr, 0.001),
            (Metric::BnMomentum, 0.05),
            (Metric::EpochTimeS, 12.34),
        ]);
        assert_eq!(
            epoch_line(&r, 10, "val MAE 0.500 m/s", true),
            "eve epoch 3/10: loss 1.2346, val MAE 0.500 m/s, lr 1.0e-3, bn 0.050, 12.3s *best"
        );
        assert!(!epoch_line(&r, 10, "x", false).contains("best"));
    }

    #[test]
    fn the_time_left_in_a_stage_is_the_mean_epoch_time_times_the_epochs_to_go() {
        let h = [record(&[(Metric::EpochTimeS, 20.0)]), record(&[(Metric::EpochTimeS, 40.0)])];
        assert_eq!(stage_left(&h, 3), "; about 90 s left in the stage");
        assert_eq!(stage_left(&h, 6), "; about 3.0 min left in the stage");
        assert_eq!(stage_left(&h[..1], 2), "; about 40 s left in the stage");
        assert_eq!(stage_left(&h, 0), "");
        assert_eq!(stage_left(&[record(&[])], 2), "", "no epoch time, no estimate");
    }

    #[test]
    fn a_missing_value_prints_as_nan_rather_than_a_number() {
        assert!(epoch_line(&record(&[]), 1, "x", false).contains("loss NaN"));
    }

    #[test]
    fn the_done_line_names_the_best_epoch_counting_from_one() {
        let state = StageState {
            epochs_done: 3,
            best_epoch: Some(1),
            best_value: Some(0.25),
            history: vec![record(&[(Metric::ValMae, 0.9)])],
            finished: true,
            files: Default::default(),
        };
        assert_eq!(
            done_line(Task::Eve, Metric::ValMae, &state),
            "eve: done after 3 epochs; val_mae 0.9000 after epoch 1, best 0.2500 (epoch 2 of 3)"
        );
    }
}
