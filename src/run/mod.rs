//! The run folder: `config.yaml`, `eve/`, `mos/`, `velocity_pred/`, `metrics.jsonl`, `tb/`,
//! `results.*`, and the per-stage state that makes a stage resumable. Every command that
//! reads or writes a run goes through here; `Session` adds the run's dataset and device.

mod session;

pub use session::Session;

use crate::config::Config;
use crate::fsutil::write_atomic;
use crate::task::Task;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone)]
pub struct RunDir {
    pub root: PathBuf,
}

/// One epoch of one stage: every scalar logged (losses, metrics, LR, BN momentum, time).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EpochRecord {
    pub stage: Task,
    pub epoch: i64,
    #[serde(flatten)]
    pub values: BTreeMap<String, f64>,
}

/// What a stage has done so far; written after every epoch.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct StageState {
    pub epochs_done: i64,
    pub best_epoch: Option<i64>,
    pub best_value: Option<f64>,
    pub history: Vec<EpochRecord>,
    pub finished: bool,
}

impl RunDir {
    pub fn for_config(cfg: &Config) -> RunDir {
        RunDir { root: Path::new(&cfg.train.out_dir).join(&cfg.experiment) }
    }

    /// An existing run folder and the config it was made with, plus `overrides`.
    pub fn open(dir: &Path, overrides: &[String]) -> Result<(RunDir, Config)> {
        let run = RunDir { root: dir.to_path_buf() };
        let cfg = Config::load(Some(&run.config_path()), overrides)
            .with_context(|| format!("{}: not a run folder", dir.display()))?;
        Ok((run, cfg))
    }

    pub fn stage_dir(&self, task: Task) -> PathBuf {
        self.root.join(task.to_string())
    }

    pub fn best(&self, task: Task) -> PathBuf {
        self.stage_dir(task).join("best.safetensors")
    }

    pub fn last(&self, task: Task) -> PathBuf {
        self.stage_dir(task).join("last.safetensors")
    }

    pub fn optimizer(&self, task: Task) -> PathBuf {
        self.stage_dir(task).join("optimizer.safetensors")
    }

    fn state_path(&self, task: Task) -> PathBuf {
        self.stage_dir(task).join("state.json")
    }

    pub fn velocity_pred(&self) -> PathBuf {
        self.root.join("velocity_pred")
    }

    pub fn tb(&self) -> PathBuf {
        self.root.join("tb")
    }

    pub fn config_path(&self) -> PathBuf {
        self.root.join("config.yaml")
    }

    pub fn state(&self, task: Task) -> Result<Option<StageState>> {
        let p = self.state_path(task);
        if !p.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&p).with_context(|| format!("cannot read {}", p.display()))?;
        Ok(Some(serde_json::from_str(&text).with_context(|| format!("{}: damaged stage state", p.display()))?))
    }

    pub fn save_state(&self, task: Task, state: &StageState) -> Result<()> {
        write_atomic(&self.state_path(task), serde_json::to_string_pretty(state)?.as_bytes())?;
        self.write_metrics()
    }

    /// metrics.jsonl: one line per epoch per stage, derived from the stage states so that a
    /// resumed stage never duplicates or loses a line.
    fn write_metrics(&self) -> Result<()> {
        let mut text = String::new();
        for task in [Task::Eve, Task::Mos] {
            for r in self.state(task)?.map(|s| s.history).unwrap_or_default() {
                text.push_str(&serde_json::to_string(&r)?);
                text.push('\n');
            }
        }
        write_atomic(&self.root.join("metrics.jsonl"), text.as_bytes())
    }

    /// Writes one frame's predicted speed into a velocity folder being assembled.
    pub fn write_speed(dir: &Path, frame: u32, speed: f32) -> Result<()> {
        let path = dir.join(format!("{frame:06}.txt"));
        std::fs::write(&path, format!("{speed:.6}\n")).with_context(|| format!("cannot write {}", path.display()))
    }

    /// The EVE speed of every frame that the velocity pass predicted.
    pub fn predicted_speeds(&self) -> Result<BTreeMap<u32, f32>> {
        let dir = self.velocity_pred();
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
        Ok(out)
    }

    /// Records the resolved config; a run keeps one config for all its stages.
    pub fn bind_config(&self, cfg: &Config, force: bool) -> Result<()> {
        let path = self.config_path();
        if path.exists() && !force {
            let saved = Config::load(Some(&path), &[])?;
            if saved != *cfg {
                bail!(
                    "{} was made with a different config; use another `experiment` name, or --force to start it over",
                    self.root.display()
                );
            }
            return Ok(());
        }
        std::fs::create_dir_all(&self.root).with_context(|| format!("cannot create {}", self.root.display()))?;
        write_atomic(&path, cfg.to_yaml().as_bytes())
    }
}
