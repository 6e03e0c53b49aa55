//! A run opened for work: its config, folder, dataset and device, and how its samples are
//! drawn for each task.

use super::{RunDir, RunLock};
use crate::config::{Config, MosVelocity};
use crate::data::loader::{batches, Batches, EpochPlan};
use crate::data::pairs::{eve_pairs, mos_pairs, Pairs};
use crate::data::sampling::{Augment, SampleSpec};
use crate::data::{Dataset, Speeds, Split, StaticWeights};
use crate::distributed::Cluster;
use crate::egomotion::Velocity;
use crate::model::Model;
use crate::task::Task;
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use tch::{Device, Tensor};

/// Everything a stage, an evaluation or a picture needs, read through its accessors: what
/// a session opened with does not change under it.
pub struct Session {
    cfg: Config,
    run: RunDir,
    data: Arc<Dataset>,
    device: Device,
    /// The ranks of a distributed launch (one otherwise).
    cluster: Cluster,
    /// Where `data_path` holds other data than the run was trained on: that data folder's
    /// name and fingerprint, which name and check its own velocity folder.
    other_data: Option<(String, String)>,
    /// The velocity pass's static weights where MOS takes them (`model.mos_static_weight`),
    /// read with its speeds (`predicted_speeds`), whose samples take them.
    static_weights: OnceLock<Arc<StaticWeights>>,
    /// Rank 0 alone holds the run folder.
    _lock: Option<RunLock>,
}

impl Session {
    /// Opens the run of `cfg` (`<train.out_dir>/<experiment>`) for writing. Its config is
    /// recorded only once the dataset has been read, so that a failed start does not bind
    /// the experiment name to a broken config.
    ///
    /// Under a distributed launch (torchrun's variables) it joins the other ranks first;
    /// only rank 0 then touches the run folder.
    pub fn open(cfg: Config, force: bool) -> Result<Session> {
        let cluster = Cluster::from_env(&cfg.distributed)?;
        let run = RunDir::for_config(&cfg);
        // The run is (re)bound to this config, so its data is the run's own.
        let s = Session::with_run(cfg, run, cluster, None)?;
        if s.cluster.is_writer() {
            s.run.bind_config(&s.cfg, force)?;
        }
        Ok(s)
    }

    /// A session on an existing run folder, with the config it holds (plus overrides).
    pub fn existing(dir: &Path, overrides: &[String]) -> Result<Session> {
        let (run, cfg) = RunDir::open(dir, overrides)?;
        let other = other_data(&run, &cfg)?;
        Session::with_run(cfg, run, Cluster::single(), other)
    }

    /// Where this session holds other data than the run's (`other_data`), a session on the
    /// run's own data: its config with the `data_path` the run was made on. It reads the
    /// run, never writes it, and takes no lock: this session holds the run's.
    pub fn own_data(&self) -> Result<Session> {
        let made_on = made_on(&self.run)?;
        let cfg = Config { data_path: made_on.clone(), ..self.cfg.clone() };
        let data = crate::data::moseve::read(Path::new(&made_on)).with_context(|| {
            format!(
                "{}: the run was made on data_path = {made_on}, which cannot be read; on other data the \
                 parameters chosen on a validation split are chosen on the run's own, as the run would deploy",
                self.run.config_path().display()
            )
        })?;
        Ok(Session {
            cfg,
            run: self.run.clone(),
            data: Arc::new(data),
            device: self.device,
            cluster: Cluster::single(),
            other_data: None,
            static_weights: OnceLock::new(),
            _lock: None,
        })
    }

    fn with_run(cfg: Config, run: RunDir, cluster: Cluster, other_data: Option<(String, String)>) -> Result<Session> {
        crate::fsutil::ensure_apart_from_data(&run.root, Path::new(&cfg.data_path), "a run")?;
        crate::fsutil::ensure_outside_datasets(&run.root, "a run")?;
        let lock = if cluster.is_writer() { Some(run.lock()?) } else { None };
        if cluster.world() > 1 && cluster.is_writer() {
            println!(
                "distributed: {} ranks, each batch {} per rank; rank 0 writes {} and prints the progress",
                cluster.world(),
                cfg.batch_size,
                run.root.display()
            );
        }
        if !cluster.is_writer() {
            // One console: the ranks would print the same lines. Errors still reach stderr.
            crate::distributed::silence_stdout()?;
        }
        // Said when the run opens for the first time, not again by each later command on it.
        if !run.config_path().exists() {
            for note in cfg.notes() {
                println!("note: {note}");
            }
        }
        let device = crate::device::init_runtime(&cfg.runtime(), cluster.local_rank())?;
        let data = Arc::new(crate::data::moseve::read(Path::new(&cfg.data_path)).with_context(|| {
            format!(
                "data_path = {}: cannot read the dataset (make one with `radarmoseve synth --out DIR`)",
                cfg.data_path
            )
        })?);
        Ok(Session { cfg, run, data, device, cluster, other_data, static_weights: OnceLock::new(), _lock: lock })
    }

    pub fn cfg(&self) -> &Config {
        &self.cfg
    }

    pub fn run(&self) -> &RunDir {
        &self.run
    }

    pub fn data(&self) -> &Arc<Dataset> {
        &self.data
    }

    pub fn device(&self) -> Device {
        self.device
    }

    pub fn cluster(&self) -> &Cluster {
        &self.cluster
    }

    /// The name of the data folder where `data_path` holds other data than the run's own
    /// (a cross-sequence evaluation); none on the run's own data.
    pub fn other_data(&self) -> Option<&str> {
        self.other_data.as_ref().map(|(name, _)| name.as_str())
    }

    /// The velocity folder of this session's data: the run's own `velocity_pred/`, or
    /// `velocity_pred-<folder>/` on other data.
    pub fn velocity_dir(&self) -> PathBuf {
        self.run.velocity_pred_of(self.other_data())
    }

    /// The velocity folder of this session's data, checked to hold predictions of this
    /// data where it is other data than the run's.
    pub fn checked_velocity_dir(&self) -> Result<PathBuf> {
        let dir = self.velocity_dir();
        if let (Some((_, fingerprint)), true) = (&self.other_data, dir.exists()) {
            RunDir::check_velocity_source(&dir, &self.cfg.data_path, fingerprint)?;
        }
        Ok(dir)
    }

    /// Marks a velocity folder being assembled as this session's data's, where that is
    /// other data than the run's.
    pub fn write_velocity_source(&self, dir: &Path) -> Result<()> {
        match &self.other_data {
            Some((_, fingerprint)) => RunDir::write_velocity_source(dir, &self.cfg.data_path, fingerprint),
            None => Ok(()),
        }
    }

    /// The (t, t − a) pairs of a split for `task`: MOS pairs need a predicted speed for
    /// t, t − a and t − 2a.
    pub fn pairs(&self, task: Task, split: Split, speeds: Option<&Speeds>) -> Pairs {
        let d = &self.cfg.data;
        match (task, speeds) {
            (Task::Mos, Some(s)) => {
                mos_pairs(&self.data, split, d.frame_interval, d.min_static_points, &|f| s.contains_key(&f))
            }
            _ => eve_pairs(&self.data, split, d.frame_interval, d.min_static_points, true),
        }
    }

    /// How samples of `task` are drawn: augmented in training, and for MOS compensated with
    /// `speeds` unless the model takes the raw velocity (the Table 4 ablation), with the
    /// ego-motion's evidence where the model takes it (within the full-frame RANSAC's band,
    /// the static set the selection refits).
    pub fn spec(&self, task: Task, train: bool, speeds: Option<&Arc<Speeds>>) -> SampleSpec {
        let raw = task == Task::Mos && self.cfg.model.mos_velocity == MosVelocity::Raw;
        let speeds = speeds.filter(|_| !raw);
        let d = &self.cfg.data;
        let augment = train.then(|| match task {
            Task::Eve => Augment { scale: Some((d.scale_range[0], d.scale_range[1])), shift: None, speed_noise: 0.0 },
            Task::Mos => Augment { scale: None, shift: Some(d.shift), speed_noise: d.speed_noise },
        });
        let mos = |on: bool| task == Task::Mos && on;
        let evidence = self.cfg.mos_evidence().filter(|_| task == Task::Mos);
        // Empty until the speeds are read: there are no MOS pairs before.
        let static_weights =
            mos(self.cfg.model.mos_static_weight).then(|| self.static_weights.get().cloned().unwrap_or_default());
        SampleSpec {
            num_point: self.cfg.num_point as usize,
            augment,
            compensation: speeds.cloned(),
            evidence,
            static_weights,
            doppler: d.doppler,
        }
    }

    /// Evaluation samples of `task` (uncompensated for EVE, compensated with `speeds` for
    /// MOS): the same points every time.
    pub fn eval_batches(&self, task: Task, pairs: Vec<(u32, u32)>, speeds: Option<&Arc<Speeds>>) -> Batches {
        let batch_size = self.cfg.stage(task).batch_size as usize;
        let plan = EpochPlan::evaluation(pairs, batch_size, self.cfg.seed as u64, self.cluster.shard());
        batches(self.data.clone(), self.spec(task, false, speeds), plan)
    }

    /// The velocity predictions of the compensation pass on this session's data, as rank 0
    /// reads them; each with its σs where MOS takes the evidence they scale, and with the
    /// static weights read beside them where MOS takes those (`spec` gives them).
    pub fn predicted_speeds(&self) -> Result<Arc<Speeds>> {
        let dir = self.checked_velocity_dir()?;
        let local = if self.cluster.is_writer() { RunDir::read_speeds(&dir)? } else { BTreeMap::new() };
        let speeds = if self.cluster.world() == 1 { local } else { self.shared_speeds(&local)? };
        // Checked on the map every rank holds, so that every rank stops alike.
        if self.cfg.model.mos_evidence {
            if let Some((frame, _)) = speeds.iter().find(|(_, v)| v.sigma.is_none()) {
                bail!(
                    "{}: frame {frame} has no σ, which model.mos_evidence scales by; run `radarmoseve compensate --force` with model.eve_head = doppler_fit",
                    dir.display()
                );
            }
        }
        if self.cfg.model.mos_static_weight && self.static_weights.get().is_none() {
            let weights = self.predicted_static_weights(&dir, &speeds)?;
            let _ = self.static_weights.set(Arc::new(weights));
        }
        Ok(Arc::new(speeds))
    }

    /// The static weights of every frame with a speed in the velocity folder `dir`, as
    /// rank 0 reads them.
    fn predicted_static_weights(&self, dir: &Path, speeds: &Speeds) -> Result<StaticWeights> {
        let redo = "run `radarmoseve compensate --force` with model.mos_static_weight = true";
        let local = if self.cluster.is_writer() {
            RunDir::read_static_weights(dir).with_context(|| format!("model.mos_static_weight: {redo}"))?
        } else {
            BTreeMap::new()
        };
        let weights = if self.cluster.world() == 1 { local } else { self.shared_static_weights(&local)? };
        if let Some(frame) = speeds.keys().find(|f| !weights.contains_key(f)) {
            bail!(
                "{}: frame {frame} has a speed and no static weights, which model.mos_static_weight takes; {redo}",
                dir.display()
            );
        }
        Ok(weights)
    }

    /// Rank 0's static weights, on every rank.
    fn shared_static_weights(&self, local: &StaticWeights) -> Result<StaticWeights> {
        // Frame numbers are exact in float64, as the weights' float32 values.
        let flat: Vec<f64> = local
            .iter()
            .flat_map(|(&f, w)| w.iter().flat_map(move |p| [f as f64].into_iter().chain(p.map(f64::from))))
            .collect();
        let rows = self.cluster.share_rows(Tensor::from_slice(&flat).view([-1, 5]))?;
        let mut out = StaticWeights::new();
        for r in Vec::<f64>::try_from(rows.reshape([-1]))?.chunks(5) {
            out.entry(r[0] as u32).or_default().push([r[1] as f32, r[2] as f32, r[3] as f32, r[4] as f32]);
        }
        Ok(out)
    }

    /// The lateral speeds of the compensation pass on this session's data, where it solved
    /// for them.
    pub fn predicted_laterals(&self) -> Result<BTreeMap<u32, f32>> {
        RunDir::read_laterals(&self.checked_velocity_dir()?)
    }

    /// Rank 0's velocity predictions, on every rank.
    fn shared_speeds(&self, local: &Speeds) -> Result<Speeds> {
        // Frame numbers and speeds are exact in float64; NaN σs where there are none.
        let flat: Vec<f64> = local
            .iter()
            .flat_map(|(&f, v)| {
                let [ls, s] = v.sigma.map_or([f64::NAN; 2], |s| s.map(f64::from));
                [f as f64, v.forward as f64, v.lateral as f64, ls, s]
            })
            .collect();
        let rows = self.cluster.share_rows(Tensor::from_slice(&flat).view([-1, 5]))?;
        let rows = Vec::<f64>::try_from(rows.reshape([-1]))?;
        let velocity = |r: &[f64]| Velocity {
            forward: r[1] as f32,
            lateral: r[2] as f32,
            sigma: (!r[3].is_nan()).then(|| [r[3] as f32, r[4] as f32]),
        };
        Ok(rows.chunks(5).map(|r| (r[0] as u32, velocity(r))).collect())
    }

    /// Whether the run has a best model of `task` (as rank 0 sees the run folder).
    pub fn has_best(&self, task: Task) -> Result<bool> {
        Ok(self.cluster.agree(&[self.run.best(task).exists() as i64])?[0] == 1)
    }

    /// Loads the best model of `task` into `model`: rank 0 reads it from the run folder and
    /// every other rank receives rank 0's values.
    pub fn load_best(&self, task: Task, model: &Model) -> Result<()> {
        if self.cluster.is_writer() {
            crate::weights::load(&model.vs, &self.run.best(task))?;
        }
        self.cluster.broadcast_variables(&model.vs)
    }

    /// Builds the stage's network from the run's seed, moved to the session's device.
    pub fn model(&self, task: Task) -> Model {
        tch::manual_seed(self.cfg.seed);
        Model::new(task, &self.cfg.net(), self.device)
    }
}

/// The `data_path` a run was made on, as its config records it.
fn made_on(run: &RunDir) -> Result<String> {
    Ok(Config::load(Some(&run.config_path()), &[])?.data_path)
}

/// The data folder's name and fingerprint where `cfg.data_path` holds other data than the
/// run recorded (another path, and not a copy of the same dataset). The name keys the
/// run's velocity folder and tables of that data; where the run already holds a velocity
/// folder of that name made on other data (two datasets both called `ds`), the name
/// also carries the start of this data's fingerprint hash, so that both live in one run.
fn other_data(run: &RunDir, cfg: &Config) -> Result<Option<(String, String)>> {
    let made_on = made_on(run)?;
    if made_on == cfg.data_path {
        return Ok(None);
    }
    let fp = |p: &str| crate::data::moseve::fingerprint(Path::new(p)).ok();
    let here = fp(&cfg.data_path).unwrap_or_default();
    if Path::new(&made_on).exists() && fp(&made_on).as_deref() == Some(here.as_str()) {
        return Ok(None);
    }
    let name = Path::new(&cfg.data_path).file_name().map_or("data".into(), |n| n.to_string_lossy().into_owned());
    let taken = run.velocity_pred_of(Some(&name));
    if taken.exists() && RunDir::check_velocity_source(&taken, &cfg.data_path, &here).is_err() {
        let key = &crate::fsutil::bytes_hash(here.as_bytes())[..8];
        return Ok(Some((format!("{name}-{key}"), here)));
    }
    Ok(Some((name, here)))
}
