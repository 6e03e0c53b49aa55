//! Impossible values, refused with the key that holds them. Each section checks itself;
//! `Config::validate` checks the top-level keys and asks every section in turn.

use super::{
    BaselineConfig, Config, DataConfig, EgoMotion, EveHead, ModelConfig, MosHead, MosVelocity, StageConfig, TrainConfig,
};
use crate::distributed::DistributedConfig;
use anyhow::{bail, Context, Result};

impl Config {
    pub fn validate(&self) -> Result<()> {
        crate::fsutil::ensure_folder_name(&self.experiment).context("key `experiment`")?;
        positive("num_point", self.num_point)?;
        at_most("num_point", self.num_point, MAX_NUM_POINT)?;
        self.model.validate(self.num_point)?;
        positive("batch_size", self.batch_size)?;
        at_most("batch_size", self.batch_size, MAX_BATCH_SIZE)?;
        self.distributed.validate()?;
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
        at_most("num_threads", self.num_threads, MAX_THREADS)?;
        crate::device::parse(&self.device).context("key `device`")?;
        self.data.validate()?;
        self.eve.validate("eve")?;
        self.mos.validate("mos")?;
        self.train.validate()?;
        self.baselines.validate()
    }
}

impl ModelConfig {
    /// The network's shape at `num_point` points: every level's points, neighbourhood and
    /// channel settings.
    pub fn validate(&self, num_point: i64) -> Result<()> {
        positive("model.nneighbor", self.nneighbor)?;
        at_most("model.nneighbor", self.nneighbor, MAX_NEIGHBOURS)?;
        positive("model.transformer_dim", self.transformer_dim)?;
        at_most("model.transformer_dim", self.transformer_dim, MAX_DIM)?;
        if !(1..=6).contains(&self.nblocks) {
            bail!("model.nblocks = {}: allowed values are 1 to 6", self.nblocks);
        }
        let div = 4i64.pow(self.nblocks as u32);
        if num_point % div != 0 {
            bail!(
                "num_point = {num_point}: must be divisible by 4^nblocks = {div} (model.nblocks = {}), \
                 for example {}",
                self.nblocks,
                (num_point / div).max(1) * div
            );
        }
        if self.nneighbor > num_point {
            bail!(
                "model.nneighbor = {}: more than num_point = {num_point}, so every neighbourhood would be the whole frame",
                self.nneighbor,
            );
        }
        if self.input_dim != 4 {
            bail!("model.input_dim = {}: only 4 (x, y, z, v) is supported", self.input_dim);
        }
        if !(self.ball_radius > 0.0 && self.ball_radius.is_finite()) {
            bail!("model.ball_radius = {}: must be a positive distance in metres", self.ball_radius);
        }
        if !(0..=10).contains(&self.eve_irls_steps) {
            bail!("model.eve_irls_steps = {}: allowed values are 0 to 10", self.eve_irls_steps);
        }
        if !(self.eve_irls_width > 0.0 && self.eve_irls_width.is_finite()) {
            bail!("model.eve_irls_width = {}: must be a positive speed in m/s", self.eve_irls_width);
        }
        if self.ego_motion == EgoMotion::Planar && self.eve_head != EveHead::DopplerFit {
            bail!("model.ego_motion = planar: needs model.eve_head = doppler_fit (the paper's head gives the forward speed only)");
        }
        if self.mos_evidence && self.eve_head != EveHead::DopplerFit {
            bail!("model.mos_evidence = true: needs model.eve_head = doppler_fit (the evidence is scaled by the estimate's σ, which the paper's head does not give)");
        }
        if self.mos_evidence && self.mos_velocity != MosVelocity::Compensated {
            bail!("model.mos_evidence = true: needs model.mos_velocity = compensated (the evidence is of the compensated velocity)");
        }
        if self.mos_head == MosHead::Residual && !self.mos_evidence {
            bail!("model.mos_head = residual: needs model.mos_evidence = true (the threshold's margin is in units of the ego-motion's σ, part of its evidence)");
        }
        if self.mos_support && !self.mos_evidence {
            bail!("model.mos_support = true: needs model.mos_evidence = true (the support is one of the evidence's channels)");
        }
        if self.mos_static_weight && self.eve_head != EveHead::DopplerFit {
            bail!(
                "model.mos_static_weight = true: needs model.eve_head = doppler_fit (the paper's head weighs no point)"
            );
        }
        if self.mos_static_weight && self.mos_velocity != MosVelocity::Compensated {
            bail!("model.mos_static_weight = true: needs model.mos_velocity = compensated (MOS's other inputs are the compensated frame's)");
        }
        if !(0.0..1.0).contains(&self.dropout) {
            bail!("model.dropout = {}: must be in [0, 1)", self.dropout);
        }
        Ok(())
    }
}

impl DistributedConfig {
    pub fn validate(&self) -> Result<()> {
        for (key, v) in [("distributed.timeout_s", self.timeout_s), ("distributed.bucket_mb", self.bucket_mb)] {
            if v.is_nan() || v <= 0.0 || v.is_infinite() {
                bail!("{key} = {v}: must be a positive number");
            }
        }
        Ok(())
    }
}

impl DataConfig {
    pub fn validate(&self) -> Result<()> {
        if self.frame_interval == 0 {
            bail!("data.frame_interval = 0: must be at least 1 frame");
        }
        if !(self.scale_range[0] > 0.0 && self.scale_range[0] <= self.scale_range[1]) {
            bail!("data.scale_range = {:?}: must be [lo, hi] with 0 < lo <= hi", self.scale_range);
        }
        if !(self.shift >= 0.0 && self.speed_noise >= 0.0) {
            bail!("data.shift and data.speed_noise must be zero or positive");
        }
        if !(self.frame_rate_hz > 0.0 && self.frame_rate_hz.is_finite()) {
            bail!("data.frame_rate_hz = {}: must be a positive number (Hz)", self.frame_rate_hz);
        }
        Ok(())
    }
}

impl StageConfig {
    /// The `name` section (`eve` or `mos`): each value it sets must be usable.
    pub fn validate(&self, name: &str) -> Result<()> {
        for (key, v) in [("epoch", self.epoch), ("step_size", self.step_size), ("batch_size", self.batch_size)] {
            if let Some(v) = v {
                positive(&format!("{name}.{key}"), v)?;
            }
        }
        if self.learning_rate.is_some_and(|lr| !(lr > 0.0 && lr.is_finite())) {
            bail!("{name}.learning_rate: must be a positive number");
        }
        Ok(())
    }
}

impl TrainConfig {
    pub fn validate(&self) -> Result<()> {
        let w = &self.class_weights;
        if !(w.iter().all(|w| *w >= 0.0) && w.iter().any(|w| *w > 0.0)) {
            bail!("train.class_weights = {w:?}: must be non-negative and not both zero");
        }
        if !(self.doppler_loss_weight >= 0.0 && self.doppler_loss_weight.is_finite()) {
            bail!("train.doppler_loss_weight = {}: must be zero or positive", self.doppler_loss_weight);
        }
        if !(self.consistency_weight >= 0.0 && self.consistency_weight.is_finite()) {
            bail!("train.consistency_weight = {}: must be zero or positive", self.consistency_weight);
        }
        if !(0.0..=1.0).contains(&self.teacher_decay) {
            bail!("train.teacher_decay = {}: must be in [0, 1]", self.teacher_decay);
        }
        if !(0.0..=1.0).contains(&self.bn_momentum) || !(0.0..=1.0).contains(&self.bn_momentum_floor) {
            bail!("train.bn_momentum and train.bn_momentum_floor must be in [0, 1]");
        }
        Ok(())
    }
}

impl BaselineConfig {
    pub fn validate(&self) -> Result<()> {
        if self.ransac_iterations == 0 || self.ransac_threshold <= 0.0 {
            bail!("baselines.ransac_iterations and baselines.ransac_threshold must be positive");
        }
        for (key, v) in [
            ("baselines.ransac_threshold", self.ransac_threshold),
            ("baselines.mos_threshold", self.mos_threshold),
            ("baselines.icp_max_distance", self.icp_max_distance),
            ("baselines.icp_moving_residual", self.icp_moving_residual),
            ("baselines.ransac_full_threshold", self.ransac_full_threshold),
            ("baselines.support_radius", self.support_radius),
            ("baselines.support_doppler", self.support_doppler),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                bail!("{key} = {v}: must be a positive number");
            }
        }
        if !(self.ransac_confidence > 0.0 && self.ransac_confidence < 1.0) {
            bail!("baselines.ransac_confidence = {}: must be in (0, 1)", self.ransac_confidence);
        }
        for (key, values) in
            [("baselines.consensus_windows", &self.consensus_windows), ("baselines.cluster_radii", &self.cluster_radii)]
        {
            if values.is_empty() || values.iter().any(|k| !(*k > 0.0 && k.is_finite())) {
                bail!("{key} = {values:?}: must be one or more positive numbers");
            }
        }
        for (key, v) in [
            ("baselines.ransac_iterations", self.ransac_iterations),
            ("baselines.icp_iterations", self.icp_iterations),
            ("baselines.ransac_max_iterations", self.ransac_max_iterations),
            ("baselines.consensus_min_inliers", self.consensus_min_inliers.max(1)),
        ] {
            if !(1..=MAX_ITERATIONS).contains(&v) {
                bail!("{key} = {v}: must be 1 to {MAX_ITERATIONS}");
            }
        }
        Ok(())
    }
}

/// Sizes no experiment reaches and nothing past which fits the machine: refused before
/// anything is allocated.
const MAX_NUM_POINT: i64 = 1 << 20;
const MAX_BATCH_SIZE: i64 = 4096;
const MAX_THREADS: i64 = 1024;
const MAX_NEIGHBOURS: i64 = 1024;
const MAX_DIM: i64 = 8192;
const MAX_ITERATIONS: usize = 1_000_000;

fn at_most(key: &str, v: i64, max: i64) -> Result<()> {
    if v > max {
        bail!("{key} = {v}: at most {max}");
    }
    Ok(())
}

fn positive(key: &str, v: i64) -> Result<()> {
    if v <= 0 {
        bail!("{key} = {v}: must be a positive integer");
    }
    Ok(())
}
