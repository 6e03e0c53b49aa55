//! The run folder: `config.yaml`, `eve/`, `mos/`, `velocity_pred/` (and `velocity_pred-<data>/`
//! of other data), `metrics.jsonl`, `tb/`,
//! `results.*`, and the per-stage state that makes a stage resumable. Every command that
//! reads or writes a run goes through here; `Session` adds the run's dataset and device.

pub mod board;
mod session;
mod velocity;

pub use session::Session;
pub use velocity::{PredictionRow, PREDICTIONS_HEADER};

use crate::config::Config;
use crate::data::Split;
use crate::fsutil::write_atomic;
use crate::metrics::{Metric, Values};
use crate::task::Task;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone)]
pub struct RunDir {
    pub root: PathBuf,
}

/// The files of one evaluation's tables (`RunDir::results_files`).
pub struct ResultsFiles {
    pub json: PathBuf,
    pub md: PathBuf,
    /// The rows the tables were computed from, one line per method and frame.
    pub eve_frames: PathBuf,
    pub mos_frames: PathBuf,
    /// Whether these are the run's own tables (its data's test split).
    pub own: bool,
}

/// One epoch of one stage: every scalar logged (losses, metrics, LR, BN momentum, time).
/// An undefined metric (NaN) is written as JSON `null` and read back as NaN.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(from = "StoredRecord")]
pub struct EpochRecord {
    pub stage: Task,
    pub epoch: i64,
    #[serde(flatten)]
    pub values: Values,
}

/// An epoch record as stored, where a value may be `null`.
#[derive(Deserialize)]
struct StoredRecord {
    stage: Task,
    epoch: i64,
    #[serde(flatten)]
    values: BTreeMap<Metric, Option<f64>>,
}

impl From<StoredRecord> for EpochRecord {
    fn from(r: StoredRecord) -> Self {
        let values = r.values.into_iter().map(|(k, v)| (k, v.unwrap_or(f64::NAN))).collect();
        EpochRecord { stage: r.stage, epoch: r.epoch, values }
    }
}

/// An exclusive advisory lock on a run folder, held for the life of the process that
/// writes it. The kernel releases it when the process ends, however it ends, so a killed
/// run never blocks the next one.
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
}

/// What a stage has done so far; written after every epoch.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct StageState {
    pub epochs_done: i64,
    pub best_epoch: Option<i64>,
    pub best_value: Option<f64>,
    pub history: Vec<EpochRecord>,
    pub finished: bool,
    /// The checkpoint files this state belongs to, by name, with their content hashes.
    /// Writing the state commits them as one set (see `RunDir::commit`).
    #[serde(default)]
    pub files: BTreeMap<String, String>,
}

impl RunDir {
    pub fn for_config(cfg: &Config) -> RunDir {
        RunDir { root: Path::new(&cfg.train.out_dir).join(&cfg.experiment) }
    }

    /// Takes the run folder for this process (creating it), or names the process that
    /// holds it. Stale temporaries of dead processes are swept on the way.
    pub fn lock(&self) -> Result<RunLock> {
        use std::io::{Read, Seek, Write};
        std::fs::create_dir_all(&self.root).with_context(|| format!("cannot create {}", self.root.display()))?;
        let path = self.root.join(".lock");
        // The lock is rewritten with this process's id: a link there would have that
        // write land in whatever file it points at.
        if std::fs::symlink_metadata(&path).is_ok_and(|m| !m.file_type().is_file()) {
            bail!("{}: not a plain file (a link?); a run's lock must be one; remove it", path.display());
        }
        use std::os::unix::fs::OpenOptionsExt;
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            // A link planted between the check and the open is not followed either.
            .custom_flags(libc::O_NOFOLLOW)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut pid = String::new();
                let _ = file.read_to_string(&mut pid);
                bail!("run folder {} is in use by process {}", self.root.display(), pid.trim());
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("cannot lock {}", path.display()));
            }
        }
        file.set_len(0)?;
        file.rewind()?;
        write!(file, "{}", std::process::id())?;
        for dir in [self.root.clone(), self.stage_dir(Task::Eve), self.stage_dir(Task::Mos)] {
            crate::fsutil::sweep_stale(&dir);
        }
        Ok(RunLock { _file: file })
    }

    /// An existing run folder and the config it was made with, plus `overrides`.
    pub fn open(dir: &Path, overrides: &[String]) -> Result<(RunDir, Config)> {
        let run = RunDir { root: dir.to_path_buf() };
        if !run.config_path().is_file() {
            bail!("{}: not a run folder (no config.yaml)", dir.display());
        }
        // The config's own error names the file, the override and the key.
        let cfg = Config::load(Some(&run.config_path()), overrides)?;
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

    /// The mean teacher's weights after the last epoch (`train.consistency_weight`).
    pub fn teacher(&self, task: Task) -> PathBuf {
        self.stage_dir(task).join("teacher.safetensors")
    }

    fn state_path(&self, task: Task) -> PathBuf {
        self.stage_dir(task).join("state.json")
    }

    /// The velocity pass's estimates (one file per frame, `predictions.csv`, and the
    /// selection it fitted, `selector.json`).
    pub fn velocity_pred(&self) -> PathBuf {
        self.root.join("velocity_pred")
    }

    /// The velocity folder of a data folder other than the run's own,
    /// `velocity_pred-<folder>`: the run's models applied to other frames (cross-sequence
    /// evaluation), which never replace the run's own predictions its MOS was trained on.
    pub fn velocity_pred_of(&self, other_data: Option<&str>) -> PathBuf {
        match other_data {
            Some(name) => self.root.join(format!("velocity_pred-{}", file_tag(name))),
            None => self.velocity_pred(),
        }
    }

    /// Every velocity folder of the run: its own and those of other data.
    pub fn velocity_folders(&self) -> Result<Vec<PathBuf>> {
        let mut out = Vec::new();
        if !self.root.is_dir() {
            return Ok(out);
        }
        for e in std::fs::read_dir(&self.root).with_context(|| format!("cannot read {}", self.root.display()))? {
            let name = e?.file_name().to_string_lossy().into_owned();
            if name == "velocity_pred" || name.starts_with("velocity_pred-") {
                out.push(self.root.join(name));
            }
        }
        out.sort();
        Ok(out)
    }

    /// Where `evaluate` writes its tables: `results.json` and `results.md` for the test
    /// split of the run's own data, which the pipeline, studies and reports read;
    /// `results-<split>` for another split and `results-<other data folder>[-<split>]`
    /// for other data, so that neither ever replaces the run's own tables.
    pub fn results_files(&self, other_data: Option<&str>, split: Split) -> ResultsFiles {
        let mut stem = "results".to_string();
        if let Some(name) = other_data {
            stem = format!("{stem}-{}", file_tag(name));
        }
        if split != Split::Test {
            stem = format!("{stem}-{split}");
        }
        ResultsFiles {
            json: self.root.join(format!("{stem}.json")),
            md: self.root.join(format!("{stem}.md")),
            eve_frames: self.root.join(format!("{stem}-frames-eve.csv")),
            mos_frames: self.root.join(format!("{stem}-frames-mos.csv")),
            own: stem == "results",
        }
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

    /// A stage's checkpoint file is first written under this name, then committed.
    pub fn staged(path: &Path) -> PathBuf {
        let mut name = path.as_os_str().to_os_string();
        name.push(".new");
        PathBuf::from(name)
    }

    /// Commits one epoch's checkpoint set: the files already written as `staged(path)` are
    /// hashed into `state`, the state is written atomically (the commit point), and then
    /// they are renamed into place. A crash before the state is written leaves the old set;
    /// a crash after it leaves staged files that `recover` renames in.
    pub fn commit(&self, task: Task, state: &mut StageState, paths: &[PathBuf]) -> Result<()> {
        for p in paths {
            let name = p.file_name().context("a checkpoint file name")?.to_string_lossy().into_owned();
            state.files.insert(name, crate::fsutil::content_hash(&Self::staged(p))?);
        }
        self.save_state(task, state)?;
        for p in paths {
            let staged = Self::staged(p);
            std::fs::rename(&staged, p)
                .with_context(|| format!("cannot move {} to {}", staged.display(), p.display()))?;
        }
        Ok(())
    }

    /// The stage's state with its checkpoint set made whole: staged files that the state
    /// committed are renamed in, uncommitted ones removed. A set that still does not match
    /// the state is refused, naming the file.
    pub fn recover(&self, task: Task) -> Result<Option<StageState>> {
        let dir = self.stage_dir(task);
        let state = self.state(task)?;
        for entry in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            let staged = entry.path();
            let Some(name) = staged.file_name().and_then(|n| n.to_str()).and_then(|n| n.strip_suffix(".new")) else {
                continue;
            };
            let committed = state.as_ref().and_then(|s| s.files.get(name));
            if committed.is_some_and(|h| crate::fsutil::content_hash(&staged).is_ok_and(|got| &got == h)) {
                std::fs::rename(&staged, dir.join(name))?;
                println!("{task}: completed the interrupted save of {name}");
            } else {
                std::fs::remove_file(&staged)?;
                println!("{task}: discarded {}, written by an epoch that did not finish", staged.display());
            }
        }
        let Some(state) = state else { return Ok(None) };
        // Derived from the states, and one commit behind them where a crash came between.
        self.write_metrics()?;
        for (name, hash) in &state.files {
            let path = dir.join(name);
            if crate::fsutil::content_hash(&path).ok().as_ref() != Some(hash) {
                bail!(
                    "{}: does not match {} (epoch {}); the stage's checkpoints are inconsistent, so it cannot resume exactly. --force starts the stage over",
                    path.display(),
                    self.state_path(task).display(),
                    state.epochs_done
                );
            }
        }
        Ok(Some(state))
    }

    pub fn save_state(&self, task: Task, state: &StageState) -> Result<()> {
        write_atomic(&self.state_path(task), serde_json::to_string_pretty(state)?.as_bytes())
    }

    /// metrics.jsonl: one line per epoch per stage, derived from the stage states so that a
    /// resumed stage never duplicates or loses a line.
    pub fn write_metrics(&self) -> Result<()> {
        let mut text = String::new();
        for task in [Task::Eve, Task::Mos] {
            for r in self.state(task)?.map(|s| s.history).unwrap_or_default() {
                // Epochs counted from 1, as the console counts them (state.json counts from 0).
                text.push_str(&serde_json::to_string(&EpochRecord { epoch: r.epoch + 1, ..r })?);
                text.push('\n');
            }
        }
        write_atomic(&self.root.join("metrics.jsonl"), text.as_bytes())
    }

    /// Records the resolved config; a run keeps one config for all its stages. Where the
    /// run lives (`train.out_dir`, `experiment`) is not what it is: a run folder copied or
    /// moved elsewhere goes on there (its files name each other relatively), and its
    /// config records the new place.
    pub fn bind_config(&self, cfg: &Config, force: bool) -> Result<()> {
        let path = self.config_path();
        if path.exists() && !force {
            let mut saved = Config::load(Some(&path), &[])?;
            let moved = saved.train.out_dir != cfg.train.out_dir || saved.experiment != cfg.experiment;
            saved.train.out_dir.clone_from(&cfg.train.out_dir);
            saved.experiment.clone_from(&cfg.experiment);
            if moved && saved == *cfg {
                return write_atomic(&path, cfg.to_yaml().as_bytes());
            }
            if saved != *cfg {
                bail!(
                    "{} was made with a different config ({}); use another `experiment` name, or --force to start it over",
                    self.root.display(),
                    saved.differences(cfg).join("; ")
                );
            }
            return Ok(());
        }
        std::fs::create_dir_all(&self.root).with_context(|| format!("cannot create {}", self.root.display()))?;
        write_atomic(&path, cfg.to_yaml().as_bytes())
    }
}

/// A data folder's name as a part of a file name: letters, digits and `_` kept, `-` for
/// anything else.
fn file_tag(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '-' }).collect()
}
