//! The learned MOS on every point of the frame, as `infer --frames` labels a recording:
//! the paper's protocol scores the N points it samples, a robot needs all of them. Each
//! point is predicted in `DEFAULT_VOTES` chunks of N points or more and labelled moving
//! where its mean probability is above 0.5; each frame is compensated with the deployed
//! estimate (the mean of `DEFAULT_VOTES` EVE predictions, then the selection where the run
//! has one), not with the velocity pass's.

use crate::evaluate::context::{Context, MosData};
use crate::evaluate::method::{MethodId, MosMethod, MosRows, Scored};
use crate::predict::{history, Deployable, Estimates, Predictor, DEFAULT_VOTES};
use crate::task::Task;
use anyhow::{Context as _, Result};

pub struct FullFrame;

impl MosMethod for FullFrame {
    fn run(&self, cx: &Context, m: &MosData, notes: &mut Vec<String>) -> Result<Option<MosRows>> {
        let s = cx.s;
        if !s.has_best(Task::Mos)? {
            return Ok(None);
        }
        let net = Deployable::from_run(s.cfg(), s.run(), s.cfg().model.neighbours, s.device())?;
        let predictor = Predictor::new(&net, s.cfg(), s.device(), DEFAULT_VOTES);
        let (a, frames) = (s.cfg().data.frame_interval, &s.data().frames);
        let mut known = Estimates::new();
        let mut rows = Vec::new();
        for &(t, _) in &m.samples.pairs {
            let cur = &frames[&t];
            let truth = cur.labels.as_ref().with_context(|| format!("frame {t} has no labels"))?;
            let (prev, older) = history(cur, a, |k| frames.get(&k)).map_err(anyhow::Error::msg)?;
            let (_, prob) = predictor.frame((cur, prev, older), s.cfg().seed as u64, &mut known);
            rows.push((
                t,
                prob.iter().map(|&p| (p > 0.5) as i64).collect(),
                truth.iter().map(|&l| crate::data::sampling::label_index(l)).collect(),
            ));
        }
        notes.push(format!(
            "{NAME}: every point of the frame, as `infer --frames` labels it ({DEFAULT_VOTES} predictions a point or more, moving where their mean probability is above 0.5), each frame compensated with its deployed ego estimate; the other rows score the {} sampled points",
            s.cfg().num_point
        ));
        Ok(Some(MosRows { id: MethodId::LearnedMosFullFrame, name: NAME.into(), rows, scored: Scored::Frame }))
    }
}

const NAME: &str = "RadarMOSEVE (learned), every point of the frame";
