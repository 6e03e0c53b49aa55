//! Running trained networks: over evaluation batches (with the paper's metrics), over
//! whole frames of a recording (`Predictor`), as the deployable pair of best models
//! (`Deployable`), and on tensors from a file (`forward`).

mod deploy;
mod forward;
mod frame;
pub mod selection;
mod stream;
mod trust;

pub use crate::model::EgoEstimate;
pub use deploy::Deployable;
pub use forward::forward_file;
pub use frame::{history, Estimates, Predictor, DEFAULT_VOTES};
pub use stream::{Stream, StreamOutput};
pub use trust::{Flag, Limits, Trust};

use crate::data::loader::Batches;
use crate::data::sampling::Batch;
use crate::data::{Speeds, Weighed};
use crate::distributed::Cluster;
use crate::metrics::{EveMetrics, MosMetrics};
use crate::model::{EveOutput, Model, Trace};
use crate::progress::Progress;
use crate::run::Session;
use crate::task::Task;
use anyhow::Result;
use std::collections::HashMap;
use std::sync::Arc;
use tch::{Device, Kind, Tensor};

/// Runs a model over batches in eval mode, returning (frames, output) per batch. The torch
/// seed is set first, so random FPS starts repeat from one evaluation to the next.
pub fn predict(model: &Model, batches: impl Iterator<Item = Batch>, device: Device, seed: i64) -> Vec<(Batch, Tensor)> {
    tch::manual_seed(seed);
    tch::no_grad(|| {
        batches
            .map(|b| {
                let out = model.forward(&b.x1.to_device(device), &b.x2.to_device(device), false, &mut Trace::off());
                (b, out.to_device(Device::Cpu))
            })
            .collect()
    })
}

/// The evaluation batches of `pairs`, and a bar over them (validation, the velocity pass
/// and the test tables all run through here).
fn eval_pass(s: &Session, task: Task, pairs: &[(u32, u32)], speeds: Option<&Arc<Speeds>>) -> (Batches, Progress) {
    let batches = s.eval_batches(task, pairs.to_vec(), speeds);
    let bar = Progress::new(format!("{task}: predicting"), batches.len(), "batches", s.cluster().is_writer());
    (batches, bar)
}

/// One EVE prediction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedRow {
    /// (current, previous frame).
    pub frames: (u32, u32),
    pub speed: f32,
    pub truth: f32,
    /// The head's σ (m/s); NaN for the paper's head, which has none.
    pub sigma: f32,
    /// The lateral speed (m/s, to the right) the Doppler-fit head solves for; NaN for the
    /// paper's head.
    pub lateral: f32,
    /// Its σ (m/s); NaN for the paper's head.
    pub lateral_sigma: f32,
}

/// EVE metrics of `model` over the given pairs, with every prediction. In a distributed
/// run each rank predicts its share and every rank gets all rows.
pub fn evaluate_eve(s: &Session, model: &Model, pairs: Vec<(u32, u32)>) -> Result<(EveMetrics, Vec<SpeedRow>)> {
    let (rows, _) = eve_predictions(s, model, pairs, false)?;
    let (p, t): (Vec<f32>, Vec<f32>) = rows.iter().map(|r| (r.speed, r.truth)).unzip();
    Ok((EveMetrics::compute(&p, &t), rows))
}

/// Every EVE prediction of `model` over the given pairs, as `evaluate_eve`, and with
/// `weighed` the points of each pair's current frame that the Doppler-fit head weighed
/// (none for the paper's head; every rank must ask alike).
pub fn eve_predictions(
    s: &Session,
    model: &Model,
    pairs: Vec<(u32, u32)>,
    weighed: bool,
) -> Result<(Vec<SpeedRow>, Option<Vec<Weighed>>)> {
    let weighed = weighed && s.cfg().model.eve_head == crate::config::EveHead::DopplerFit;
    let mut local = Vec::new();
    let mut local_weighed = Vec::new();
    let (batches, bar) = eval_pass(s, Task::Eve, &pairs, None);
    for (b, out) in predict(model, batches.inspect(|_| bar.advance()), s.device(), s.cfg().seed) {
        let out = EveOutput::of(&out);
        let speed = out.forward.reshape([-1]);
        let nan = || speed.full_like(f64::NAN);
        let sigma = out.sigma.map_or_else(nan, |x| x.reshape([-1]));
        let lateral = out.lateral.map_or_else(nan, |x| x.reshape([-1]));
        let lateral_sigma = out.lateral_sigma.map_or_else(nan, |x| x.reshape([-1]));
        let rows = Tensor::stack(&[&speed, &b.speed.reshape([-1]), &sigma, &lateral, &lateral_sigma], 1);
        local.extend(b.frames.iter().copied().zip(rows.unbind(0)));
        if weighed {
            let w = out.static_weight.as_ref().expect("the Doppler-fit head's static weights");
            // The evaluation samples are not augmented: x, y, z as the frame has them.
            let points = Tensor::cat(&[b.x1.narrow(-1, 0, 3), w.unsqueeze(-1)], -1);
            local_weighed.extend(b.frames.iter().copied().zip(points.unbind(0)));
        }
    }
    let all = assemble(s.cluster(), &pairs, local, &[5], Kind::Float)?;
    let all = Vec::<f32>::try_from(all.reshape([-1])).expect("float32 speeds");
    let rows: Vec<SpeedRow> = pairs
        .iter()
        .zip(all.chunks(5))
        .map(|(&frames, v)| SpeedRow {
            frames,
            speed: v[0],
            truth: v[1],
            sigma: v[2],
            lateral: v[3],
            lateral_sigma: v[4],
        })
        .collect();
    if !weighed {
        return Ok((rows, None));
    }
    let all = assemble(s.cluster(), &pairs, local_weighed, &[s.cfg().num_point, 4], Kind::Float)?;
    Ok((rows, Some(all.unbind(0).iter().map(crate::points::tensor_to_points).collect())))
}

/// One MOS prediction: the current frame, predicted and true per-point classes.
pub type ClassRow = (u32, Vec<i64>, Vec<i64>);

/// Every MOS prediction of `model` over the given pairs, compensated with `speeds` (from
/// every rank, as `evaluate_eve`).
pub fn mos_predictions(
    s: &Session,
    model: &Model,
    pairs: Vec<(u32, u32)>,
    speeds: &Arc<Speeds>,
) -> Result<Vec<ClassRow>> {
    let mut local = Vec::new();
    let (batches, bar) = eval_pass(s, Task::Mos, &pairs, Some(speeds));
    for (b, logits) in predict(model, batches.inspect(|_| bar.advance()), s.device(), s.cfg().seed) {
        let rows = Tensor::stack(&[logits.argmax(-1, false), b.seg1], 1);
        local.extend(b.frames.iter().copied().zip(rows.unbind(0)));
    }
    let n = s.cfg().num_point;
    let all = assemble(s.cluster(), &pairs, local, &[2, n], Kind::Int64)?;
    Ok(pairs
        .iter()
        .zip(all.unbind(0))
        .map(|(&(frame, _), r)| {
            let class = |i: i64| Vec::<i64>::try_from(r.get(i)).expect("int64 classes");
            (frame, class(0), class(1))
        })
        .collect())
}

/// The rows of a sharded evaluation, one per pair in the order of `pairs`. Each rank fills
/// the rows of the pairs it predicted and leaves zeros elsewhere; the sum over ranks then
/// holds every row exactly, since each is added to zeros only.
fn assemble(
    cluster: &Cluster,
    pairs: &[(u32, u32)],
    local: Vec<((u32, u32), Tensor)>,
    row: &[i64],
    kind: Kind,
) -> Result<Tensor> {
    let position: HashMap<(u32, u32), i64> = pairs.iter().enumerate().map(|(i, &p)| (p, i as i64)).collect();
    assert_eq!(position.len(), pairs.len(), "evaluation pairs must be distinct");
    let shape: Vec<i64> = [pairs.len() as i64].iter().chain(row).copied().collect();
    let mut all = Tensor::zeros(shape.as_slice(), (kind, Device::Cpu));
    for (pair, values) in local {
        all.get(position[&pair]).copy_(&values.to_kind(kind));
    }
    cluster.sum(&mut all)?;
    Ok(all)
}

/// MOS metrics of `model` over the given pairs, compensated with `speeds`.
pub fn evaluate_mos(s: &Session, model: &Model, pairs: Vec<(u32, u32)>, speeds: &Arc<Speeds>) -> Result<MosMetrics> {
    let rows = mos_predictions(s, model, pairs, speeds)?;
    Ok(MosMetrics::of_frames(rows.iter().map(|(_, p, t)| (p.as_slice(), t.as_slice()))))
}
