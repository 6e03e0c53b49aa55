//! The paper's classical MOS: |v'| > `baselines.mos_threshold` after compensating the
//! current frame with an ego velocity, one row per velocity source.

use crate::baselines::threshold_moving;
use crate::config::EveEstimate;
use crate::egomotion::{compensate, compensate_planar, EgoFit};
use crate::evaluate::context::{Context, MosData};
use crate::evaluate::fits::ransac_paper;
use crate::evaluate::method::{MethodId, MosMethod, MosRows, Scored};
use crate::evaluate::samples::RawSample;
use crate::points::points_to_tensor;
use crate::predict::ClassRow;
use crate::run::Session;
use anyhow::Result;
use tch::Tensor;

/// Where the threshold's ego velocity comes from.
pub enum Source {
    /// RANSAC's speed by the paper's protocol.
    RansacPaper,
    /// The full-frame RANSAC's speed.
    RansacFull,
    /// The full-frame RANSAC's planar velocity: what compensating forward motion only costs.
    RansacFullPlanar,
    /// The velocity pass's speed.
    Pass,
    /// The velocity pass's planar velocity, where it solved for the lateral speed.
    PassPlanar,
    /// The sensor's true planar velocity, where the dataset records it (`motion.csv`, as
    /// the synthetic data does): the threshold with a perfect ego velocity, which a learned
    /// MOS must beat to add anything beyond one.
    TrueVelocity,
}

pub struct Threshold(pub Source);

impl MosMethod for Threshold {
    fn run(&self, cx: &Context, m: &MosData, _notes: &mut Vec<String>) -> Result<Option<MosRows>> {
        let s = cx.s;
        let th = s.cfg().baselines.mos_threshold;
        let samples = m.samples.get(s);
        let speed = |fit: Option<EgoFit>| fit.map_or(0.0, |f| f.forward_speed() as f32);
        let label = |velocity: &dyn Fn(&RawSample) -> [f64; 2]| -> Vec<_> {
            samples.iter().map(|x| (x.frame, planar_threshold(x, velocity(x), th), x.seg.clone())).collect()
        };
        let source = pass_source(s);
        let (id, what, rows) = match self.0 {
            Source::RansacPaper => (
                MethodId::ThresholdRansacPaper,
                "RANSAC speed (paper protocol)".to_string(),
                by_speed(samples, th, |x| speed(ransac_paper(&s.cfg().baselines, x))),
            ),
            Source::RansacFull => {
                let fits = m.full_fits(s);
                (
                    MethodId::ThresholdRansacFull,
                    "RANSAC speed (full frame)".into(),
                    by_speed(samples, th, |x| speed(fits[&x.frame])),
                )
            }
            Source::RansacFullPlanar => {
                let fits = m.full_fits(s);
                (
                    MethodId::ThresholdRansacFullPlanar,
                    "RANSAC velocity (full frame, planar)".into(),
                    label(&|x| fits[&x.frame].map_or([0.0; 2], |f| f.velocity)),
                )
            }
            Source::Pass => (
                MethodId::ThresholdPass,
                format!("{source} speed"),
                by_speed(samples, th, |x| m.speeds[&x.frame].forward),
            ),
            Source::PassPlanar => {
                if !samples.iter().all(|x| m.laterals.contains_key(&x.frame)) {
                    return Ok(None);
                }
                let velocity = |x: &RawSample| [m.laterals[&x.frame] as f64, m.speeds[&x.frame].forward as f64];
                (MethodId::ThresholdPassPlanar, format!("{source} velocity (planar)"), label(&velocity))
            }
            Source::TrueVelocity => {
                let motion = &s.data().motion;
                if !samples.iter().all(|x| motion.contains_key(&x.frame)) {
                    return Ok(None);
                }
                let velocity = |x: &RawSample| [motion[&x.frame].lateral, motion[&x.frame].forward];
                (MethodId::ThresholdTrueVelocity, "the true velocity (planar, motion.csv)".into(), label(&velocity))
            }
        };
        Ok(Some(MosRows { id, name: format!("abs(v') > {th} m/s, {what}"), rows, scored: Scored::Sampled }))
    }
}

/// What the velocity pass's estimates are: the network's, or the selection's in its place.
pub fn pass_source(s: &Session) -> &'static str {
    match s.cfg().model.eve_estimate {
        EveEstimate::Network => "EVE",
        EveEstimate::Selection => "selected",
    }
}

fn by_speed(samples: &[RawSample], th: f64, speed: impl Fn(&RawSample) -> f32) -> Vec<ClassRow> {
    samples.iter().map(|x| (x.frame, compensated_threshold(x, speed(x), th), x.seg.clone())).collect()
}

/// |v'| > threshold after compensating the current frame with `speed`.
pub fn compensated_threshold(x: &RawSample, speed: f32, threshold: f64) -> Vec<i64> {
    let t = points_to_tensor(&x.cur).unsqueeze(0);
    moving_above(&compensate(&t, &Tensor::from_slice(&[speed])), threshold)
}

/// |v'| > threshold after compensating the current frame with the planar `velocity`
/// (lateral, forward).
fn planar_threshold(x: &RawSample, velocity: [f64; 2], threshold: f64) -> Vec<i64> {
    let t = points_to_tensor(&x.cur).unsqueeze(0);
    let v = Tensor::from_slice(&velocity.map(|c| c as f32));
    moving_above(&compensate_planar(&t, &v), threshold)
}

fn moving_above(compensated: &Tensor, threshold: f64) -> Vec<i64> {
    threshold_moving(&Vec::<f32>::try_from(compensated.select(-1, 3).flatten(0, -1)).unwrap(), threshold)
}
