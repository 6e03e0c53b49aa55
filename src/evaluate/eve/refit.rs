//! The Doppler-fit head's estimate refitted on all of the frame's points.

use crate::config::EveHead;
use crate::egomotion::refine_near;
use crate::evaluate::context::Context;
use crate::evaluate::method::{EveEstimate, EveMethod, EveRows, MethodId};
use anyhow::Result;

const NAME: &str = "Doppler-fit head, refitted on the full frame";
const ROUNDS: usize = 3;

pub struct Refit;

impl EveMethod for Refit {
    /// The points within 2σ of the head's speed, refitted (`refine_near`); the head's own
    /// estimate where too few points are near it. Only for the head that gives a σ.
    fn run(&self, cx: &Context, notes: &mut Vec<String>) -> Result<Option<EveRows>> {
        let s = cx.s;
        if s.cfg().model.eve_head != EveHead::DopplerFit {
            return Ok(None);
        }
        let (b, learned) = (&s.cfg().baselines, cx.learned()?);
        let rows = cx
            .eve
            .get(s)
            .iter()
            .map(|x| {
                let estimate = learned[&x.frame];
                let window = (2.0 * estimate.sigma as f64).max(b.ransac_full_threshold);
                let fit = refine_near(
                    &x.full,
                    estimate.speed as f64,
                    window,
                    b.consensus_min_inliers,
                    b.ransac_full_threshold,
                    ROUNDS,
                );
                EveEstimate::of_fit_or(x, fit, estimate)
            })
            .collect();
        notes.push(format!(
            "{NAME}: the points within 2σ (at least {} m/s) of the head's speed, their least squares, then {ROUNDS} refits on the inliers within {} m/s; the head's estimate where fewer than {} points are near it",
            b.ransac_full_threshold, b.ransac_full_threshold, b.consensus_min_inliers
        ));
        Ok(Some(EveRows { id: MethodId::Refit, name: NAME.into(), rows, tail: 1.0 }))
    }
}
