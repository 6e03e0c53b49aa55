//! The run folder: `config.yaml`, `eve/`, `mos/`, `velocity_pred/`, `metrics.jsonl`, `tb/`,
//! `results.*`, and the per-stage state that makes a stage resumable. Every command that
//! reads or writes a run goes through here; `Session` adds the run's dataset and device.

pub mod board;
mod session;

pub use session::Session;

use crate::config::Config;
use crate::data::{Speeds, Split};
use crate::egomotion::select::{Selector, FEATURES};
use crate::egomotion::Velocity;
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

/// The columns of `velocity_pred/predictions.csv`.
pub const PREDICTIONS_HEADER: &str = "frame,split,previous,predicted_speed,true_speed,sigma,predicted_lateral";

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

    fn state_path(&self, task: Task) -> PathBuf {
        self.stage_dir(task).join("state.json")
    }

    /// The velocity pass's estimates (one file per frame, `predictions.csv`, and the
    /// selection it fitted, `selector.json`).
    pub fn velocity_pred(&self) -> PathBuf {
        self.root.join("velocity_pred")
    }

    /// Where `evaluate` writes its tables: `results.json` and `results.md` for the test
    /// split of the run's own data, which the pipeline, studies and reports read;
    /// `results-<split>` for another split and `results-<other data folder>[-<split>]`
    /// for other data, so that neither ever replaces the run's own tables.
    pub fn results_files(&self, other_data: Option<&str>, split: Split) -> ResultsFiles {
        let mut stem = "results".to_string();
        if let Some(name) = other_data {
            stem.push('-');
            stem.extend(name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '-' }));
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
        write_atomic(&self.state_path(task), serde_json::to_string_pretty(state)?.as_bytes())?;
        self.write_metrics()
    }

    /// metrics.jsonl: one line per epoch per stage, derived from the stage states so that a
    /// resumed stage never duplicates or loses a line.
    fn write_metrics(&self) -> Result<()> {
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

    /// Writes one frame's predicted speed into a velocity folder being assembled.
    /// A frame's file: its forward speed, as the reference writes it, then the lateral
    /// speed where there is one (planar ego-motion), then both σs where the estimator
    /// gives them (forward, lateral).
    pub fn write_speed(dir: &Path, frame: u32, v: Velocity) -> Result<()> {
        let path = dir.join(format!("{frame:06}.txt"));
        let text = match v.sigma {
            Some([lateral_sigma, sigma]) => {
                format!("{:.6} {:.6} {sigma:.6} {lateral_sigma:.6}\n", v.forward, v.lateral)
            }
            None if v.lateral == 0.0 => format!("{:.6}\n", v.forward),
            None => format!("{:.6} {:.6}\n", v.forward, v.lateral),
        };
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
    }

    /// Seals a velocity folder being assembled: `manifest.txt` lists every file in it with
    /// its content hash, so that a file deleted, added or changed afterwards is noticed
    /// before MOS trains on the folder.
    pub fn seal_velocities(dir: &Path) -> Result<()> {
        let mut text = String::new();
        for name in folder_files(dir)? {
            text.push_str(&format!("{name} {}\n", crate::fsutil::content_hash(&dir.join(&name))?));
        }
        let path = dir.join(MANIFEST);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
    }

    /// The selection the velocity pass fitted (`model.eve_estimate: selection`), after
    /// checking the folder against its manifest; none where the pass fitted none.
    pub fn selector(&self) -> Result<Option<Selector>> {
        let dir = self.velocity_pred();
        let path = dir.join(SELECTOR);
        if !path.exists() {
            return Ok(None);
        }
        check_manifest(&dir)?;
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let selector: Selector = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a selection the velocity pass wrote", path.display()))?;
        let s = &selector.scorer;
        if [&s.mean, &s.scale, &s.weights].iter().any(|v| v.len() != FEATURES) {
            bail!(
                "{}: the scorer has {} weights; this version's has {FEATURES} features",
                path.display(),
                s.weights.len()
            );
        }
        Ok(Some(selector))
    }

    /// Writes the selection into a velocity folder being assembled (before it is sealed).
    pub fn write_selector(dir: &Path, selector: &Selector) -> Result<()> {
        let path = dir.join(SELECTOR);
        let text = serde_json::to_string_pretty(selector)?;
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
    }

    /// The EVE speed of every frame that the velocity pass predicted, after checking the
    /// folder against its manifest.
    pub fn predicted_speeds(&self) -> Result<Speeds> {
        let dir = self.velocity_pred();
        if !dir.is_dir() {
            bail!("{}: no velocity predictions; run `radarmoseve compensate` (or `pipeline`) first", dir.display());
        }
        check_manifest(&dir)?;
        let mut out = BTreeMap::new();
        for p in crate::data::list_files(&dir, "txt")? {
            let n: u32 = p
                .file_stem()
                .and_then(|s| s.to_str())
                .and_then(|s| s.parse().ok())
                .with_context(|| format!("{}: not a frame file", p.display()))?;
            let text = std::fs::read_to_string(&p)?;
            let numbers: Vec<f32> = text
                .split_whitespace()
                .map(str::parse)
                .collect::<std::result::Result<_, _>>()
                .with_context(|| format!("{}: not a speed", p.display()))?;
            let v = match numbers[..] {
                [forward] => Velocity::forward_only(forward),
                [forward, lateral] => Velocity { forward, lateral, sigma: None },
                [forward, lateral, sigma, lateral_sigma] => {
                    Velocity { forward, lateral, sigma: Some([lateral_sigma, sigma]) }
                }
                _ => bail!(
                    "{}: {} numbers; expected the forward speed, then optionally the lateral, then optionally both σs",
                    p.display(),
                    numbers.len()
                ),
            };
            out.insert(n, v);
        }
        Ok(out)
    }

    /// The Doppler-fit head's lateral speed of every frame the velocity pass predicted
    /// (`predictions.csv`); empty for the paper's head, which solves for none, and for
    /// folders written before the column.
    pub fn predicted_laterals(&self) -> Result<BTreeMap<u32, f32>> {
        let path = self.velocity_pred().join("predictions.csv");
        let header = std::fs::read_to_string(&path).map(|t| t.lines().next().unwrap_or("").to_string());
        if !header.is_ok_and(|h| h.split(',').any(|c| c == "predicted_lateral")) {
            return Ok(BTreeMap::new());
        }
        let rows =
            crate::data::frame_table::read(&path, &["predicted_lateral"], PREDICTIONS_HEADER)?.unwrap_or_default();
        let mut out = BTreeMap::new();
        for (frame, r) in rows.into_iter().filter(|(_, r)| !r.values[0].is_empty()) {
            out.insert(frame, r.number(0, "predicted_lateral")? as f32);
        }
        Ok(out)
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

/// The velocity folder's list of its files and their hashes (no `.txt`: it is not a
/// frame's speed).
const MANIFEST: &str = "MANIFEST";
/// The velocity folder's selection (`model.eve_estimate: selection`).
const SELECTOR: &str = "selector.json";

/// The names of the plain files of `dir` other than the manifest, sorted.
fn folder_files(dir: &Path) -> Result<Vec<String>> {
    let mut names = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))? {
        let name = e?.file_name().to_string_lossy().into_owned();
        if name != MANIFEST {
            names.push(name);
        }
    }
    names.sort();
    Ok(names)
}

/// Refuses a velocity folder that is not exactly what its manifest lists, naming the file.
fn check_manifest(dir: &Path) -> Result<()> {
    let path = dir.join(MANIFEST);
    let redo = "run `radarmoseve compensate --force` to predict it again";
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{}: missing, so the folder cannot be checked; {redo}", path.display()))?;
    let mut listed = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let (name, hash) =
            line.split_once(' ').with_context(|| format!("{}:{}: not `file hash`; {redo}", path.display(), i + 1))?;
        listed.insert(name.to_string(), hash.to_string());
    }
    let present = folder_files(dir)?;
    if let Some(extra) = present.iter().find(|n| !listed.contains_key(*n)) {
        bail!("{}: not written by the velocity pass (not in {MANIFEST}); {redo}", dir.join(extra).display());
    }
    for (name, hash) in &listed {
        let file = dir.join(name);
        if !file.exists() {
            bail!("{}: missing (listed in {MANIFEST}); {redo}", file.display());
        }
        if &crate::fsutil::content_hash(&file)? != hash {
            bail!("{}: changed since the velocity pass wrote it; {redo}", file.display());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn velocity_files_hold_the_forward_speed_then_the_lateral_one_then_both_sigmas() {
        let root = std::env::temp_dir().join(format!("radarmoseve-velocities-{}", std::process::id()));
        let run = RunDir { root: root.clone() };
        let dir = run.velocity_pred();
        std::fs::create_dir_all(&dir).unwrap();
        let planar = Velocity { forward: 12.5, lateral: -0.375, sigma: None };
        let with_sigma = Velocity { forward: 7.5, lateral: 0.0, sigma: Some([0.25, 0.125]) };
        RunDir::write_speed(&dir, 5, with_sigma).unwrap();
        RunDir::write_speed(&dir, 3, Velocity::forward_only(9.25)).unwrap();
        RunDir::write_speed(&dir, 4, planar).unwrap();
        assert_eq!(std::fs::read_to_string(dir.join("000003.txt")).unwrap(), "9.250000\n", "the reference's file");
        RunDir::seal_velocities(&dir).unwrap();
        let read = run.predicted_speeds().unwrap();
        assert_eq!((read[&3], read[&4], read[&5]), (Velocity::forward_only(9.25), planar, with_sigma));
        assert_eq!(std::fs::read_to_string(dir.join("000005.txt")).unwrap(), "7.500000 0.000000 0.125000 0.250000\n");
        std::fs::write(dir.join("000004.txt"), "1 2 3\n").unwrap();
        RunDir::seal_velocities(&dir).unwrap();
        let e = run.predicted_speeds().unwrap_err().to_string();
        assert!(e.contains("000004.txt: 3 numbers"), "{e}");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
