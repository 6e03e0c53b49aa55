//! The staged trainer: EVE training → velocity pass → MOS training, with per-epoch
//! metrics, model selection, atomic checkpoints and exact resume.
//!
//! One stage reads as the loop of `train_stage`: start or resume (rank 0 decides, the
//! other ranks follow its `Decision`), then per epoch `EpochStep::train` (the batch
//! loop), validation through the stage's `Objective`, the best-epoch choice by its
//! `Selection`, and the checkpoints staged and committed with the stage state.

pub mod checkpoint;
pub mod objective;
pub mod optim;
mod velocities;

pub use velocities::predict_velocities;

use crate::config::StageSettings;
use crate::data::loader::{batches, EpochPlan};
use crate::data::pairs::Pairs;
use crate::data::Split;
use crate::metrics::{value, Metric, Values};
use crate::model::{Model, Trace};
use crate::progress::Progress;
use crate::run::{EpochRecord, Session, StageState};
use crate::task::Task;
use crate::weights;
use anyhow::{bail, Context, Result};
use objective::{objective, Objective};
use optim::{step_decay, Adam};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Asks a running stage to stop after the current batch (Ctrl-C sets it).
#[derive(Debug, Clone, Default)]
pub struct StopSignal(Arc<AtomicBool>);

impl StopSignal {
    pub fn stop(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// How a stage command treats existing outputs.
#[derive(Debug, Clone, Copy, Default)]
pub struct StageOptions {
    /// Continue an interrupted stage from its last checkpoint.
    pub resume: bool,
    /// Redo a stage whose outputs exist.
    pub force: bool,
}

/// Why a stage stopped early.
#[derive(Debug)]
pub enum Stopped {
    /// The stop signal: `last` holds the last finished epoch; `batches` of the next one
    /// had run (and are discarded).
    Interrupted { task: Task, epochs_done: i64, batches: usize },
}

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Stopped::Interrupted { task, epochs_done, batches } => write!(
                f,
                "interrupted after batch {batches} of epoch {}: the {task} stage has {epochs_done} finished epoch{} saved",
                epochs_done + 1,
                if *epochs_done == 1 { "" } else { "s" }
            ),
        }
    }
}

impl std::error::Error for Stopped {}

/// The torch seed of one stage's epoch on one rank: dropout masks and random FPS starts
/// replay exactly on resume, and differ between ranks. Rank 0 keeps the single-process
/// seeds.
fn epoch_seed(seed: i64, task: Task, epoch: i64, rank: usize) -> i64 {
    let tag = match task {
        Task::Eve => 1,
        Task::Mos => 2,
    };
    let mut path = vec![tag, epoch as u64];
    if rank > 0 {
        path.push(rank as u64);
    }
    crate::rng::Rng::derive(seed as u64, &path).next_u64() as i64 & i64::MAX
}

/// Where a stage begins.
enum Start {
    /// Finished earlier and not forced: nothing to do.
    Done(StageState),
    Resume(StageState),
    Fresh,
}

/// Decides between skipping, resuming and starting over; starting over removes the
/// stage's outputs and, for EVE, everything derived from them. Rank 0 decides from the
/// run folder and the other ranks follow its decision.
fn resume_or_start(s: &Session, task: Task, opts: StageOptions) -> Result<Start> {
    if !s.cluster.is_writer() {
        let state = |epochs_done, finished| StageState { epochs_done, finished, ..Default::default() };
        return match Decision::decode(&s.cluster.agree(&Decision::Failed.encode())?) {
            Decision::Fresh => Ok(Start::Fresh),
            Decision::Resume { epochs_done } => Ok(Start::Resume(state(epochs_done, false))),
            Decision::Done { epochs_done } => Ok(Start::Done(state(epochs_done, true))),
            Decision::Failed => {
                bail!("rank {}: rank 0 could not start the {task} stage (its output says why)", s.cluster.rank())
            }
        };
    }
    let start = writer_start(s, task, opts);
    let decision = match &start {
        Ok(Start::Fresh) => Decision::Fresh,
        Ok(Start::Resume(st)) => Decision::Resume { epochs_done: st.epochs_done },
        Ok(Start::Done(st)) => Decision::Done { epochs_done: st.epochs_done },
        Err(_) => Decision::Failed,
    };
    s.cluster.agree(&decision.encode())?;
    start
}

/// `resume_or_start`'s decision, which rank 0 makes and sends to the other ranks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Decision {
    Fresh,
    Resume { epochs_done: i64 },
    Done { epochs_done: i64 },
    Failed,
}

impl Decision {
    /// As `Cluster::agree` sends it: a code and an epoch count.
    fn encode(self) -> [i64; 2] {
        match self {
            Decision::Fresh => [0, 0],
            Decision::Resume { epochs_done } => [1, epochs_done],
            Decision::Done { epochs_done } => [2, epochs_done],
            Decision::Failed => [3, 0],
        }
    }

    fn decode(codes: &[i64]) -> Decision {
        match *codes {
            [0, _] => Decision::Fresh,
            [1, epochs_done] => Decision::Resume { epochs_done },
            [2, epochs_done] => Decision::Done { epochs_done },
            _ => Decision::Failed,
        }
    }
}

fn writer_start(s: &Session, task: Task, opts: StageOptions) -> Result<Start> {
    let stage_dir = s.run.stage_dir(task);
    // A damaged or inconsistent state stops a resume, never a start-over.
    let existing = match s.run.recover(task) {
        Err(_) if opts.force => None,
        other => other?,
    };
    let start = match existing {
        Some(st) if st.finished && !opts.force => {
            println!(
                "{task}: finished earlier ({} epochs, best epoch {}); skipping (--force redoes it)",
                st.epochs_done,
                st.best_epoch.map_or("none".to_string(), |e| (e + 1).to_string())
            );
            return Ok(Start::Done(st));
        }
        Some(st) if opts.resume && !opts.force => {
            println!("{task}: resuming after epoch {}", st.epochs_done);
            Start::Resume(st)
        }
        Some(st) if !opts.force => bail!(
            "{}: an unfinished {task} stage ({} epochs done); pass --resume to continue it or --force to start over",
            stage_dir.display(),
            st.epochs_done
        ),
        _ => Start::Fresh,
    };
    if let Start::Fresh = start {
        clear(&stage_dir)?;
        if task == Task::Eve {
            // Velocity predictions and MOS derive from the EVE model being replaced.
            clear(&s.run.velocity_pred())?;
            clear(&s.run.stage_dir(Task::Mos))?;
        }
    }
    std::fs::create_dir_all(&stage_dir).with_context(|| format!("cannot create {}", stage_dir.display()))?;
    Ok(start)
}

/// The train and val pairs of a stage, reported with what was dropped.
fn stage_pairs(s: &Session, obj: &dyn Objective, st: &StageSettings) -> Result<(Pairs, Pairs)> {
    let task = obj.task();
    let speeds = obj.speeds().map(|a| a.as_ref());
    let (train, val) = (s.pairs(task, Split::Train, speeds), s.pairs(task, Split::Val, speeds));
    println!(
        "{task}: {} train pairs (dropped {}), {} val pairs (dropped {})",
        train.pairs.len(),
        train.dropped_summary(),
        val.pairs.len(),
        val.dropped_summary()
    );
    let global_batch = st.batch_size as usize * s.cluster.world();
    if train.pairs.len() < global_batch {
        bail!("{task}: {} train pairs, fewer than one batch of {global_batch}", train.pairs.len());
    }
    if val.pairs.is_empty() {
        println!("{task}: warning: no val pairs; `best` will be the last epoch");
    }
    Ok((train, val))
}

/// Trains one stage. Returns the stage state; a stop signal returns a `Stopped` error.
pub fn train_stage(s: &Session, task: Task, opts: StageOptions, stop: &StopSignal) -> Result<StageState> {
    let start = resume_or_start(s, task, opts)?;
    if let Start::Done(state) = start {
        return Ok(state);
    }
    let obj = objective(s, task)?;
    let st = s.cfg.stage(task);
    let (train, val) = stage_pairs(s, obj.as_ref(), &st)?;
    let model = s.model(task);
    model.set_bn_sync(s.cluster.batchnorm_group());
    let mut opt = Adam::new(&model.vs, s.cfg.weight_decay);
    let mut state = match start {
        Start::Resume(state) => {
            if s.cluster.is_writer() {
                weights::load(&model.vs, &s.run.last(task))?;
                opt.load(&s.run.optimizer(task))?;
            }
            state
        }
        _ => StageState::default(),
    };
    // Every replica starts from rank 0's parameters, buffers and optimizer state.
    s.cluster.broadcast_variables(&model.vs)?;
    opt.set_steps(s.cluster.agree(&[opt.steps()])?[0]);
    s.cluster.broadcast(opt.moments())?;
    let mut board = s.cluster.is_writer().then(|| crate::run::board::Board::open(&s.run)).transpose()?;
    if let Some(b) = &mut board {
        let selection = format!("{task}/{}", obj.selection().metric);
        b.config(&s.cfg, &[selection.as_str()]);
    }
    let policy = checkpoint::Policy { selection: obj.selection(), has_val: !val.pairs.is_empty() };
    for epoch in state.epochs_done..st.epochs {
        let t0 = Instant::now();
        tch::manual_seed(epoch_seed(s.cfg.seed, task, epoch, s.cluster.rank()));
        let lr = step_decay(st.learning_rate, s.cfg.lr_decay, st.step_size, s.cfg.train.lr_floor, epoch);
        let t = &s.cfg.train;
        let bn = step_decay(t.bn_momentum, s.cfg.lr_decay, st.step_size, t.bn_momentum_floor, epoch);
        model.set_bn_momentum(bn);
        let step = EpochStep { s, obj: obj.as_ref(), model: &model, settings: &st, epoch, lr };
        let (mut values, samples) = step.train(&mut opt, &train, state.epochs_done, stop, board.as_mut())?;
        let train_time = t0.elapsed().as_secs_f64();
        let t_val = Instant::now();
        values.extend(obj.validate(s, &model, val.pairs.clone())?);
        values.insert(Metric::ValTimeS, t_val.elapsed().as_secs_f64());
        values.insert(Metric::Lr, lr);
        values.insert(Metric::BnMomentum, bn);
        values.insert(Metric::EpochTimeS, t0.elapsed().as_secs_f64());
        values.insert(Metric::TrainSamplesPerS, samples as f64 / train_time.max(1e-9));
        let saves = policy.after_epoch(epoch, &values, &mut state);
        let record = EpochRecord { stage: task, epoch, values };
        let best = saves.contains(&checkpoint::Save::Best);
        state.epochs_done = epoch + 1;
        state.history.push(record.clone());
        let left = stage_left(&state.history, st.epochs - state.epochs_done);
        println!("{}{left}", epoch_line(&record, st.epochs, &obj.summary(&record.values), best));
        if s.cluster.is_writer() {
            let staged = checkpoint::stage(s, task, &model, &opt, &saves)?;
            s.run.commit(task, &mut state, &staged)?;
        }
        if let Some(board) = &mut board {
            board.epoch(&record);
        }
    }
    state.finished = true;
    if s.cluster.is_writer() {
        s.run.save_state(task, &state)?;
    }
    println!("{}", done_line(task, policy.selection.metric, &state));
    Ok(state)
}

/// One epoch's batch loop of one stage.
struct EpochStep<'a> {
    s: &'a Session,
    obj: &'a dyn Objective,
    model: &'a Model,
    settings: &'a StageSettings,
    epoch: i64,
    lr: f64,
}

impl EpochStep<'_> {
    /// Trains on every batch of the epoch's plan (this rank's slice of each); returns the
    /// mean of each logged loss over all ranks and the number of samples all ranks saw.
    /// `saved` is the epoch count `last` holds, for messages.
    /// Each step's loss and learning rate go to `board` under `<task>/step/…`, the step
    /// counted over the stage's epochs.
    fn train(
        &self,
        opt: &mut Adam,
        train: &Pairs,
        saved: i64,
        stop: &StopSignal,
        mut board: Option<&mut crate::run::board::Board>,
    ) -> Result<(Values, usize)> {
        let (s, task, device) = (self.s, self.obj.task(), self.s.device);
        let plan = EpochPlan {
            pairs: train.pairs.clone(),
            batch_size: self.settings.batch_size as usize,
            drop_last: true,
            shuffle: true,
            seed: s.cfg.seed as u64,
            epoch: self.epoch as u64,
            shard: s.cluster.shard(),
        };
        let loader = batches(s.data.clone(), s.spec(task, true, self.obj.speeds()), plan);
        let first_step = self.epoch as usize * loader.len();
        let step_tags = [format!("{task}/step/train_loss"), format!("{task}/step/lr")];
        let label = format!("{task} epoch {}/{}", self.epoch + 1, self.settings.epochs);
        let bar = Progress::new(label, loader.len(), "batches", s.cluster.is_writer());
        let mut sums = Values::new();
        let (mut n_batches, mut samples) = (0usize, 0usize);
        // The time spent in the loader's `next`: what the model waited for its data.
        let (mut data_wait, mut asked) = (0.0, Instant::now());
        for b in loader {
            data_wait += asked.elapsed().as_secs_f64();
            let (x1, x2) = (b.x1.to_device(device), b.x2.to_device(device));
            let seg = b.seg1.to_device(device);
            let out = self.model.forward(&x1, &x2, true, &mut Trace::off());
            if let Some(failure) = self.model.take_sync_failure() {
                bail!(failure);
            }
            let (loss, parts) = self.obj.loss(&out, &b, &x1, &seg);
            opt.zero_grad();
            loss.backward();
            let step = s.cluster.step_values(loss.double_value(&[]), &parts, stop.is_set())?;
            if !step.loss.is_finite() {
                bail!(
                    "{task} epoch {}: the loss is {} at batch {} (frames {:?}); stopping. `last` keeps epoch {saved}",
                    self.epoch + 1,
                    step.loss,
                    n_batches + 1,
                    b.frames,
                );
            }
            let t_reduce = Instant::now();
            s.cluster.average_gradients(&self.model.vs)?;
            if s.cluster.world() > 1 {
                *sums.entry(Metric::AllreduceMsPerStep).or_default() += t_reduce.elapsed().as_secs_f64() * 1e3;
            }
            opt.step(self.lr);
            s.cluster.broadcast_buffers(&self.model.vs)?;
            *sums.entry(Metric::TrainLoss).or_default() += step.loss;
            for (k, v) in parts.iter().map(|p| p.0).zip(step.parts) {
                *sums.entry(k).or_default() += v;
            }
            if let Some(board) = board.as_mut() {
                board.scalar(&step_tags[0], step.loss, first_step + n_batches);
                board.scalar(&step_tags[1], self.lr, first_step + n_batches);
            }
            n_batches += 1;
            samples += b.frames.len() * s.cluster.world();
            bar.advance();
            bar.say(format!("loss {:.4}", step.loss));
            if step.stop {
                return Err(Stopped::Interrupted { task, epochs_done: saved, batches: n_batches }.into());
            }
            asked = Instant::now();
        }
        drop(bar);
        let mut means: Values = sums.iter().map(|(k, v)| (*k, v / n_batches.max(1) as f64)).collect();
        means.insert(Metric::DataWaitS, data_wait);
        Ok((means, samples))
    }
}

/// "; about 3.2 min left in the stage": the epochs to go at the mean epoch time so far
/// (nothing after the last).
fn stage_left(history: &[EpochRecord], epochs_left: i64) -> String {
    let times: Vec<f64> =
        history.iter().map(|r| value(&r.values, Metric::EpochTimeS)).filter(|t| t.is_finite()).collect();
    if epochs_left <= 0 || times.is_empty() {
        return String::new();
    }
    let left = times.iter().sum::<f64>() / times.len() as f64 * epochs_left as f64;
    format!("; about {} left in the stage", crate::progress::duration(left))
}

/// The console line of one epoch.
fn epoch_line(r: &EpochRecord, epochs: i64, summary: &str, best: bool) -> String {
    let v = |k: Metric| value(&r.values, k);
    format!(
        "{} epoch {}/{epochs}: loss {:.4}, {summary}, lr {:.1e}, bn {:.3}, {:.1}s{}",
        r.stage,
        r.epoch + 1,
        v(Metric::TrainLoss),
        v(Metric::Lr),
        v(Metric::BnMomentum),
        v(Metric::EpochTimeS),
        if best { " *best" } else { "" }
    )
}

/// What training bought: the selection metric after the first epoch and at the best.
fn done_line(task: Task, key: Metric, state: &StageState) -> String {
    let first = state.history.first().map_or(f64::NAN, |r| value(&r.values, key));
    let epochs = state.epochs_done;
    format!(
        "{task}: done after {epochs} epoch{}; {key} {first:.4} after epoch 1, best {:.4} (epoch {} of {epochs})",
        if epochs == 1 { "" } else { "s" },
        state.best_value.unwrap_or(f64::NAN),
        state.best_epoch.map_or(0, |e| e + 1)
    )
}

/// Removes a stage output of this run that is about to be replaced, saying so.
fn clear(dir: &Path) -> Result<()> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("cannot clear {}", dir.display()))?;
        println!("removed {} (outdated by this stage)", dir.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(values: &[(Metric, f64)]) -> EpochRecord {
        EpochRecord { stage: Task::Eve, epoch: 2, values: values.iter().copied().collect() }
    }

    #[test]
    fn the_epoch_line_counts_from_one_and_marks_the_best() {
        let r = record(&[
            (Metric::TrainLoss, 1.23456),
            (Metric::Lr, 0.001),
            (Metric::BnMomentum, 0.05),
            (Metric::EpochTimeS, 12.34),
        ]);
        assert_eq!(
            epoch_line(&r, 10, "val MAE 0.500 m/s", true),
            "eve epoch 3/10: loss 1.2346, val MAE 0.500 m/s, lr 1.0e-3, bn 0.050, 12.3s *best"
        );
        assert!(!epoch_line(&r, 10, "x", false).contains("best"));
    }

    #[test]
    fn the_time_left_in_a_stage_is_the_mean_epoch_time_times_the_epochs_to_go() {
        let h = [record(&[(Metric::EpochTimeS, 20.0)]), record(&[(Metric::EpochTimeS, 40.0)])];
        assert_eq!(stage_left(&h, 3), "; about 90 s left in the stage");
        assert_eq!(stage_left(&h, 6), "; about 3.0 min left in the stage");
        assert_eq!(stage_left(&h[..1], 2), "; about 40 s left in the stage");
        assert_eq!(stage_left(&h, 0), "");
        assert_eq!(stage_left(&[record(&[])], 2), "", "no epoch time, no estimate");
    }

    #[test]
    fn a_missing_value_prints_as_nan_rather_than_a_number() {
        assert!(epoch_line(&record(&[]), 1, "x", false).contains("loss NaN"));
    }

    #[test]
    fn the_done_line_names_the_best_epoch_counting_from_one() {
        let state = StageState {
            epochs_done: 3,
            best_epoch: Some(1),
            best_value: Some(0.25),
            history: vec![record(&[(Metric::ValMae, 0.9)])],
            finished: true,
            files: Default::default(),
        };
        assert_eq!(
            done_line(Task::Eve, Metric::ValMae, &state),
            "eve: done after 3 epochs; val_mae 0.9000 after epoch 1, best 0.2500 (epoch 2 of 3)"
        );
    }

    #[test]
    fn every_start_decision_survives_its_encoding() {
        for d in
            [Decision::Fresh, Decision::Resume { epochs_done: 7 }, Decision::Done { epochs_done: 12 }, Decision::Failed]
        {
            assert_eq!(Decision::decode(&d.encode()), d);
        }
        assert_eq!(Decision::decode(&[9, 0]), Decision::Failed, "an unknown code is a failure");
    }

    #[test]
    fn epoch_seeds_differ_by_seed_stage_epoch_and_rank() {
        let mut seen = std::collections::BTreeSet::new();
        for seed in [3108, 3109] {
            for task in [Task::Eve, Task::Mos] {
                for epoch in 0..50 {
                    for rank in 0..3 {
                        assert!(seen.insert(epoch_seed(seed, task, epoch, rank)), "{seed} {task} {epoch} {rank}");
                    }
                }
            }
        }
    }
}
