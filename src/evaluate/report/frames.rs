//! The rows the tables were computed from, one line per method and frame, for the
//! diagnoses that the tables' means hide (which frames a method misses, and why).

use crate::data::categories::Category;
use crate::evaluate::{EveRows, MosRows};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// `method,frame,category,speed,truth,sigma,lateral`: each method's estimate of each frame.
pub fn eve_csv(methods: &[EveRows], categories: &BTreeMap<u32, Category>) -> String {
    let mut out = String::from("method,frame,category,speed,truth,sigma,lateral\n");
    for m in methods {
        for r in &m.rows {
            let id = m.id.key();
            let c = categories.get(&r.frame).map_or("", |c| c.name());
            let _ = writeln!(out, "{id},{},{c},{},{},{},{}", r.frame, r.speed, r.truth, r.sigma, r.lateral);
        }
    }
    out
}

/// `method,frame,category,points,moving,labelled_moving,true_moving`: each method's
/// labels of each frame as counts (true moving: labelled moving and moving), from which
/// the frame's moving recall, precision and IoU follow.
pub fn mos_csv(methods: &[MosRows], categories: &BTreeMap<u32, Category>) -> String {
    let mut out = String::from("method,frame,category,points,moving,labelled_moving,true_moving\n");
    for m in methods {
        let id = m.id.key();
        for (frame, pred, truth) in &m.rows {
            let c = categories.get(frame).map_or("", |c| c.name());
            let count = |f: &dyn Fn(i64, i64) -> bool| pred.iter().zip(truth).filter(|(p, t)| f(**p, **t)).count();
            let _ = writeln!(
                out,
                "{id},{frame},{c},{},{},{},{}",
                truth.len(),
                count(&|_, t| t == 1),
                count(&|p, _| p == 1),
                count(&|p, t| p == 1 && t == 1)
            );
        }
    }
    out
}
