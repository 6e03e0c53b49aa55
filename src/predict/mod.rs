//! Running trained networks: over evaluation batches (with the paper's metrics), over
//! whole frames of a recording (`Predictor`), as the deployable pair of best models
//! (`Deployable`), and on tensors from a file (`forward`).

mod deploy;
mod forward;
mod frame;
mod stream;

pub use deploy::Deployable;
pub use forward::forward_file;
pub use frame::Predictor;
pub use stream::{Stream, StreamOutput};

use crate::data::sampling::Batch;
use crate::metrics::{EveMetrics, MosAccumulator, MosMetrics};
use crate::model::{Model, Trace};
use crate::run::Session;
use crate::task::Task;
use std::collections::BTreeMap;
use std::sync::Arc;
use tch::{Device, Tensor};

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

/// One EVE prediction: (current, previous frame), predicted and true speed.
pub type SpeedRow = ((u32, u32), f32, f32);

/// EVE metrics of `model` over the given pairs, with every prediction.
pub fn evaluate_eve(s: &Session, model: &Model, pairs: Vec<(u32, u32)>) -> (EveMetrics, Vec<SpeedRow>) {
    let mut rows = Vec::new();
    for (b, out) in predict(model, s.eval_batches(Task::Eve, pairs, None), s.device, s.cfg.seed) {
        let pred = Vec::<f32>::try_from(out.flatten(0, -1)).expect("float32 speeds");
        let truth = Vec::<f32>::try_from(b.speed.flatten(0, -1)).expect("float32 speeds");
        for ((f, p), t) in b.frames.iter().zip(pred).zip(truth) {
            rows.push((*f, p, t));
        }
    }
    let (p, t): (Vec<f32>, Vec<f32>) = rows.iter().map(|r| (r.1, r.2)).unzip();
    (EveMetrics::compute(&p, &t), rows)
}

/// One MOS prediction: the current frame, predicted and true per-point classes.
pub type ClassRow = (u32, Vec<i64>, Vec<i64>);

/// Every MOS prediction of `model` over the given pairs, compensated with `speeds`.
pub fn mos_predictions(
    s: &Session,
    model: &Model,
    pairs: Vec<(u32, u32)>,
    speeds: &Arc<BTreeMap<u32, f32>>,
) -> Vec<ClassRow> {
    let mut rows = Vec::new();
    for (b, logits) in predict(model, s.eval_batches(Task::Mos, pairs, Some(speeds)), s.device, s.cfg.seed) {
        let pred = logits.argmax(-1, false);
        for (i, &(frame, _)) in b.frames.iter().enumerate() {
            let p = Vec::<i64>::try_from(pred.get(i as i64)).expect("int64 classes");
            let t = Vec::<i64>::try_from(b.seg1.get(i as i64)).expect("int64 labels");
            rows.push((frame, p, t));
        }
    }
    rows
}

/// The MOS metrics of rows of predictions.
pub fn mos_metrics<'a>(rows: impl IntoIterator<Item = &'a ClassRow>) -> MosMetrics {
    let mut acc = MosAccumulator::default();
    for (_, p, t) in rows {
        acc.add_frame(p, t);
    }
    acc.finish()
}

/// MOS metrics of `model` over the given pairs, compensated with `speeds`.
pub fn evaluate_mos(
    s: &Session,
    model: &Model,
    pairs: Vec<(u32, u32)>,
    speeds: &Arc<BTreeMap<u32, f32>>,
) -> MosMetrics {
    mos_metrics(&mos_predictions(s, model, pairs, speeds))
}
