//! The threshold with the velocity pass's speed, then propagated over objects
//! (`baselines::propagate_over_clusters`): labels are per object, so the rule is given
//! objects too. The cluster radius is chosen on the validation split (the run's own on
//! other data, `Context::tuning`).

use super::threshold::{compensated_threshold, pass_source};
use crate::baselines::propagate_over_clusters;
use crate::data::Speeds;
use crate::evaluate::context::{Context, MosData};
use crate::evaluate::method::{MethodId, MosMethod, MosRows, Scored};
use crate::evaluate::samples::RawSample;
use crate::metrics::MosMetrics;
use anyhow::Result;

const NAME: &str = "propagated over clusters";

pub struct Propagated;

impl MosMethod for Propagated {
    fn run(&self, cx: &Context, m: &MosData, notes: &mut Vec<String>) -> Result<Option<MosRows>> {
        let s = cx.s;
        let th = s.cfg().baselines.mos_threshold;
        let (radius, note) = choose_radius(cx, m, th)?;
        notes.push(note);
        let rows =
            m.samples.get(s).iter().map(|x| (x.frame, propagated(x, &m.speeds, th, radius), x.seg.clone())).collect();
        let name = format!("abs(v') > {th} m/s, {} speed, {NAME}", pass_source(s));
        Ok(Some(MosRows { id: MethodId::ThresholdPassPropagated, name, rows, scored: Scored::Sampled }))
    }
}

fn propagated(x: &RawSample, speeds: &Speeds, threshold: f64, radius: f64) -> Vec<i64> {
    propagate_over_clusters(&x.cur, &compensated_threshold(x, speeds[&x.frame].forward, threshold), radius)
}

/// The one of `baselines.cluster_radii` with the highest per-frame mIoU on the validation
/// split (the smallest on a tie), with the note that says so.
fn choose_radius(cx: &Context, m: &MosData, threshold: f64) -> Result<(f64, String)> {
    let radii = &cx.s.cfg().baselines.cluster_radii;
    let samples = m.val.get(cx.tuning()?);
    if samples.is_empty() {
        return Ok((
            radii[0],
            format!("{NAME}: the validation split{} has no MOS pairs: radius {} m", cx.tuned_on(), radii[0]),
        ));
    }
    let mut best = (f64::NEG_INFINITY, radii[0]);
    let mut tried = Vec::new();
    for &r in radii {
        let rows: Vec<(Vec<i64>, &[i64])> =
            samples.iter().map(|x| (propagated(x, &m.val_speeds, threshold, r), &x.seg[..])).collect();
        let miou = MosMetrics::of_frames(rows.iter().map(|(p, t)| (p.as_slice(), *t))).iou_per_frame.mean;
        tried.push(format!("{r}: {miou:.3}"));
        if miou > best.0 {
            best = (miou, r);
        }
    }
    let note = format!(
        "{NAME}: the threshold's labels, then every point of a cluster (single linkage within r m) labelled as most of its points; r = {} m chosen on the validation split{} ({} pairs; val mIoU by r {})",
        best.1,
        cx.tuned_on(),
        samples.len(),
        tried.join(", ")
    );
    Ok((best.1, note))
}
