//! What an epoch leaves on disk, decided apart from the writing: the policy says which
//! checkpoints an epoch saves (`last` and the optimizer always, `best` when the epoch is
//! the best so far by the stage's `Selection`), `stage` writes them as staged files, and
//! `RunDir::commit` makes them durable as one set with the stage state.

use super::optim::Adam;
use crate::metrics::{Selection, Values};
use crate::model::Model;
use crate::run::{RunDir, Session, StageState};
use crate::task::Task;
use crate::weights;
use anyhow::Result;
use std::path::PathBuf;

/// A checkpoint an epoch saves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Save {
    /// The weights and the optimizer after the epoch, for `--resume`.
    Last,
    /// The weights of the best epoch so far.
    Best,
}

/// The checkpoint decision of one stage.
#[derive(Debug, Clone, Copy)]
pub struct Policy {
    pub selection: Selection,
    /// Without validation pairs no score is defined and `best` follows the last epoch.
    pub has_val: bool,
}

impl Policy {
    /// What `epoch`, which logged `values`, saves; a new best is recorded in `state`.
    pub fn after_epoch(&self, epoch: i64, values: &Values, state: &mut StageState) -> Vec<Save> {
        let score = self.selection.score(values).filter(|_| self.has_val);
        if self.selection.better(score, state.best_value, self.has_val) {
            state.best_epoch = Some(epoch);
            state.best_value = score;
            vec![Save::Last, Save::Best]
        } else {
            vec![Save::Last]
        }
    }
}

/// Writes `saves` as staged files for `RunDir::commit`; returns their final paths. A
/// mean teacher is saved with `last`, for an exact resume.
pub fn stage(
    s: &Session,
    task: Task,
    (model, teacher): (&Model, Option<&Model>),
    opt: &Adam,
    saves: &[Save],
) -> Result<Vec<PathBuf>> {
    let mut paths = vec![];
    for save in saves {
        match save {
            Save::Last => {
                let (last, optimizer) = (s.run().last(task), s.run().optimizer(task));
                weights::save(&model.vs, &RunDir::staged(&last))?;
                opt.save(&RunDir::staged(&optimizer))?;
                paths.extend([last, optimizer]);
                if let Some(teacher) = teacher {
                    let path = s.run().teacher(task);
                    weights::save(&teacher.vs, &RunDir::staged(&path))?;
                    paths.push(path);
                }
            }
            Save::Best => {
                let best = s.run().best(task);
                weights::save(&model.vs, &RunDir::staged(&best))?;
                paths.push(best);
            }
        }
    }
    Ok(paths)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::{Direction, Metric};

    fn mae(v: f64) -> Values {
        Values::from([(Metric::ValMae, v)])
    }

    #[test]
    fn every_epoch_saves_last_and_a_new_best_saves_best_too() {
        let policy =
            Policy { selection: Selection { metric: Metric::ValMae, direction: Direction::Lowest }, has_val: true };
        let mut state = StageState::default();
        assert_eq!(policy.after_epoch(0, &mae(0.9), &mut state), [Save::Last, Save::Best]);
        assert_eq!(policy.after_epoch(1, &mae(1.2), &mut state), [Save::Last]);
        assert_eq!(policy.after_epoch(2, &mae(0.4), &mut state), [Save::Last, Save::Best]);
        assert_eq!((state.best_epoch, state.best_value), (Some(2), Some(0.4)));
        // An undefined metric never displaces a defined best.
        assert_eq!(policy.after_epoch(3, &mae(f64::NAN), &mut state), [Save::Last]);
        assert_eq!(state.best_epoch, Some(2));
    }

    #[test]
    fn without_validation_best_follows_the_last_epoch() {
        let policy =
            Policy { selection: Selection { metric: Metric::ValMae, direction: Direction::Lowest }, has_val: false };
        let mut state = StageState::default();
        for epoch in 0..3 {
            assert_eq!(policy.after_epoch(epoch, &mae(0.5 + epoch as f64), &mut state), [Save::Last, Save::Best]);
        }
        assert_eq!((state.best_epoch, state.best_value), (Some(2), None));
    }
}
