//! RANSAC's rows (Kellner 2013): by the paper's protocol, and on the full frame.

use crate::evaluate::context::Context;
use crate::evaluate::fits::{ransac_full, ransac_paper};
use crate::evaluate::method::{EveEstimate, EveMethod, EveRows, MethodId};
use anyhow::Result;

pub struct Paper;

impl EveMethod for Paper {
    fn run(&self, cx: &Context, _notes: &mut Vec<String>) -> Result<Option<EveRows>> {
        let rows =
            cx.eve.get(cx.s).iter().map(|x| EveEstimate::of_fit(x, ransac_paper(&cx.s.cfg().baselines, x))).collect();
        Ok(Some(EveRows {
            id: MethodId::RansacPaper,
            name: "RANSAC, paper protocol (Kellner 2013)".into(),
            rows,
            tail: 1.0,
        }))
    }
}

pub struct FullFrame;

impl EveMethod for FullFrame {
    fn run(&self, cx: &Context, notes: &mut Vec<String>) -> Result<Option<EveRows>> {
        let s = cx.s;
        let rows = cx.eve.get(s).iter().map(|x| EveEstimate::of_fit(x, ransac_full(&s.cfg().baselines, x))).collect();
        let b = &s.cfg().baselines;
        notes.push(format!(
            "RANSAC, paper protocol: the {} resampled points the network sees, {} hypotheses, inliers within {} m/s; \
             full frame: every point, inliers within {} m/s, hypotheses until a clean sample is found with probability {} \
             (at most {}), both refitted by least squares on their inliers; σ from the refit",
            s.cfg().num_point,
            b.ransac_iterations,
            b.ransac_threshold,
            b.ransac_full_threshold,
            b.ransac_confidence,
            b.ransac_max_iterations
        ));
        Ok(Some(EveRows { id: MethodId::RansacFull, name: "RANSAC, full frame".into(), rows, tail: 1.0 }))
    }
}
