//! The staged trainer: EVE training → velocity pass → MOS training, with per-epoch
//! metrics, model selection, atomic checkpoints and exact resume.
//!
//! One stage reads as `train_stage`: start or resume (rank 0 decides, the other ranks
//! follow its `Decision`), then the `Trainer`'s epoch loop, whose hooks validate through
//! the stage's `Objective`, choose the best epoch by its `Selection`, commit the
//! checkpoints with the stage state and call the `Logger`s.

pub mod checkpoint;
pub mod logger;
pub mod objective;
pub mod optim;
mod teacher;
mod trainer;
mod velocities;

pub use velocities::predict_velocities;

use crate::config::StageSettings;
use crate::data::pairs::Pairs;
use crate::data::Split;
use crate::model::Model;
use crate::run::{Session, StageState};
use crate::task::Task;
use crate::weights;
use anyhow::{bail, Context, Result};
use logger::Logger;
use objective::{objective, Objective};
use optim::Adam;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use teacher::Teacher;
use trainer::Trainer;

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

/// How a stage command treats existing outputs (its `--resume` and `--force`).
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct StageOptions {
    /// Continue an interrupted stage from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Redo stages whose outputs already exist.
    #[arg(long)]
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
    if !s.cluster().is_writer() {
        let state = |epochs_done, finished| StageState { epochs_done, finished, ..Default::default() };
        return match Decision::decode(&s.cluster().agree(&Decision::Failed.encode())?) {
            Decision::Fresh => Ok(Start::Fresh),
            Decision::Resume { epochs_done } => Ok(Start::Resume(state(epochs_done, false))),
            Decision::Done { epochs_done } => Ok(Start::Done(state(epochs_done, true))),
            Decision::Failed => {
                bail!("rank {}: rank 0 could not start the {task} stage (its output says why)", s.cluster().rank())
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
    s.cluster().agree(&decision.encode())?;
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
    let stage_dir = s.run().stage_dir(task);
    // A damaged or inconsistent state stops a resume, never a start-over.
    let existing = match s.run().recover(task) {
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
            // Velocity predictions (of the run's data and of any other) and MOS derive
            // from the EVE model being replaced.
            for dir in s.run().velocity_folders()? {
                clear(&dir)?;
            }
            clear(&s.run().stage_dir(Task::Mos))?;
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
    let global_batch = st.batch_size as usize * s.cluster().world();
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
    if s.cfg().precision == crate::config::Precision::Int8 {
        bail!("precision: int8 is for inference only (infer, view, evaluate, compensate, bench --only inference|stream); train in f32 or bf16");
    }
    let start = resume_or_start(s, task, opts)?;
    if let Start::Done(state) = start {
        return Ok(state);
    }
    let obj = objective(s, task)?;
    let settings = s.cfg().stage(task);
    let (train, val) = stage_pairs(s, obj.as_ref(), &settings)?;
    let model = s.model(task);
    model.set_bn_sync(s.cluster().batchnorm_group());
    let mut opt = Adam::new(&model.vs, s.cfg().weight_decay);
    let resumed = matches!(start, Start::Resume(_));
    let mut state = match start {
        Start::Resume(state) => {
            if s.cluster().is_writer() {
                weights::load(&model.vs, &s.run().last(task))?;
                opt.load(&s.run().optimizer(task))?;
            }
            state
        }
        _ => {
            if let (Some(from), true) = (&s.cfg().train.init_from, s.cluster().is_writer()) {
                let best = crate::run::RunDir { root: from.into() }.best(task);
                weights::load(&model.vs, &best)
                    .with_context(|| format!("train.init_from = {from}: cannot start the {task} stage from it"))?;
                println!("{task}: starting from {}", best.display());
            }
            StageState::default()
        }
    };
    // Every replica starts from rank 0's parameters, buffers and optimizer state.
    s.cluster().broadcast_variables(&model.vs)?;
    opt.set_steps(s.cluster().agree(&[opt.steps()])?[0]);
    s.cluster().broadcast(opt.moments())?;
    let teacher = mean_teacher(s, task, &model, resumed)?;
    let policy = checkpoint::Policy { selection: obj.selection(), has_val: !val.pairs.is_empty() };
    let loggers = loggers(s, &format!("{task}/{}", policy.selection.metric))?;
    let mut trainer = Trainer { s, obj: obj.as_ref(), model, teacher, opt, settings, policy, loggers };
    trainer.fit(&mut state, &train, &val, stop)?;
    Ok(state)
}

/// MOS's mean teacher where `train.consistency_weight` asks for one: the student as it
/// starts, or on resume the teacher saved with `last` (rank 0's, on every replica).
fn mean_teacher(s: &Session, task: Task, student: &Model, resumed: bool) -> Result<Option<Teacher>> {
    let t = &s.cfg().train;
    if task != Task::Mos || t.consistency_weight == 0.0 {
        return Ok(None);
    }
    let teacher = Teacher::new(s.model(task), student, t.teacher_decay, t.consistency_weight)?;
    if resumed && s.cluster().is_writer() {
        weights::load(&teacher.model.vs, &s.run().teacher(task))?;
    }
    s.cluster().broadcast_variables(&teacher.model.vs)?;
    Ok(Some(teacher))
}

/// The console on every rank (only rank 0's prints); TensorBoard, with the config as
/// hyperparameters against the `selection` tag, and metrics.jsonl on rank 0.
fn loggers<'a>(s: &'a Session, selection: &str) -> Result<Vec<Box<dyn Logger + 'a>>> {
    let mut out: Vec<Box<dyn Logger + 'a>> = vec![Box::new(logger::Console)];
    if s.cluster().is_writer() {
        let mut board = crate::run::board::Board::open(s.run())?;
        board.config(s.cfg(), &[selection]);
        out.push(Box::new(logger::TensorBoard(board)));
        out.push(Box::new(logger::MetricsFile(s.run())));
    }
    Ok(out)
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
