//! The learned MOS model's row.

use crate::evaluate::context::{Context, MosData};
use crate::evaluate::method::{MethodId, MosMethod, MosRows, Scored};
use crate::predict::mos_predictions;
use crate::task::Task;
use anyhow::Result;

pub struct Network;

impl MosMethod for Network {
    fn run(&self, cx: &Context, m: &MosData, notes: &mut Vec<String>) -> Result<Option<MosRows>> {
        let s = cx.s;
        if !s.has_best(Task::Mos)? {
            notes.push("no learned MOS row: the run has no MOS model".into());
            return Ok(None);
        }
        let model = s.model(Task::Mos);
        s.load_best(Task::Mos, &model)?;
        let rows = mos_predictions(s, &model, m.samples.pairs.clone(), &m.speeds)?;
        Ok(Some(MosRows {
            id: MethodId::LearnedMos,
            name: "RadarMOSEVE (learned)".into(),
            rows,
            scored: Scored::Sampled,
        }))
    }
}
