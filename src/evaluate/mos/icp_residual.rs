//! ICP's MOS: a point is moving where it is farther than `baselines.icp_moving_residual`
//! from the previous frame once the frames are aligned.

use crate::evaluate::context::{Context, MosData};
use crate::evaluate::fits::icp_fit;
use crate::evaluate::method::{MethodId, MosMethod, MosRows, Scored};
use anyhow::Result;

pub struct IcpResidual;

impl MosMethod for IcpResidual {
    fn run(&self, cx: &Context, m: &MosData, _notes: &mut Vec<String>) -> Result<Option<MosRows>> {
        let s = cx.s;
        let r = s.cfg().baselines.icp_moving_residual;
        let rows = m
            .samples
            .get(s)
            .iter()
            .map(|x| {
                let moving = match icp_fit(&s.cfg().baselines, x) {
                    Some(f) => f.residuals.iter().map(|d| (*d > r) as i64).collect(),
                    None => vec![0; x.seg.len()],
                };
                (x.frame, moving, x.seg.clone())
            })
            .collect();
        Ok(Some(MosRows {
            id: MethodId::IcpResidual,
            name: format!("ICP residual > {r} m"),
            rows,
            scored: Scored::Sampled,
        }))
    }
}
