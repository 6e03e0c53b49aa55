//! The learned EVE model's row.

use crate::config::EveHead;
use crate::evaluate::context::Context;
use crate::evaluate::method::{EveEstimate, EveMethod, EveRows, MethodId};
use anyhow::Result;

pub struct Network;

impl EveMethod for Network {
    fn run(&self, cx: &Context, _notes: &mut Vec<String>) -> Result<Option<EveRows>> {
        let (id, name) = match cx.s.cfg().model.eve_head {
            EveHead::Regress => (MethodId::Learned, "RadarMOSEVE (learned)"),
            EveHead::DopplerFit => (MethodId::LearnedDopplerFit, "RadarMOSEVE, Doppler-fit head (learned)"),
        };
        let rows = cx.predicted()?.iter().map(EveEstimate::of).collect();
        Ok(Some(EveRows { id, name: name.into(), rows, tail: 1.0 }))
    }
}
