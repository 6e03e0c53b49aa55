//! The `Trainer`: one stage's epoch loop, with its hooks at fixed points and its loggers
//! (as Lightning's Trainer owns the loop that a LightningModule only fills in). The stage's
//! `Objective` gives the loss, the validation and the selection; the trainer does the rest.
//!
//! Per batch: forward, loss, backward, then `after_backward` (the step's values agreed by
//! every rank, the NaN check, the gradients averaged), the optimiser step and
//! `after_step` (the buffers broadcast, the loggers). Per epoch: the schedule first, then
//! the batches, then `after_epoch` (validation, the checkpoint policy, the commit and the
//! loggers).

use super::checkpoint::{self, Policy};
use super::logger::{EpochEnd, Logger};
use super::objective::Objective;
use super::optim::{step_decay, Adam};
use super::teacher::Teacher;
use super::{epoch_seed, StopSignal, Stopped};
use crate::config::StageSettings;
use crate::data::loader::{batches, EpochPlan};
use crate::data::pairs::Pairs;
use crate::data::sampling::Batch;
use crate::distributed::StepValues;
use crate::metrics::{Metric, Values};
use crate::model::{Model, Trace};
use crate::progress::Progress;
use crate::run::{EpochRecord, Session, StageState};
use anyhow::{bail, Result};
use std::time::Instant;

pub struct Trainer<'a> {
    pub s: &'a Session,
    pub obj: &'a dyn Objective,
    pub model: Model,
    /// MOS's mean teacher, where `train.consistency_weight` asks for one.
    pub teacher: Option<Teacher>,
    pub opt: Adam,
    pub settings: StageSettings,
    pub policy: Policy,
    pub loggers: Vec<Box<dyn Logger + 'a>>,
}

/// The schedule of one epoch.
#[derive(Clone, Copy)]
struct Schedule {
    epoch: i64,
    lr: f64,
    bn_momentum: f64,
}

/// Where the batch loop stands within an epoch.
struct Tally {
    sums: Values,
    batches: usize,
    samples: usize,
    /// The stage's step count at the epoch's first batch.
    first_step: usize,
}

impl Trainer<'_> {
    /// Runs the epochs from `state.epochs_done` on; `state` holds each finished one.
    pub fn fit(&mut self, state: &mut StageState, train: &Pairs, val: &Pairs, stop: &StopSignal) -> Result<()> {
        if state.epochs_done == 0 {
            self.validate_untrained(val, state)?;
        }
        for epoch in state.epochs_done..self.settings.epochs {
            let t0 = Instant::now();
            let schedule = self.before_epoch(epoch);
            let (mut values, samples) = self.train_epoch(schedule, train, state.epochs_done, stop)?;
            values.insert(Metric::TrainSamplesPerS, samples as f64 / t0.elapsed().as_secs_f64().max(1e-9));
            self.after_epoch(schedule, values, t0, val, state)?;
        }
        state.finished = true;
        if self.s.cluster().is_writer() {
            self.s.run().save_state(self.obj.task(), state)?;
        }
        let (task, key) = (self.obj.task(), self.policy.selection.metric);
        self.loggers.iter_mut().try_for_each(|l| l.done(task, key, state))
    }

    /// Epoch 0, where the untrained model is a baseline (`Objective::untrained`): its
    /// validation, kept as the best so far (`best` its weights, committed with the state),
    /// so that a later epoch is kept only where it improves on it. Not in the history:
    /// no training went into it.
    fn validate_untrained(&mut self, val: &Pairs, state: &mut StageState) -> Result<()> {
        let (s, task) = (self.s, self.obj.task());
        let Some(what) = self.obj.untrained().filter(|_| !val.pairs.is_empty()) else { return Ok(()) };
        let values = self.obj.validate(s, &self.model, val.pairs.clone())?;
        let saves = self.policy.after_epoch(-1, &values, state);
        if s.cluster().is_writer() {
            let staged = checkpoint::stage(s, task, self.models(), &self.opt, &saves)?;
            s.run().commit(task, state, &staged)?;
            println!("{task} epoch 0 ({what}): {}", self.obj.summary(&values));
        }
        Ok(())
    }

    /// The student and its teacher, for the checkpoints.
    fn models(&self) -> (&Model, Option<&Model>) {
        (&self.model, self.teacher.as_ref().map(|t| &t.model))
    }

    /// The epoch's seed (dropout masks and random FPS starts replay exactly on resume),
    /// learning rate and BatchNorm momentum.
    fn before_epoch(&self, epoch: i64) -> Schedule {
        let (cfg, st) = (&self.s.cfg(), &self.settings);
        tch::manual_seed(epoch_seed(cfg.seed, self.obj.task(), epoch, self.s.cluster().rank()));
        let lr = step_decay(st.learning_rate, cfg.lr_decay, st.step_size, cfg.train.lr_floor, epoch);
        let t = &cfg.train;
        let bn_momentum = step_decay(t.bn_momentum, cfg.lr_decay, st.step_size, t.bn_momentum_floor, epoch);
        self.model.set_bn_momentum(bn_momentum);
        Schedule { epoch, lr, bn_momentum }
    }

    /// Trains on every batch of the epoch's plan (this rank's slice of each); returns the
    /// mean of each logged loss over all ranks and the number of samples all ranks saw.
    /// `saved` is the epoch count `last` holds, for messages.
    fn train_epoch(&mut self, sc: Schedule, train: &Pairs, saved: i64, stop: &StopSignal) -> Result<(Values, usize)> {
        let (s, task) = (self.s, self.obj.task());
        let plan = EpochPlan {
            pairs: train.pairs.clone(),
            batch_size: self.settings.batch_size as usize,
            drop_last: true,
            shuffle: true,
            seed: s.cfg().seed as u64,
            epoch: sc.epoch as u64,
            shard: s.cluster().shard(),
        };
        let loader = batches(s.data().clone(), s.spec(task, true, self.obj.speeds()), plan);
        let label = format!("{task} epoch {}/{}", sc.epoch + 1, self.settings.epochs);
        let bar = Progress::new(label, loader.len(), "batches", s.cluster().is_writer());
        let mut tally =
            Tally { sums: Values::new(), batches: 0, samples: 0, first_step: sc.epoch as usize * loader.len() };
        // The time spent in the loader's `next`: what the model waited for its data.
        let (mut data_wait, mut asked) = (0.0, Instant::now());
        for b in loader {
            data_wait += asked.elapsed().as_secs_f64();
            let (loss, parts) = self.backward(&b)?;
            let step = self.after_backward(&loss, &parts, &b, &mut tally, (sc, saved), stop)?;
            self.opt.step(sc.lr);
            if let Some(teacher) = &self.teacher {
                teacher.update(&self.model);
            }
            self.after_step(&step, &parts, &b, sc, &mut tally)?;
            bar.advance();
            bar.say(format!("loss {:.4}", step.loss));
            if step.stop {
                return Err(Stopped::Interrupted { task, epochs_done: saved, batches: tally.batches }.into());
            }
            asked = Instant::now();
        }
        drop(bar);
        let mut means: Values = tally.sums.iter().map(|(k, v)| (*k, v / tally.batches.max(1) as f64)).collect();
        means.insert(Metric::DataWaitS, data_wait);
        Ok((means, tally.samples))
    }

    /// Forward, loss and backward of one batch: the loss and its logged parts.
    fn backward(&mut self, b: &Batch) -> Result<(tch::Tensor, Vec<(Metric, f64)>)> {
        let device = self.s.device();
        let (x1, x2) = (b.x1.to_device(device), b.x2.to_device(device));
        let seg = b.seg1.to_device(device);
        let out = self.model.forward(&x1, &x2, true, &mut Trace::off());
        if let Some(failure) = self.model.take_sync_failure() {
            bail!(failure);
        }
        let (loss, mut parts) = self.obj.loss(&out, b, &x1, &seg);
        let loss = match &self.teacher {
            Some(teacher) => {
                let consistency = teacher.consistency(&out, &x1, &x2);
                parts.push((Metric::TrainConsistency, consistency.double_value(&[])));
                loss + consistency * teacher.weight
            }
            None => loss,
        };
        self.opt.zero_grad();
        loss.backward();
        Ok((loss, parts))
    }

    /// After backward: the step's loss, logged parts and stop request agreed by every
    /// rank, a non-finite loss refused, and the gradients averaged over the ranks.
    fn after_backward(
        &self,
        loss: &tch::Tensor,
        parts: &[(Metric, f64)],
        b: &Batch,
        tally: &mut Tally,
        (sc, saved): (Schedule, i64),
        stop: &StopSignal,
    ) -> Result<StepValues> {
        let cluster = &self.s.cluster();
        let step = cluster.step_values(loss.double_value(&[]), parts, stop.is_set())?;
        if !step.loss.is_finite() {
            bail!(
                "{} epoch {}: the loss is {} at batch {} (frames {:?}); stopping. `last` keeps epoch {saved}",
                self.obj.task(),
                sc.epoch + 1,
                step.loss,
                tally.batches + 1,
                b.frames,
            );
        }
        let t_reduce = Instant::now();
        cluster.average_gradients(&self.model.vs)?;
        if cluster.world() > 1 {
            *tally.sums.entry(Metric::AllreduceMsPerStep).or_default() += t_reduce.elapsed().as_secs_f64() * 1e3;
        }
        Ok(step)
    }

    /// After the optimiser step: every replica takes rank 0's buffers, as DDP broadcasts
    /// them, and the step is tallied and logged.
    fn after_step(
        &mut self,
        step: &StepValues,
        parts: &[(Metric, f64)],
        b: &Batch,
        sc: Schedule,
        tally: &mut Tally,
    ) -> Result<()> {
        self.s.cluster().broadcast_buffers(&self.model.vs)?;
        *tally.sums.entry(Metric::TrainLoss).or_default() += step.loss;
        for (k, v) in parts.iter().map(|p| p.0).zip(&step.parts) {
            *tally.sums.entry(k).or_default() += v;
        }
        let (task, at) = (self.obj.task(), tally.first_step + tally.batches);
        self.loggers.iter_mut().try_for_each(|l| l.step(task, at, step.loss, sc.lr))?;
        tally.batches += 1;
        tally.samples += b.frames.len() * self.s.cluster().world();
        Ok(())
    }

    /// After the epoch: validation, the checkpoint policy, the checkpoints staged and
    /// committed with the stage state (rank 0), then the loggers.
    fn after_epoch(
        &mut self,
        sc: Schedule,
        mut values: Values,
        t0: Instant,
        val: &Pairs,
        state: &mut StageState,
    ) -> Result<()> {
        let (s, task) = (self.s, self.obj.task());
        let t_val = Instant::now();
        values.extend(self.obj.validate(s, &self.model, val.pairs.clone())?);
        values.insert(Metric::ValTimeS, t_val.elapsed().as_secs_f64());
        values.insert(Metric::Lr, sc.lr);
        values.insert(Metric::BnMomentum, sc.bn_momentum);
        values.insert(Metric::EpochTimeS, t0.elapsed().as_secs_f64());
        let saves = self.policy.after_epoch(sc.epoch, &values, state);
        let record = EpochRecord { stage: task, epoch: sc.epoch, values };
        state.epochs_done = sc.epoch + 1;
        state.history.push(record.clone());
        if s.cluster().is_writer() {
            let staged = checkpoint::stage(s, task, self.models(), &self.opt, &saves)?;
            s.run().commit(task, state, &staged)?;
        }
        let end = EpochEnd {
            record: &record,
            epochs: self.settings.epochs,
            summary: self.obj.summary(&record.values),
            best: saves.contains(&checkpoint::Save::Best),
            history: &state.history,
        };
        self.loggers.iter_mut().try_for_each(|l| l.epoch(&end))
    }
}
