//! The paper's tables for a run as a library: the learned models next to the classical
//! baselines, each a method (`EveMethod`, `MosMethod`) in its own file under `eve/` and
//! `mos/`, named by a `MethodId`, registered once below. A method computes every evaluated
//! frame's estimate or labels; `tables` computes the metrics over all frames, each
//! category and the turning frames; `report` writes them as Markdown and TensorBoard.
//! What the methods share (the samples of a split, the learned predictions, the
//! validation split) is computed once, where a method first asks for it (`Context`).

pub mod context;
mod eve;
mod fits;
pub mod method;
mod mos;
pub mod origins;
pub mod report;
pub mod results;
pub mod samples;
mod tables;

use crate::data::motion::{Motion, TURNING_YAW_RATE};
use crate::data::Split;
use crate::run::Session;
use anyhow::Result;
use context::Context;
pub use method::MethodId;
use method::{EveMethod, MosMethod};
pub use method::{EveRows, MosRows};
pub use results::{Results, TurningResults};
use std::time::Instant;

/// The EVE table's rows, in order: a new method is its file, its `MethodId` and a line here.
const EVE: &[&dyn EveMethod] =
    &[&eve::Network, &eve::RansacPaper, &eve::RansacFull, &eve::Consensus, &eve::Selection, &eve::Icp, &eve::Refit];

/// The MOS table's rows, in order, registered as the EVE rows are.
const MOS: &[&dyn MosMethod] = &[
    &mos::Network,
    &mos::FullFrame,
    &mos::Threshold(mos::Source::RansacPaper),
    &mos::Threshold(mos::Source::RansacFull),
    &mos::Threshold(mos::Source::RansacFullPlanar),
    &mos::IcpResidual,
    &mos::Threshold(mos::Source::Pass),
    &mos::Propagated,
    &mos::Supported,
    &mos::Threshold(mos::Source::PassPlanar),
    &mos::Threshold(mos::Source::TrueVelocity),
    &mos::AllStatic,
];

/// The tables of an evaluation, and the per-frame rows they were computed from.
pub struct Evaluation {
    pub results: Results,
    pub eve: Vec<EveRows>,
    pub mos: Vec<MosRows>,
}

pub fn evaluate(s: &Session, split: Split) -> Result<Evaluation> {
    let cx = Context::new(s, split)?;
    let mut notes = vec![
        format!(
            "{} samples of {} points per frame pair, drawn as in training (seed {})",
            split, s.cfg().num_point, s.cfg().seed
        ),
        "MOS IoU (frame): the reference's per-frame IoU averaged over frames; IoU (confusion): over the whole split"
            .into(),
        "accuracy per class is the class recall over all points, as the reference computes it; acc (all points) is correct points over all points, the reference's \"test Accuracy\"".into(),
        "F1 is computed from the confusion matrix of the whole split, not per frame".into(),
    ];
    let mut eve = Vec::new();
    for method in EVE {
        eve.extend(timed(|| method.run(&cx, &mut notes), |r: &EveRows| (r.name.clone(), r.rows.len()))?);
    }
    let mos_data = cx.mos(&mut notes)?;
    let mut mos = Vec::new();
    if let Some(m) = &mos_data {
        for method in MOS {
            mos.extend(timed(|| method.run(&cx, m, &mut notes), |r: &MosRows| (r.name.clone(), r.rows.len()))?);
        }
    }
    let th = s.cfg().baselines.mos_threshold;
    let origins =
        mos_data.as_ref().and_then(|m| origins::table(s.data(), m.samples.get(s), &mos, th, s.cfg().data.doppler));
    if let Some(errors) = &origins {
        notes.push(format!("errors by origin (origins.csv): a static origin's share of points called moving; a mover's share missed, split at |v'| = {th} m/s with the sensor's true velocity (motion.csv), which the threshold with the true velocity cannot see below"));
        for e in errors.iter().filter(|e| e.unmatched > 0) {
            notes.push(format!(
                "errors by origin, {}: {} scored points were not found in their frame, or their frame has no origins, and are left out",
                e.method, e.unmatched
            ));
        }
    }
    let categories = tables::per_category(s, &eve, &mos, &mut notes);
    let motion = &s.data().motion;
    let turning = tables::subset(motion, &eve, &mos, &|f| motion.get(&f).is_some_and(Motion::turning))
        .map(|tables| TurningResults { yaw_rate_above: TURNING_YAW_RATE, tables });
    if !motion.is_empty() {
        notes.push(format!(
            "lateral MAE: against the sensor's true lateral speed (motion.csv); turning frames: |yaw rate| > {TURNING_YAW_RATE} rad/s, {} of the evaluated ones",
            turning.as_ref().map_or(0, |t| t.tables.eve_pairs)
        ));
    }
    let results = Results {
        split,
        eve_pairs: cx.eve.pairs.len(),
        mos_pairs: mos_data.as_ref().map_or(0, |m| m.samples.pairs.len()),
        eve: tables::eve_rows(&eve, motion, &|_| true),
        mos: tables::mos_rows(&mos, &|_| true),
        categories,
        turning,
        origins,
        notes,
    };
    Ok(Evaluation { results, eve, mos })
}

/// Runs one method, and says on stderr when its row is done: an evaluation of a long
/// split takes minutes, row by row.
fn timed<R>(run: impl FnOnce() -> Result<Option<R>>, what: impl Fn(&R) -> (String, usize)) -> Result<Option<R>> {
    let t0 = Instant::now();
    let rows = run()?;
    if let Some((name, pairs)) = rows.as_ref().map(what) {
        eprintln!("evaluate: {name}: {pairs} pairs in {:.1} s", t0.elapsed().as_secs_f64());
    }
    Ok(rows)
}
