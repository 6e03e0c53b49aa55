//! The staged trainer: EVE training → velocity compensation pass → MOS training, with
//! per-epoch metrics, model selection, atomic checkpoints and exact resume.

pub mod optim;
pub mod progress;
pub mod run;

use crate::config::{Config, StageSettings};
use crate::data::loader::{batches, EpochPlan};
use crate::data::pairs::{eve_pairs, mos_pairs, predictable_frames, Pairs};
use crate::data::sampling::{Augment, Batch, SampleSpec};
use crate::data::{Dataset, Split};
use crate::loss::{eve_loss, mos_loss};
use crate::metrics::{EveMetrics, MosAccumulator, MosMetrics};
use crate::model::{Model, Task, Trace};
use crate::weights;
use anyhow::{bail, Context, Result};
use optim::{step_decay, Adam};
use progress::Progress;
use run::{EpochRecord, RunDir, StageState};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;
use tch::{Device, Tensor};

/// Set by Ctrl-C; the trainer stops after the current batch.
pub static INTERRUPTED: AtomicBool = AtomicBool::new(false);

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
    /// Ctrl-C: `last` holds the last finished epoch.
    Interrupted { task: Task, epochs_done: i64 },
}

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Stopped::Interrupted { task, epochs_done } => {
                write!(f, "interrupted: the {task} stage has {epochs_done} finished epochs saved")
            }
        }
    }
}

impl std::error::Error for Stopped {}

/// The torch seed of one stage's epoch: dropout masks and random FPS starts replay exactly
/// on resume.
fn epoch_seed(cfg: &Config, task: Task, epoch: i64) -> i64 {
    let tag = match task {
        Task::Eve => 1,
        Task::Mos => 2,
    };
    crate::rng::Rng::derive(cfg.seed as u64, &[tag, epoch as u64]).next_u64() as i64 & i64::MAX
}

/// Everything a stage needs, shared by the stage commands.
pub struct Session {
    pub cfg: Config,
    pub run: RunDir,
    pub data: Arc<Dataset>,
    pub device: Device,
}

impl Session {
    /// Opens the run of `cfg` (`<train.out_dir>/<experiment>`), recording its config.
    pub fn open(cfg: Config, force: bool) -> Result<Session> {
        let run = RunDir::for_config(&cfg);
        run.bind_config(&cfg, force)?;
        Session::with_run(cfg, run)
    }

    /// A session on an existing run folder, with the config it holds (plus overrides).
    pub fn existing(dir: &Path, overrides: &[String]) -> Result<Session> {
        let run = RunDir { root: dir.to_path_buf() };
        let cfg = Config::load(Some(&run.config_path()), overrides)
            .with_context(|| format!("{}: not a run folder", dir.display()))?;
        Session::with_run(cfg, run)
    }

    fn with_run(cfg: Config, run: RunDir) -> Result<Session> {
        let device = crate::device::init_runtime(&cfg)?;
        let data = Arc::new(crate::data::moseve::read(Path::new(&cfg.data_path)).with_context(|| {
            format!(
                "data_path = {}: cannot read the dataset (make one with `radarmoseve synth --out DIR`)",
                cfg.data_path
            )
        })?);
        Ok(Session { cfg, run, data, device })
    }

    fn pairs(&self, task: Task, split: Split, speeds: Option<&BTreeMap<u32, f32>>) -> Pairs {
        let d = &self.cfg.data;
        match (task, speeds) {
            (Task::Mos, Some(s)) => {
                mos_pairs(&self.data, split, d.frame_interval, d.min_static_points, &|f| s.contains_key(&f))
            }
            _ => eve_pairs(&self.data, split, d.frame_interval, d.min_static_points, true),
        }
    }

    fn spec(&self, task: Task, train: bool, speeds: Option<&Arc<BTreeMap<u32, f32>>>) -> SampleSpec {
        let d = &self.cfg.data;
        let augment = train.then(|| match task {
            Task::Eve => Augment { scale: Some((d.scale_range[0], d.scale_range[1])), shift: None, speed_noise: 0.0 },
            Task::Mos => Augment { scale: None, shift: Some(d.shift), speed_noise: d.speed_noise },
        });
        SampleSpec { num_point: self.cfg.num_point as usize, augment, compensation: speeds.cloned() }
    }

    /// Evaluation samples of `task` (uncompensated for EVE, compensated with `speeds` for
    /// MOS): the same points every time.
    pub fn eval_batches(
        &self,
        task: Task,
        pairs: Vec<(u32, u32)>,
        speeds: Option<&Arc<BTreeMap<u32, f32>>>,
    ) -> crate::data::loader::Batches {
        let plan = EpochPlan::evaluation(pairs, self.cfg.stage(task).batch_size as usize, self.cfg.seed as u64);
        batches(self.data.clone(), self.spec(task, false, speeds), plan)
    }

    /// Loads the velocity predictions of the compensation pass.
    pub fn predicted_speeds(&self) -> Result<Arc<BTreeMap<u32, f32>>> {
        let dir = self.run.velocity_pred();
        if !dir.is_dir() {
            bail!("{}: no velocity predictions; run `radarmoseve compensate` (or `pipeline`) first", dir.display());
        }
        let mut out = BTreeMap::new();
        for p in crate::data::list_files(&dir, "txt")? {
            let n: u32 = p
                .file_stem()
                .and_then(|s| s.to_str())
                .and_then(|s| s.parse().ok())
                .with_context(|| format!("{}: not a frame file", p.display()))?;
            let text = std::fs::read_to_string(&p)?;
            let v: f32 = text.trim().parse().with_context(|| format!("{}: not a speed", p.display()))?;
            out.insert(n, v);
        }
        Ok(Arc::new(out))
    }

    /// Builds the stage's network, moved to the session's device.
    pub fn model(&self, task: Task) -> Model {
        tch::manual_seed(self.cfg.seed);
        Model::new(task, &self.cfg, self.device)
    }
}

/// Runs a model over batches in eval mode, returning (frames, output) per batch.
fn predict(model: &Model, batches: impl Iterator<Item = Batch>, device: Device, seed: i64) -> Vec<(Batch, Tensor)> {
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

/// EVE metrics of `model` over the given pairs.
pub fn evaluate_eve(s: &Session, model: &Model, pairs: Vec<(u32, u32)>) -> (EveMetrics, Vec<SpeedRow>) {
    let mut rows = Vec::new();
    for (b, out) in predict(model, s.eval_batches(Task::Eve, pairs, None), s.device, s.cfg.seed) {
        let pred = Vec::<f32>::try_from(out.flatten(0, -1)).unwrap();
        let truth = Vec::<f32>::try_from(b.speed.flatten(0, -1)).unwrap();
        for ((f, p), t) in b.frames.iter().zip(pred).zip(truth) {
            rows.push((*f, p, t));
        }
    }
    let (p, t): (Vec<f32>, Vec<f32>) = rows.iter().map(|r| (r.1, r.2)).unzip();
    (EveMetrics::compute(&p, &t), rows)
}

/// MOS metrics of `model` over the given pairs, compensated with `speeds`.
pub fn evaluate_mos(
    s: &Session,
    model: &Model,
    pairs: Vec<(u32, u32)>,
    speeds: &Arc<BTreeMap<u32, f32>>,
) -> MosMetrics {
    let mut acc = MosAccumulator::default();
    for (b, logits) in predict(model, s.eval_batches(Task::Mos, pairs, Some(speeds)), s.device, s.cfg.seed) {
        let pred = logits.argmax(-1, false);
        for i in 0..b.frames.len() as i64 {
            let p = Vec::<i64>::try_from(pred.get(i)).unwrap();
            let t = Vec::<i64>::try_from(b.seg1.get(i)).unwrap();
            acc.add_frame(&p, &t);
        }
    }
    acc.finish()
}

/// The value model selection looks at, and whether higher is better.
fn selection(task: Task) -> (&'static str, bool) {
    match task {
        Task::Eve => ("val_mae", false),
        Task::Mos => ("val_miou", true),
    }
}

fn eve_values(m: &EveMetrics) -> [(&'static str, f64); 5] {
    [
        ("val_mae", m.mae),
        ("val_mse", m.mse),
        ("val_prec_0.1", m.precision_0_1),
        ("val_prec_0.3", m.precision_0_3),
        ("val_prec_0.5", m.precision_0_5),
    ]
}

fn mos_values(m: &MosMetrics) -> [(&'static str, f64); 8] {
    [
        ("val_miou", m.iou_per_frame.mean),
        ("val_iou_moving", m.iou_per_frame.moving),
        ("val_iou_static", m.iou_per_frame.static_),
        ("val_miou_confusion", m.iou_confusion.mean),
        ("val_f1_moving", m.f1.moving),
        ("val_f1_mean", m.f1.mean),
        ("val_acc_moving", m.accuracy.moving),
        ("val_acc_static", m.accuracy.static_),
    ]
}

/// TensorBoard scalars under `tb/`, flushed every epoch so that a live TensorBoard follows.
struct Board(tensorboard_rs::summary_writer::SummaryWriter);

impl Board {
    fn log(&mut self, r: &EpochRecord) {
        for (k, v) in &r.values {
            self.0.add_scalar(&format!("{}/{k}", r.stage), *v as f32, r.epoch as usize);
        }
        self.0.flush();
    }
}

/// Trains one stage. Returns the stage state; Ctrl-C returns a `Stopped` error.
pub fn train_stage(s: &Session, task: Task, opts: StageOptions) -> Result<StageState> {
    let stage_dir = s.run.stage_dir(task);
    let existing = s.run.state(task)?;
    let mut state = match existing {
        Some(st) if st.finished && !opts.force => {
            println!(
                "{task}: finished earlier ({} epochs, best epoch {:?}); skipping (--force redoes it)",
                st.epochs_done, st.best_epoch
            );
            return Ok(st);
        }
        Some(st) if opts.resume && !opts.force => {
            println!("{task}: resuming after epoch {}", st.epochs_done);
            Some(st)
        }
        Some(st) if !opts.force => bail!(
            "{}: an unfinished {task} stage ({} epochs done); pass --resume to continue it or --force to start over",
            stage_dir.display(),
            st.epochs_done
        ),
        _ => None,
    };
    if state.is_none() {
        clear(&stage_dir)?;
        if task == Task::Eve {
            // Velocity predictions and MOS derive from the EVE model being replaced.
            clear(&s.run.velocity_pred())?;
            clear(&s.run.stage_dir(Task::Mos))?;
        }
    }
    std::fs::create_dir_all(&stage_dir)?;

    let speeds = match task {
        Task::Eve => None,
        Task::Mos => Some(s.predicted_speeds()?),
    };
    let train = s.pairs(task, Split::Train, speeds.as_deref());
    let val = s.pairs(task, Split::Val, speeds.as_deref());
    println!(
        "{task}: {} train pairs (dropped {}), {} val pairs (dropped {})",
        train.pairs.len(),
        train.dropped_summary(),
        val.pairs.len(),
        val.dropped_summary()
    );
    let st: StageSettings = s.cfg.stage(task);
    if train.pairs.len() < st.batch_size as usize {
        bail!("{task}: {} train pairs, fewer than one batch of {}", train.pairs.len(), st.batch_size);
    }
    if val.pairs.is_empty() {
        println!("{task}: warning: no val pairs; `best` will be the last epoch");
    }

    let model = s.model(task);
    let mut opt = Adam::new(&model.vs, s.cfg.weight_decay);
    let start = match &state {
        Some(st) => {
            weights::load(&model.vs, &s.run.last(task))?;
            opt.load(&s.run.optimizer(task))?;
            st.epochs_done
        }
        None => 0,
    };
    let mut state = state.take().unwrap_or(StageState {
        epochs_done: 0,
        best_epoch: None,
        best_value: None,
        history: Vec::new(),
        finished: false,
    });
    let class_weights = Tensor::from_slice(&s.cfg.train.class_weights.map(|w| w as f32)).to_device(s.device);
    let mut board = Board(tensorboard_rs::summary_writer::SummaryWriter::new(s.run.tb()));
    let (key, higher_better) = selection(task);

    for epoch in start..st.epochs {
        let t0 = Instant::now();
        tch::manual_seed(epoch_seed(&s.cfg, task, epoch));
        let lr = step_decay(st.learning_rate, s.cfg.lr_decay, st.step_size, s.cfg.train.lr_floor, epoch);
        let bn =
            step_decay(s.cfg.train.bn_momentum, s.cfg.lr_decay, st.step_size, s.cfg.train.bn_momentum_floor, epoch);
        model.set_bn_momentum(bn);
        let plan = EpochPlan {
            pairs: train.pairs.clone(),
            batch_size: st.batch_size as usize,
            drop_last: true,
            shuffle: true,
            seed: s.cfg.seed as u64,
            epoch: epoch as u64,
        };
        let loader = batches(s.data.clone(), s.spec(task, true, speeds.as_ref()), plan);
        let mut bar = Progress::new(format!("{task} epoch {}/{}", epoch + 1, st.epochs), loader.len());
        let mut sums: BTreeMap<&str, f64> = BTreeMap::new();
        let mut n_batches = 0usize;
        let mut samples = 0usize;
        for b in loader {
            let (x1, x2) = (b.x1.to_device(s.device), b.x2.to_device(s.device));
            let seg = b.seg1.to_device(s.device);
            let out = model.forward(&x1, &x2, true, &mut Trace::off());
            let (loss, parts) = match task {
                Task::Eve => {
                    let l = eve_loss(&out, &b.speed.to_device(s.device), &x1, &seg);
                    let parts =
                        vec![("train_mse", l.mse.double_value(&[])), ("train_doppler", l.doppler.double_value(&[]))];
                    (l.total, parts)
                }
                Task::Mos => (mos_loss(&out, &seg, Some(&class_weights)), vec![]),
            };
            let value = loss.double_value(&[]);
            if !value.is_finite() {
                bar.finish();
                bail!(
                    "{task} epoch {}: the loss is {value} at batch {} (frames {:?}); stopping. `last` keeps epoch {}",
                    epoch + 1,
                    n_batches + 1,
                    b.frames,
                    state.epochs_done
                );
            }
            opt.zero_grad();
            loss.backward();
            opt.step(lr);
            *sums.entry("train_loss").or_default() += value;
            for (k, v) in parts {
                *sums.entry(k).or_default() += v;
            }
            n_batches += 1;
            samples += b.frames.len();
            bar.tick(b.frames.len(), value);
            if INTERRUPTED.load(Ordering::SeqCst) {
                bar.finish();
                return Err(Stopped::Interrupted { task, epochs_done: state.epochs_done }.into());
            }
        }
        bar.finish();
        let train_time = t0.elapsed().as_secs_f64();
        let mut values: BTreeMap<String, f64> =
            sums.iter().map(|(k, v)| (k.to_string(), v / n_batches.max(1) as f64)).collect();
        match task {
            Task::Eve => {
                let (m, _) = evaluate_eve(s, &model, val.pairs.clone());
                values.extend(eve_values(&m).map(|(k, v)| (k.to_string(), v)));
            }
            Task::Mos => {
                let m = evaluate_mos(s, &model, val.pairs.clone(), speeds.as_ref().unwrap());
                values.extend(mos_values(&m).map(|(k, v)| (k.to_string(), v)));
            }
        }
        values.insert("lr".into(), lr);
        values.insert("bn_momentum".into(), bn);
        values.insert("epoch_time_s".into(), t0.elapsed().as_secs_f64());
        values.insert("train_samples_per_s".into(), samples as f64 / train_time.max(1e-9));
        let score = values.get(key).copied().filter(|v| v.is_finite() && !val.pairs.is_empty());
        // Ties go to the later epoch, as the reference selects.
        let better = match (score, state.best_value) {
            (_, None) => true,
            (Some(v), Some(b)) => {
                if higher_better {
                    v >= b
                } else {
                    v <= b
                }
            }
            (None, Some(_)) => val.pairs.is_empty(),
        };
        weights::save(&model.vs, &s.run.last(task))?;
        opt.save(&s.run.optimizer(task))?;
        if better {
            weights::save(&model.vs, &s.run.best(task))?;
            state.best_epoch = Some(epoch);
            state.best_value = score;
        }
        let record = EpochRecord { stage: task, epoch, values };
        println!("{}", epoch_line(&record, st.epochs, better));
        state.epochs_done = epoch + 1;
        state.history.push(record.clone());
        s.run.save_state(task, &state)?;
        board.log(&record);
    }
    state.finished = true;
    s.run.save_state(task, &state)?;
    // What training bought: the selection metric after the first epoch and at the best.
    let first = state.history.first().and_then(|r| r.values.get(key)).copied().unwrap_or(f64::NAN);
    println!(
        "{task}: done; {key} {first:.4} after epoch 1, {:.4} at the best epoch {}",
        state.best_value.unwrap_or(f64::NAN),
        state.best_epoch.map_or(0, |e| e + 1)
    );
    Ok(state)
}

fn epoch_line(r: &EpochRecord, epochs: i64, best: bool) -> String {
    let v = |k: &str| r.values.get(k).copied().unwrap_or(f64::NAN);
    let main = match r.stage {
        Task::Eve => {
            format!("val MAE {:.3} m/s, MSE {:.3}, prec@0.3 {:.2}", v("val_mae"), v("val_mse"), v("val_prec_0.3"))
        }
        Task::Mos => format!(
            "val mIoU {:.3} (moving IoU {:.3}), F1 moving {:.3}",
            v("val_miou"),
            v("val_iou_moving"),
            v("val_f1_moving")
        ),
    };
    format!(
        "{} epoch {}/{epochs}: loss {:.4}, {main}, lr {:.1e}, bn {:.3}, {:.1}s{}",
        r.stage,
        r.epoch + 1,
        v("train_loss"),
        v("lr"),
        v("bn_momentum"),
        v("epoch_time_s"),
        if best { " *best" } else { "" }
    )
}

/// The compensation pass: the best EVE model predicts the speed of every frame of every
/// split that has frame t − a, written to `velocity_pred/` in the run (never the dataset).
pub fn compensate(s: &Session, force: bool) -> Result<usize> {
    let dir = s.run.velocity_pred();
    if dir.exists() && !force {
        println!("compensate: {} exists; skipping (--force redoes it)", dir.display());
        return Ok(0);
    }
    let model = s.model(Task::Eve);
    let best = s.run.best(Task::Eve);
    if !best.exists() {
        bail!("{}: no EVE model; run `radarmoseve train-eve` first", best.display());
    }
    weights::load(&model.vs, &best)?;
    let tmp = crate::fsutil::temp_path(&dir);
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp)?;
    let mut csv = String::from("frame,split,previous,predicted_speed,true_speed\n");
    let mut n = 0;
    for split in Split::ALL {
        let frames = predictable_frames(&s.data, split, s.cfg.data.frame_interval);
        let skipped = s.data.split(split).len() - frames.len();
        let (_, rows) = evaluate_eve(s, &model, frames);
        for ((t, prev), pred, truth) in &rows {
            std::fs::write(tmp.join(format!("{t:06}.txt")), format!("{pred:.6}\n"))?;
            csv.push_str(&format!(
                "{t},{split},{prev},{pred:.6},{}\n",
                if truth.is_nan() { String::new() } else { format!("{truth:.6}") }
            ));
        }
        println!(
            "compensate: {split}: {} frames predicted, {skipped} without frame t-{} in the split",
            rows.len(),
            s.cfg.data.frame_interval
        );
        n += rows.len();
    }
    std::fs::write(tmp.join("predictions.csv"), csv)?;
    clear(&dir)?;
    // A MOS model trained on other predictions no longer fits.
    clear(&s.run.stage_dir(Task::Mos))?;
    std::fs::rename(&tmp, &dir)?;
    println!("compensate: wrote {n} predictions to {}", dir.display());
    Ok(n)
}

/// Removes a stage output of this run that is about to be replaced, saying so.
fn clear(dir: &Path) -> Result<()> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("cannot clear {}", dir.display()))?;
        println!("removed {} (outdated by this stage)", dir.display());
    }
    Ok(())
}
