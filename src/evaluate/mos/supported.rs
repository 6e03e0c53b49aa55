//! The threshold with the velocity pass's speed, where a point past it also needs support
//! (`egomotion::Support`): a lone return, whatever its Doppler, is called static. It is
//! the geometry the residual MOS head starts from with `model.mos_support`.

use super::threshold::pass_source;
use crate::egomotion::{compensate, Support};
use crate::evaluate::context::{Context, MosData};
use crate::evaluate::method::{MethodId, MosMethod, MosRows, Scored};
use crate::evaluate::samples::RawSample;
use crate::points::points_to_tensor;
use anyhow::Result;
use tch::Tensor;

pub struct Supported;

impl MosMethod for Supported {
    fn run(&self, cx: &Context, m: &MosData, _notes: &mut Vec<String>) -> Result<Option<MosRows>> {
        let b = &cx.s.cfg().baselines;
        let support = b.support();
        let rows = m
            .samples
            .get(cx.s)
            .iter()
            .map(|x| {
                (x.frame, supported_threshold(x, m.speeds[&x.frame].forward, b.mos_threshold, support), x.seg.clone())
            })
            .collect();
        let name = format!(
            "abs(v') > {} m/s, {} speed, unsupported points static ({} m, {} m/s)",
            b.mos_threshold,
            pass_source(cx.s),
            support.radius,
            support.doppler
        );
        Ok(Some(MosRows { id: MethodId::ThresholdPassSupported, name, rows, scored: Scored::Sampled }))
    }
}

/// |v'| > threshold after compensating the current frame with `speed`, and supported by
/// a point of the whole frame, compensated alike.
fn supported_threshold(x: &RawSample, speed: f32, threshold: f64, support: Support) -> Vec<i64> {
    let compensated = |p: &[[f32; 4]]| compensate(&points_to_tensor(p).unsqueeze(0), &Tensor::from_slice(&[speed]));
    let (sample, frame) = (compensated(&x.cur), compensated(&x.full));
    let moving = sample.select(-1, 3).abs().gt(threshold).logical_and(&support.of(&sample, &frame));
    Vec::<i64>::try_from(moving.to_kind(tch::Kind::Int64).flatten(0, -1)).expect("int64 labels")
}
