//! The learned-prior consensus: the best-supported full-frame hypothesis within k σ of the
//! learned speed, refitted; k chosen on the validation split (the run's own on other data,
//! `Context::tuning`).

use crate::egomotion::consensus_near;
use crate::evaluate::context::{Context, Learned};
use crate::evaluate::method::{EveEstimate, EveMethod, EveRows, MethodId};
use crate::evaluate::samples::RawSample;
use crate::run::Session;
use anyhow::Result;
use std::collections::HashMap;
use std::time::Instant;

pub struct Consensus;

impl EveMethod for Consensus {
    fn run(&self, cx: &Context, notes: &mut Vec<String>) -> Result<Option<EveRows>> {
        let t0 = Instant::now();
        let (k, note) = choose_window(cx)?;
        eprintln!(
            "evaluate: the consensus window, chosen on the validation split, in {:.1} s",
            t0.elapsed().as_secs_f64()
        );
        notes.push(note);
        let rows = consensus(cx.s, cx.eve.get(cx.s), cx.learned()?, k);
        Ok(Some(EveRows {
            id: MethodId::Consensus,
            name: format!("learned-prior consensus (k = {k})"),
            rows,
            tail: 1.0,
        }))
    }
}

/// The consensus of each frame; the learned speed (and σ) where no hypothesis near it has
/// enough inliers. `learned` holds the learned estimate of every sample's frame.
fn consensus(s: &Session, samples: &[RawSample], learned: &HashMap<u32, Learned>, k: f64) -> Vec<EveEstimate> {
    let a = s.cfg().baselines.full_frame_ransac();
    samples
        .iter()
        .map(|x| {
            let prior = learned[&x.frame];
            let window = k * prior.sigma as f64;
            let fit = consensus_near(
                &x.full,
                prior.speed as f64,
                window,
                s.cfg().baselines.consensus_min_inliers,
                &a,
                x.seed,
            );
            EveEstimate::of_fit_or(x, fit, prior)
        })
        .collect()
}

/// The window's k: the one of `baselines.consensus_windows` with the lowest MAE on the
/// validation split (the smallest on a tie), with the note that says so.
fn choose_window(cx: &Context) -> Result<(f64, String)> {
    let (s, val) = (cx.tuning()?, cx.validation()?);
    let windows = &s.cfg().baselines.consensus_windows;
    let samples = val.samples.get(s);
    if samples.is_empty() {
        return Ok((
            windows[0],
            format!("the validation split{} has no pairs: consensus window k = {}", cx.tuned_on(), windows[0]),
        ));
    }
    let mut best = (f64::INFINITY, windows[0]);
    let mut tried = Vec::new();
    for &k in windows {
        let rows = consensus(s, samples, &val.learned, k);
        let mae = rows.iter().map(|r| (r.speed - r.truth).abs() as f64).sum::<f64>() / rows.len() as f64;
        tried.push(format!("{k}: {mae:.3}"));
        if mae < best.0 {
            best = (mae, k);
        }
    }
    let note = format!(
        "learned-prior consensus: window k·σ, k = {} chosen on the validation split{} ({} pairs; val MAE by k {}); σ is the head's own{}",
        best.1,
        cx.tuned_on(),
        samples.len(),
        tried.join(", "),
        if val.own_sigma {
            String::new()
        } else {
            format!(", here the paper head's validation MAE × sqrt(π/2) = {:.3} m/s", val.fallback_sigma)
        }
    );
    Ok((best.1, note))
}
