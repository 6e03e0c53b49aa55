//! The tables of the methods' rows over a subset of the evaluated frames: all, each
//! difficulty category, the turning frames.

use super::method::{EveEstimate, EveRows, MosRows};
use super::results::{CategoryResults, EveRow, MosRow, Subset};
use crate::data::categories::Category;
use crate::data::motion::Motion;
use crate::metrics::{Calibration, EveMetrics, MosMetrics};
use crate::run::Session;
use std::collections::BTreeMap;

pub fn eve_rows(methods: &[EveRows], motion: &BTreeMap<u32, Motion>, keep: &dyn Fn(u32) -> bool) -> Vec<EveRow> {
    methods
        .iter()
        .map(|m| {
            let kept: Vec<&EveEstimate> = m.rows.iter().filter(|r| keep(r.frame)).collect();
            let column = |f: fn(&EveEstimate) -> f32| kept.iter().map(|r| f(r)).collect::<Vec<f32>>();
            let (p, t, sigma) = (column(|r| r.speed), column(|r| r.truth), column(|r| r.sigma));
            EveRow {
                id: m.id,
                method: m.name.clone(),
                metrics: EveMetrics::compute(&p, &t),
                calibration: Calibration::compute_with_tail(&p, &t, &sigma, m.tail),
                lateral_mae: lateral_mae(&kept, motion),
            }
        })
        .collect()
}

/// The mean lateral error over the frames with a lateral estimate and a true motion; none
/// where the method gives no lateral speed or no frame has a true motion.
fn lateral_mae(rows: &[&EveEstimate], motion: &BTreeMap<u32, Motion>) -> Option<f64> {
    let errors: Vec<f64> = rows
        .iter()
        .filter(|r| !r.lateral.is_nan())
        .filter_map(|r| Some((r.lateral as f64 - motion.get(&r.frame)?.lateral).abs()))
        .collect();
    (!errors.is_empty()).then(|| errors.iter().sum::<f64>() / errors.len() as f64)
}

pub fn mos_rows(methods: &[MosRows], keep: &dyn Fn(u32) -> bool) -> Vec<MosRow> {
    methods
        .iter()
        .map(|m| MosRow {
            id: m.id,
            method: m.name.clone(),
            metrics: MosMetrics::of_frames(
                m.rows.iter().filter(|r| keep(r.0)).map(|(_, p, t)| (p.as_slice(), t.as_slice())),
            ),
        })
        .collect()
}

/// The tables over the evaluated frames `keep` selects; none when it selects none.
pub fn subset(
    motion: &BTreeMap<u32, Motion>,
    eve: &[EveRows],
    mos: &[MosRows],
    keep: &dyn Fn(u32) -> bool,
) -> Option<Subset> {
    let eve_pairs = eve.first().map_or(0, |m| m.rows.iter().filter(|r| keep(r.frame)).count());
    let mos_pairs = mos.first().map_or(0, |m| m.rows.iter().filter(|r| keep(r.0)).count());
    let mos = if mos_pairs > 0 { mos_rows(mos, keep) } else { Vec::new() };
    (eve_pairs > 0).then(|| Subset { eve_pairs, mos_pairs, eve: eve_rows(eve, motion, keep), mos })
}

/// The tables per difficulty category of the current frame (categories with no
/// evaluated frame are left out, and said so).
pub fn per_category(s: &Session, eve: &[EveRows], mos: &[MosRows], notes: &mut Vec<String>) -> Vec<CategoryResults> {
    let cats = &s.data().categories;
    if cats.is_empty() {
        return Vec::new();
    }
    let mut out = Vec::new();
    for c in Category::ALL {
        match subset(&s.data().motion, eve, mos, &|f| cats.get(&f) == Some(&c)) {
            Some(tables) => out.push(CategoryResults { category: c, tables }),
            None => notes.push(format!("no {c} frames among the evaluated ones")),
        }
    }
    let uncategorised = eve.first().map_or(0, |m| m.rows.iter().filter(|r| !cats.contains_key(&r.frame)).count());
    if uncategorised > 0 {
        notes.push(format!("{uncategorised} evaluated frames have no category in frames.csv"));
    }
    notes.push("categories (frames.csv): moving-dominated, moving points form a larger consistent Doppler set than the static world; sparse, few static points; normal, the rest".into());
    out
}
