//! Experiment configuration: YAML files with Hydra-style `key.sub=value` overrides,
//! deserialised into typed structs and checked for impossible values.
//!
//! Top-level and `model.*` key names follow the reference's config files, so that a file
//! written for the reference reads the same here.
//!
//! `sections` holds the typed sections, `load` reads a file (with its size and depth
//! guard), `overrides` applies `key=value` overrides, `hydra` reads the authors' Hydra
//! files, and `validate` checks every section, each by itself.

mod args;
mod hydra;
mod load;
mod overrides;
pub mod reference;
mod sections;
mod validate;

pub use args::ConfigArgs;
pub use sections::*;

use crate::device::{AllocatorCache, KernelPath, Runtime};
use crate::distributed::DistributedConfig;
use crate::task::Task;
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Name of the run folder under `checkpoints/`.
    pub experiment: String,
    /// Points sampled per frame; every level of the encoder divides it by 4.
    #[schemars(range(min = 1, max = 1048576))]
    pub num_point: i64,
    /// Frame pairs a training step.
    #[schemars(range(min = 1, max = 4096))]
    pub batch_size: i64,
    /// Training epochs of a stage without its own `epoch`.
    #[schemars(range(min = 1))]
    pub epoch: i64,
    /// Adam's initial learning rate.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub learning_rate: f64,
    /// Adam's L2 weight decay.
    #[schemars(range(min = 0))]
    pub weight_decay: f64,
    /// Factor applied to the learning rate and the BN momentum every `step_size` epochs.
    #[schemars(range(max = 1), extend("exclusiveMinimum" = 0))]
    pub lr_decay: f64,
    /// Epochs between decays of the learning rate and the BatchNorm momentum.
    #[schemars(range(min = 1))]
    pub step_size: i64,
    /// The optimiser (the reference's Adam).
    pub optimizer: Optimizer,
    /// The dataset folder, in the RadarMOSEVE layout (`radarmoseve convert` makes one).
    pub data_path: String,
    /// Seeds sampling, augmentation, initialisation and dropout: the same seed repeats a run.
    pub seed: i64,
    /// `auto`, `cpu`, `cuda` or `cuda:N`.
    pub device: String,
    /// libtorch intra-op threads; 0 keeps libtorch's default.
    #[schemars(range(min = 0, max = 1024))]
    pub num_threads: i64,
    /// `f32`, or `bf16`: mixed precision with bf16 matrix products (AMX or CUDA) and
    /// float32 master weights, normalisation and losses.
    pub precision: Precision,
    /// Freed CPU blocks: `false` back to the kernel, `true` all kept, or a size in MiB kept.
    pub allocator_cache: AllocatorCache,
    /// The attention's softmax and weighted sum in one CPU kernel (float32 and bf16);
    /// `false` runs libtorch's ops, as CUDA and exported graphs always do.
    pub fused_attention: bool,
    /// The fused kernels' path: `auto`, `portable` or `avx512_bf16` (the same numbers to
    /// float32 rounding; `bench` compares them). Left out of saved configs at `auto`.
    #[serde(skip_serializing_if = "KernelPath::is_auto")]
    #[schemars(extend("default" = "auto"))]
    pub kernels: KernelPath,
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
            kernels: KernelPath::Auto,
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

impl Config {
    /// The ego-motion's evidence MOS takes (`model.mos_evidence`): within the full-frame
    /// RANSAC's band, the static set the selection refits; with the threshold's margin
    /// where the residual head starts from it (`model.mos_head: residual`); with the points'
    /// support where MOS takes it (`model.mos_support`).
    pub fn mos_evidence(&self) -> Option<crate::egomotion::Evidence> {
        let margin = (self.model.mos_head == MosHead::Residual).then_some(self.baselines.mos_threshold);
        let support = self.model.mos_support.then(|| self.baselines.support());
        self.model.mos_evidence.then_some(crate::egomotion::Evidence {
            band: self.baselines.ransac_full_threshold,
            margin,
            support,
        })
    }

    pub fn to_yaml(&self) -> String {
        serde_yaml::to_string(self).expect("a Config always serialises")
    }

    /// Every setting under its dotted key (`model.nneighbor`), in key order.
    pub fn leaves(&self) -> std::collections::BTreeMap<String, serde_yaml::Value> {
        let mut out = std::collections::BTreeMap::new();
        flatten("", &serde_yaml::to_value(self).expect("a Config always serialises"), &mut out);
        out
    }

    /// Every key a file or an override may set, dotted: the leaves of a config with every
    /// optional key given (the stage sections' and, left out at their defaults, the
    /// distributed section's).
    pub fn keys() -> std::collections::BTreeSet<String> {
        let stage = StageConfig { epoch: Some(1), step_size: Some(1), learning_rate: Some(1.0), batch_size: Some(1) };
        let mut c = Config { eve: stage.clone(), mos: stage, ..Config::default() };
        c.distributed.timeout_s += 1.0;
        c.leaves().into_keys().collect()
    }

    /// The keys whose values differ from `other`'s, as `key: this → other`, in key order.
    pub fn differences(&self, other: &Config) -> Vec<String> {
        let text = |c: &Config| -> std::collections::BTreeMap<String, String> {
            c.leaves()
                .into_iter()
                .map(|(k, v)| (k, serde_yaml::to_string(&v).unwrap_or_default().trim().to_string()))
                .collect()
        };
        let (a, b) = (text(self), text(other));
        let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
        let show = |v: Option<&String>| v.map_or("(none)".to_string(), String::clone);
        keys.into_iter()
            .filter(|k| a.get(*k) != b.get(*k))
            .map(|k| format!("{k}: {} → {}", show(a.get(k)), show(b.get(k))))
            .collect()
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
            kernels: self.kernels,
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
}

/// Every leaf of a YAML value under its dotted key.
fn flatten(prefix: &str, v: &serde_yaml::Value, out: &mut std::collections::BTreeMap<String, serde_yaml::Value>) {
    match v {
        serde_yaml::Value::Mapping(m) => {
            for (k, v) in m {
                let k = k.as_str().map_or_else(|| format!("{k:?}"), str::to_string);
                let key = if prefix.is_empty() { k } else { format!("{prefix}.{k}") };
                flatten(&key, v, out);
            }
        }
        leaf => {
            out.insert(prefix.to_string(), leaf.clone());
        }
    }
}
