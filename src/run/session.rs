//! A run opened for work: its config, folder, dataset and device, and how its samples are
//! drawn for each task.

use super::{RunDir, RunLock};
use crate::config::{Config, MosVelocity};
use crate::data::loader::{batches, Batches, EpochPlan};
use crate::data::pairs::{eve_pairs, mos_pairs, Pairs};
use crate::data::sampling::{Augment, SampleSpec};
use crate::data::{Dataset, Split};
use crate::model::Model;
use crate::task::Task;
use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use tch::Device;

/// Everything a stage, an evaluation or a picture needs.
pub struct Session {
    pub cfg: Config,
    pub run: RunDir,
    pub data: Arc<Dataset>,
    pub device: Device,
    _lock: RunLock,
}

impl Session {
    /// Opens the run of `cfg` (`<train.out_dir>/<experiment>`) for writing. Its config is
    /// recorded only once the dataset has been read, so that a failed start does not bind
    /// the experiment name to a broken config.
    pub fn open(cfg: Config, force: bool) -> Result<Session> {
        let run = RunDir::for_config(&cfg);
        let s = Session::with_run(cfg, run)?;
        s.run.bind_config(&s.cfg, force)?;
        Ok(s)
    }

    /// A session on an existing run folder, with the config it holds (plus overrides).
    pub fn existing(dir: &Path, overrides: &[String]) -> Result<Session> {
        let (run, cfg) = RunDir::open(dir, overrides)?;
        Session::with_run(cfg, run)
    }

    fn with_run(cfg: Config, run: RunDir) -> Result<Session> {
        let lock = run.lock()?;
        for note in cfg.notes() {
            println!("note: {note}");
        }
        let device = crate::device::init_runtime(&cfg.runtime())?;
        let data = Arc::new(crate::data::moseve::read(Path::new(&cfg.data_path)).with_context(|| {
            format!(
                "data_path = {}: cannot read the dataset (make one with `radarmoseve synth --out DIR`)",
                cfg.data_path
            )
        })?);
        Ok(Session { cfg, run, data, device, _lock: lock })
    }

    /// The (t, t − a) pairs of a split for `task`: MOS pairs need a predicted speed for
    /// t, t − a and t − 2a.
    pub fn pairs(&self, task: Task, split: Split, speeds: Option<&BTreeMap<u32, f32>>) -> Pairs {
        let d = &self.cfg.data;
        match (task, speeds) {
            (Task::Mos, Some(s)) => {
                mos_pairs(&self.data, split, d.frame_interval, d.min_static_points, &|f| s.contains_key(&f))
            }
            _ => eve_pairs(&self.data, split, d.frame_interval, d.min_static_points, true),
        }
    }

    /// How samples of `task` are drawn: augmented in training, and for MOS compensated with
    /// `speeds` unless the model takes the raw velocity (the Table 4 ablation).
    pub fn spec(&self, task: Task, train: bool, speeds: Option<&Arc<BTreeMap<u32, f32>>>) -> SampleSpec {
        let raw = task == Task::Mos && self.cfg.model.mos_velocity == MosVelocity::Raw;
        let speeds = speeds.filter(|_| !raw);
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
    ) -> Batches {
        let plan = EpochPlan::evaluation(pairs, self.cfg.stage(task).batch_size as usize, self.cfg.seed as u64);
        batches(self.data.clone(), self.spec(task, false, speeds), plan)
    }

    /// The velocity predictions of the compensation pass.
    pub fn predicted_speeds(&self) -> Result<Arc<BTreeMap<u32, f32>>> {
        self.run.predicted_speeds().map(Arc::new)
    }

    /// Builds the stage's network from the run's seed, moved to the session's device.
    pub fn model(&self, task: Task) -> Model {
        tch::manual_seed(self.cfg.seed);
        Model::new(task, &self.cfg.net(), self.device)
    }
}
