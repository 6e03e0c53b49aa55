//! Experiment configuration: YAML files with Hydra-style `key.sub=value` overrides,
//! deserialised into typed structs and checked for impossible values.
//!
//! Top-level and `model.*` key names follow the reference's config files, so that a file
//! written for the reference reads the same here.

use crate::data::pairs::VelocityFrames;
use crate::device::{AllocatorCache, Runtime};
use crate::distributed::DistributedConfig;
use crate::neighbours::{FpsStart, NeighbourBackend};
use crate::task::Task;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Name of the run folder under `checkpoints/`.
    pub experiment: String,
    /// Points sampled per frame; every level of the encoder divides it by 4.
    pub num_point: i64,
    pub batch_size: i64,
    pub epoch: i64,
    pub learning_rate: f64,
    pub weight_decay: f64,
    /// Factor applied to the learning rate and the BN momentum every `step_size` epochs.
    pub lr_decay: f64,
    pub step_size: i64,
    pub optimizer: Optimizer,
    pub data_path: String,
    pub seed: i64,
    /// `auto`, `cpu`, `cuda` or `cuda:N`.
    pub device: String,
    /// libtorch intra-op threads; 0 keeps libtorch's default.
    pub num_threads: i64,
    /// `f32`, or `bf16`: mixed precision with bf16 matrix products (AMX or CUDA) and
    /// float32 master weights, normalisation and losses.
    pub precision: Precision,
    /// Freed CPU blocks: `false` back to the kernel, `true` all kept, or a size in MiB kept.
    pub allocator_cache: AllocatorCache,
    /// The attention's softmax and weighted sum in one CPU kernel (float32 and bf16);
    /// `false` runs libtorch's ops, as CUDA and exported graphs always do.
    pub fused_attention: bool,
    pub model: ModelConfig,
    pub data: DataConfig,
    pub train: TrainConfig,
    /// Stage-specific values that override the top-level ones (the paper trains EVE for 60
    /// epochs with step 20 and MOS for 50 with step 10).
    pub eve: StageConfig,
    pub mos: StageConfig,
    pub baselines: BaselineConfig,
    /// Multi-process training (used only under a torchrun-style launch). Left out of saved
    /// configs while at its defaults, so that run folders made before it still resume.
    #[serde(skip_serializing_if = "DistributedConfig::is_default")]
    pub distributed: DistributedConfig,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StageConfig {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub epoch: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub step_size: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub learning_rate: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub batch_size: Option<i64>,
}

/// Schedule floors, loss weights and where runs go.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub lr_floor: f64,
    /// BatchNorm momentum at epoch 0, decayed by `lr_decay` every `step_size` epochs.
    pub bn_momentum: f64,
    pub bn_momentum_floor: f64,
    /// MOS cross-entropy weights for (static, moving).
    pub class_weights: [f64; 2],
    /// Weight of EVE's Doppler loss next to its MSE (1 as the reference; 0 turns it off, the
    /// paper's supplementary ablation).
    pub doppler_loss_weight: f64,
    /// Run folders are `<out_dir>/<experiment>`.
    pub out_dir: String,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            lr_floor: 1e-5,
            bn_momentum: 0.1,
            bn_momentum_floor: 0.01,
            class_weights: [1.0, 1.0],
            doppler_loss_weight: 1.0,
            out_dir: "checkpoints".into(),
        }
    }
}

/// The classical baselines of the paper (Tables 1–2; docs/reference.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BaselineConfig {
    /// RANSAC inlier threshold on the XY-plane Doppler residual (m/s).
    pub ransac_threshold: f64,
    pub ransac_iterations: usize,
    /// A point moves when its compensated |v'| exceeds this (m/s).
    pub mos_threshold: f64,
    pub icp_iterations: usize,
    /// ICP rejects nearest-neighbour pairs farther apart than this (m).
    pub icp_max_distance: f64,
    /// ICP's MOS: a point moves when its residual after alignment exceeds this (m).
    pub icp_moving_residual: f64,
}

impl Default for BaselineConfig {
    fn default() -> Self {
        BaselineConfig {
            ransac_threshold: 0.25,
            ransac_iterations: 200,
            mos_threshold: 0.6,
            icp_iterations: 20,
            icp_max_distance: 3.0,
            icp_moving_residual: 1.0,
        }
    }
}

/// The part of an experiment that shapes a network: the `model` section, the points per
/// frame (every encoder level divides it by 4) and the precision of the matrix products.
#[derive(Debug, Clone, PartialEq)]
pub struct NetConfig {
    pub model: ModelConfig,
    pub num_point: i64,
    pub precision: Precision,
    pub fused_attention: bool,
}

impl NetConfig {
    /// Number of points at encoder level `i` (0 = full resolution), as the reference
    /// computes it from the configured `num_point`.
    pub fn level_points(&self, i: i64) -> i64 {
        self.num_point / 4i64.pow(i as u32)
    }
}

/// Training settings of one stage after stage overrides.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageSettings {
    pub epochs: i64,
    pub step_size: i64,
    pub learning_rate: f64,
    pub batch_size: i64,
}

/// Pairing, sampling and augmentation (docs/reference.md, Data pipeline).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// a: the previous frame of t is t − a.
    pub frame_interval: u32,
    /// A pair needs more than this many static points in each frame.
    pub min_static_points: usize,
    /// EVE: xyz scale factor range, one factor for both frames.
    pub scale_range: [f64; 2],
    /// MOS: xyz shift U(−s, s)^3, one shift for both frames.
    pub shift: f64,
    /// MOS: noise U(−n, n) on each frame's compensation speed in training.
    pub speed_noise: f64,
    /// Radar frame rate (Hz): turns ICP's displacement over a frames into a speed.
    pub frame_rate_hz: f64,
    /// Which frames the velocity pass predicts: `reference` (those whose pair passes the
    /// EVE filter, as the authors' code) or `all` (every frame with t − a, as at deployment).
    pub velocity_frames: VelocityFrames,
}

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            frame_interval: 10,
            min_static_points: 5,
            scale_range: [0.8, 1.25],
            shift: 0.1,
            speed_noise: 0.2,
            frame_rate_hz: 10.0,
            velocity_frames: VelocityFrames::Reference,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Optimizer {
    Adam,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    F32,
    Bf16,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    pub nneighbor: i64,
    pub nblocks: i64,
    pub transformer_dim: i64,
    /// Point features fed to the network: x, y, z, v.
    pub input_dim: i64,
    /// Radius of the object-attention ball query, in metres.
    pub ball_radius: f64,
    /// Dropout probability of every attention block.
    pub dropout: f64,
    pub fps_start: FpsStart,
    pub neighbours: NeighbourBackend,
    /// Ablations of the paper's Table 3: object attention by ball query (the paper) or the
    /// original Point Transformer's kNN.
    pub object_attention: ObjectAttention,
    /// Scenario attention by dilated kNN (the paper) or plain kNN.
    pub scenario_attention: ScenarioAttention,
    /// Cross-attention from the current frame to the previous one (the paper); without it
    /// the current frame's coarsest features go on alone and the previous frame is unused.
    pub cross_attention: bool,
    /// Table 4: EVE sees x, y, z and the radial velocity (the paper), or x, y, z only.
    pub eve_velocity: bool,
    /// Table 4: MOS sees the compensated velocity (the paper), the raw one, or none.
    pub mos_velocity: MosVelocity,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObjectAttention {
    #[default]
    Ball,
    Knn,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScenarioAttention {
    #[default]
    Dilated,
    Knn,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MosVelocity {
    #[default]
    Compensated,
    Raw,
    None,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            experiment: "radarmoseve".into(),
            num_point: 512,
            batch_size: 4,
            epoch: 60,
            learning_rate: 1e-3,
            weight_decay: 1e-3,
            lr_decay: 0.5,
            step_size: 20,
            optimizer: Optimizer::Adam,
            data_path: "data/radarmoseve".into(),
            seed: 3108,
            device: "auto".into(),
            num_threads: 0,
            precision: Precision::F32,
            allocator_cache: AllocatorCache::default(),
            fused_attention: true,
            model: ModelConfig::default(),
            data: DataConfig::default(),
            train: TrainConfig::default(),
            eve: StageConfig::default(),
            mos: StageConfig::default(),
            baselines: BaselineConfig::default(),
            distributed: DistributedConfig::default(),
        }
    }
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            nneighbor: 16,
            nblocks: 2,
            transformer_dim: 512,
            input_dim: 4,
            ball_radius: 2.0,
            dropout: 0.2,
            fps_start: FpsStart::Random,
            neighbours: NeighbourBackend::Torch,
            object_attention: ObjectAttention::Ball,
            scenario_attention: ScenarioAttention::Dilated,
            cross_attention: true,
            eve_velocity: true,
            mos_velocity: MosVelocity::Compensated,
        }
    }
}

impl Config {
    /// Reads `path` (or the defaults when `None`), applies `key=value` overrides in order
    /// and validates the result.
    pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<Config> {
        let origin = path.map_or("<defaults>".to_string(), |p| p.display().to_string());
        let text = match path {
            Some(p) => std::fs::read_to_string(p).with_context(|| format!("cannot read config file {origin}"))?,
            None => String::new(),
        };
        check_size(&origin, &text)?;
        let text = if text.trim().is_empty() { "{}" } else { text.as_str() };
        let origin =
            if overrides.is_empty() { origin } else { format!("{origin} with overrides `{}`", overrides.join(" ")) };
        // A syntax error (an unclosed `[`) is reported as one, with its line, before any
        // key is looked at.
        let mut doc: serde_yaml::Value =
            serde_yaml::from_str(text).with_context(|| format!("{origin}: not valid YAML"))?;
        let authors = crate::config_hydra::translate(&mut doc, path.and_then(Path::parent), &origin)?;
        for line in &authors {
            eprintln!("{origin}: {line}");
        }
        let cfg: Config = if overrides.is_empty() && authors.is_empty() {
            // Straight from the text, so that errors carry the file's line numbers.
            let de = serde_yaml::Deserializer::from_str(text);
            serde_path_to_error::deserialize(de).map_err(|e| describe(&origin, e))?
        } else {
            for o in overrides {
                apply_override(&mut doc, o)?;
            }
            serde_path_to_error::deserialize(doc).map_err(|e| describe(&origin, e))?
        };
        cfg.validate().with_context(|| format!("{origin}: invalid config"))?;
        Ok(cfg)
    }

    pub fn to_yaml(&self) -> String {
        serde_yaml::to_string(self).expect("a Config always serialises")
    }

    /// Writes the resolved config, refusing to replace a different existing file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = self.to_yaml();
        if let Ok(existing) = std::fs::read_to_string(path) {
            if existing == text {
                return Ok(());
            }
            bail!("{} exists with a different config; not overwriting it", path.display());
        }
        crate::fsutil::write_atomic(path, text.as_bytes())
    }

    /// Settings that are allowed but do not do what they seem to, said once when a run
    /// opens: neighbourhoods larger than a level's points are cut to the points there.
    pub fn notes(&self) -> Vec<String> {
        let net = self.net();
        let k = self.model.nneighbor;
        (1..=self.model.nblocks)
            .map(|i| (i, net.level_points(i)))
            .find(|&(_, n)| n < k)
            .map(|(i, n)| {
                format!(
                    "model.nneighbor = {k} is more than the {n} points of encoder level {i} (num_point / 4^{i}); \
                     neighbourhoods there hold the {n} points available, as in the reference"
                )
            })
            .into_iter()
            .collect()
    }

    /// What the networks are built from.
    pub fn net(&self) -> NetConfig {
        NetConfig {
            model: self.model.clone(),
            num_point: self.num_point,
            precision: self.precision,
            fused_attention: self.fused_attention,
        }
    }

    /// What libtorch is set up with before a command runs.
    pub fn runtime(&self) -> Runtime {
        Runtime {
            device: self.device.clone(),
            num_threads: self.num_threads,
            allocator_cache: self.allocator_cache,
            seed: self.seed,
        }
    }

    pub fn stage(&self, task: Task) -> StageSettings {
        let s = match task {
            Task::Eve => &self.eve,
            Task::Mos => &self.mos,
        };
        StageSettings {
            epochs: s.epoch.unwrap_or(self.epoch),
            step_size: s.step_size.unwrap_or(self.step_size),
            learning_rate: s.learning_rate.unwrap_or(self.learning_rate),
            batch_size: s.batch_size.unwrap_or(self.batch_size),
        }
    }

    pub fn validate(&self) -> Result<()> {
        crate::fsutil::ensure_folder_name(&self.experiment).context("key `experiment`")?;
        self.validate_model()?;
        positive("batch_size", self.batch_size)?;
        for (key, v) in [
            ("distributed.timeout_s", self.distributed.timeout_s),
            ("distributed.bucket_mb", self.distributed.bucket_mb),
        ] {
            if v.is_nan() || v <= 0.0 || v.is_infinite() {
                bail!("{key} = {v}: must be a positive number");
            }
        }
        positive("epoch", self.epoch)?;
        positive("step_size", self.step_size)?;
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            bail!("learning_rate = {}: must be a positive number", self.learning_rate);
        }
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            bail!("weight_decay = {}: must be zero or positive", self.weight_decay);
        }
        if !(self.lr_decay > 0.0 && self.lr_decay <= 1.0) {
            bail!("lr_decay = {}: must be in (0, 1]", self.lr_decay);
        }
        if self.num_threads < 0 {
            bail!("num_threads = {}: must be 0 (libtorch default) or positive", self.num_threads);
        }
        crate::device::parse(&self.device).context("key `device`")?;
        self.validate_stages()
    }

    /// The network's shape: every level's points, neighbourhood and channel settings.
    fn validate_model(&self) -> Result<()> {
        let m = &self.model;
        positive("num_point", self.num_point)?;
        positive("model.nneighbor", m.nneighbor)?;
        positive("model.transformer_dim", m.transformer_dim)?;
        if !(1..=6).contains(&m.nblocks) {
            bail!("model.nblocks = {}: allowed values are 1 to 6", m.nblocks);
        }
        let div = 4i64.pow(m.nblocks as u32);
        if self.num_point % div != 0 {
            bail!(
                "num_point = {}: must be divisible by 4^nblocks = {div} (model.nblocks = {}), \
                 for example {}",
                self.num_point,
                m.nblocks,
                (self.num_point / div).max(1) * div
            );
        }
        if m.nneighbor > self.num_point {
            bail!(
                "model.nneighbor = {}: more than num_point = {}, so every neighbourhood would be the whole frame",
                m.nneighbor,
                self.num_point
            );
        }
        if m.input_dim != 4 {
            bail!("model.input_dim = {}: only 4 (x, y, z, v) is supported", m.input_dim);
        }
        if !(m.ball_radius > 0.0 && m.ball_radius.is_finite()) {
            bail!("model.ball_radius = {}: must be a positive distance in metres", m.ball_radius);
        }
        if !(0.0..1.0).contains(&m.dropout) {
            bail!("model.dropout = {}: must be in [0, 1)", m.dropout);
        }
        Ok(())
    }

    /// Data, stage schedules, training settings and baselines.
    fn validate_stages(&self) -> Result<()> {
        let d = &self.data;
        if d.frame_interval == 0 {
            bail!("data.frame_interval = 0: must be at least 1 frame");
        }
        if !(d.scale_range[0] > 0.0 && d.scale_range[0] <= d.scale_range[1]) {
            bail!("data.scale_range = {:?}: must be [lo, hi] with 0 < lo <= hi", d.scale_range);
        }
        if !(d.shift >= 0.0 && d.speed_noise >= 0.0) {
            bail!("data.shift and data.speed_noise must be zero or positive");
        }
        for (name, st) in [("eve", &self.eve), ("mos", &self.mos)] {
            for (key, v) in [("epoch", st.epoch), ("step_size", st.step_size), ("batch_size", st.batch_size)] {
                if let Some(v) = v {
                    positive(&format!("{name}.{key}"), v)?;
                }
            }
            if st.learning_rate.is_some_and(|lr| !(lr > 0.0 && lr.is_finite())) {
                bail!("{name}.learning_rate: must be a positive number");
            }
        }
        let t = &self.train;
        if !(t.class_weights.iter().all(|w| *w >= 0.0) && t.class_weights.iter().any(|w| *w > 0.0)) {
            bail!("train.class_weights = {:?}: must be non-negative and not both zero", t.class_weights);
        }
        if !(t.doppler_loss_weight >= 0.0 && t.doppler_loss_weight.is_finite()) {
            bail!("train.doppler_loss_weight = {}: must be zero or positive", t.doppler_loss_weight);
        }
        if !(0.0..=1.0).contains(&t.bn_momentum) || !(0.0..=1.0).contains(&t.bn_momentum_floor) {
            bail!("train.bn_momentum and train.bn_momentum_floor must be in [0, 1]");
        }
        if self.baselines.ransac_iterations == 0 || self.baselines.ransac_threshold <= 0.0 {
            bail!("baselines.ransac_iterations and baselines.ransac_threshold must be positive");
        }
        Ok(())
    }
}

/// Largest config file read, and deepest nesting of `[` / `{` or of indentation: far above
/// any real experiment, far below what makes the YAML parser take minutes.
const MAX_CONFIG_BYTES: usize = 1 << 20;
const MAX_CONFIG_DEPTH: usize = 64;

fn check_size(origin: &str, text: &str) -> Result<()> {
    if text.len() > MAX_CONFIG_BYTES {
        bail!("{origin}: {} bytes; a config file is at most {MAX_CONFIG_BYTES} bytes", text.len());
    }
    let (mut depth, mut deepest) = (0usize, 0usize);
    for c in text.chars() {
        match c {
            '[' | '{' => depth += 1,
            ']' | '}' => depth = depth.saturating_sub(1),
            _ => {}
        }
        deepest = deepest.max(depth);
    }
    let indent = text.lines().map(|l| l.len() - l.trim_start().len()).max().unwrap_or(0);
    if deepest > MAX_CONFIG_DEPTH || indent > 2 * MAX_CONFIG_DEPTH {
        bail!("{origin}: nested deeper than {MAX_CONFIG_DEPTH} levels; not an experiment config");
    }
    Ok(())
}

fn positive(key: &str, v: i64) -> Result<()> {
    if v <= 0 {
        bail!("{key} = {v}: must be a positive integer");
    }
    Ok(())
}

/// "file: key `model.nneighbor`: invalid type …": every error names the file and the key.
fn describe<E: std::fmt::Display>(origin: &str, e: serde_path_to_error::Error<E>) -> anyhow::Error {
    let key = e.path().to_string();
    let inner = e.into_inner().to_string();
    // serde_yaml sometimes names the path itself.
    let inner = inner.strip_prefix(&format!("{key}: ")).map(str::to_string).unwrap_or(inner);
    let hint = if inner.contains("unknown field") { " (configs/paper.yaml lists every key)" } else { "" };
    if key == "." || key.is_empty() {
        anyhow::anyhow!("{origin}: {inner}{hint}")
    } else {
        anyhow::anyhow!("{origin}: key `{key}`: {inner}{hint}")
    }
}

/// Sets `a.b.c=value` in the YAML tree, creating mappings on the way. The value is parsed
/// as YAML, so `8`, `1e-3`, `true` and `[1, 2]` get their natural types.
fn apply_override(doc: &mut serde_yaml::Value, spec: &str) -> Result<()> {
    let (key, raw) =
        spec.split_once('=').with_context(|| format!("override `{spec}`: expected key=value, e.g. batch_size=8"))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        bail!("override `{spec}`: empty key segment");
    }
    let value: serde_yaml::Value =
        serde_yaml::from_str(raw).with_context(|| format!("override `{spec}`: value is not valid YAML"))?;
    let mut node = doc;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let map = node
            .as_mapping_mut()
            .with_context(|| format!("override `{spec}`: `{}` is not a section", parts[..i].join(".")))?;
        let k = serde_yaml::Value::String((*part).to_string());
        if i + 1 == parts.len() {
            map.insert(k, value);
            return Ok(());
        }
        node = map.entry(k).or_insert_with(|| serde_yaml::Value::Mapping(Default::default()));
    }
    unreachable!("a key has at least one segment")
}

#[cfg(test)]
mod tests {
    use super::apply_override;
    use serde_yaml::Value;

    fn doc(text: &str) -> Value {
        serde_yaml::from_str(text).unwrap()
    }

    #[test]
    fn an_override_sets_a_nested_key_with_its_yaml_type() {
        let mut d = doc("model:\n  nblocks: 2\n");
        apply_override(&mut d, "model.transformer_dim=128").unwrap();
        apply_override(&mut d, "learning_rate=1e-3").unwrap();
        apply_override(&mut d, "train.class_weights=[1, 3]").unwrap();
        assert_eq!(d["model"]["transformer_dim"], Value::from(128));
        assert_eq!(d["model"]["nblocks"], Value::from(2), "siblings are kept");
        assert_eq!(d["learning_rate"].as_f64(), Some(1e-3));
        assert_eq!(d["train"]["class_weights"][1], Value::from(3), "missing sections are created");
    }

    #[test]
    fn a_later_override_wins_and_the_value_may_hold_an_equals_sign() {
        let mut d = doc("{}");
        apply_override(&mut d, "experiment=a").unwrap();
        apply_override(&mut d, "experiment=b=c").unwrap();
        assert_eq!(d["experiment"], Value::from("b=c"));
    }

    #[test]
    fn malformed_overrides_are_refused_with_the_override_named() {
        let mut d = doc("seed: 1\n");
        let err = |spec: &str, d: &mut Value| format!("{:#}", apply_override(d, spec).unwrap_err());
        assert!(err("batch_size", &mut d).contains("expected key=value"));
        assert!(err("model..k=1", &mut d).contains("empty key segment"));
        assert!(err("seed.x=1", &mut d).contains("`seed` is not a section"));
        assert!(err("seed=[1", &mut d).contains("`seed=[1`: value is not valid YAML"));
    }
}
