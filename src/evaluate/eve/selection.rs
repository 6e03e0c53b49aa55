//! The learned selection among a frame's consistent sets (`predict::selection`) over the
//! learned model's estimates.

use crate::data::Split;
use crate::evaluate::context::Context;
use crate::evaluate::method::{EveEstimate, EveMethod, EveRows, MethodId};
use crate::predict::{evaluate_eve, selection};
use crate::task::Task;
use anyhow::Result;

const NAME: &str = "learned selection among consistent sets";

pub struct Selection;

impl EveMethod for Selection {
    /// The run's own selector where the velocity pass fitted it (`model.eve_estimate:
    /// selection`), else one fitted here as the pass would, on the learned model's train
    /// and validation predictions of the run's own data (`Context::tuning`).
    fn run(&self, cx: &Context, notes: &mut Vec<String>) -> Result<Option<EveRows>> {
        let s = cx.s;
        let (selector, note) = match s.run().selector()? {
            Some(selector) => (selector, "the run's own, fitted by its velocity pass".to_string()),
            None => {
                let tuning = cx.tuning()?;
                let pairs = tuning.pairs(Task::Eve, Split::Train, None).pairs;
                let (_, train) = evaluate_eve(tuning, cx.eve_model()?, pairs)?;
                let (selector, note) = selection::fit(tuning, &train, &cx.validation()?.rows)?;
                (selector, format!("{note}; on the train and validation splits{}", cx.tuned_on()))
            }
        };
        notes.push(format!("{NAME}: {note}"));
        let rows = selection::apply(&selector, s, cx.predicted()?).iter().map(EveEstimate::of).collect();
        Ok(Some(EveRows { id: MethodId::Selection, name: NAME.into(), rows, tail: selector.scorer.tail as f32 }))
    }
}
