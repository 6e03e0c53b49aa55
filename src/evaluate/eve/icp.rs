//! ICP's row: the speed of the rigid motion aligning frame t onto t − a.

use crate::evaluate::context::Context;
use crate::evaluate::fits::icp_fit;
use crate::evaluate::method::{EveEstimate, EveMethod, EveRows, MethodId};
use anyhow::Result;

pub struct Icp;

impl EveMethod for Icp {
    fn run(&self, cx: &Context, notes: &mut Vec<String>) -> Result<Option<EveRows>> {
        let (s, dt) = (cx.s, cx.s.cfg().data.pair_dt());
        let rows = cx
            .eve
            .get(s)
            .iter()
            .map(|x| {
                let speed = icp_fit(&s.cfg().baselines, x).map_or(0.0, |f| f.forward_speed(dt) as f32);
                EveEstimate { frame: x.frame, speed, truth: x.speed, sigma: f32::NAN, lateral: f32::NAN }
            })
            .collect();
        notes.push(format!(
            "ICP aligns frame t onto t-{} over {dt} s (data.frame_rate_hz)",
            s.cfg().data.frame_interval
        ));
        Ok(Some(EveRows { id: MethodId::Icp, name: "ICP (point-to-point)".into(), rows, tail: 1.0 }))
    }
}
