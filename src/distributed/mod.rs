//! Data-parallel training on PyTorch's own engine, c10d, launched as `torchrun` launches:
//! every rank holds a replica, trains on its shard of each batch, and the replicas stay
//! identical because gradients are averaged before every step and rank 0's parameters and
//! buffers are what every rank starts from.
//!
//! `Cluster` is what the trainer sees. Single-process it is a no-op, so that one code path
//! serves both; with a group it is the only place that calls collectives.

mod group;
mod launch;
mod rendezvous;

pub use group::{Group, AVAILABLE};
pub use launch::Launch;

use crate::data::loader::Shard;
use crate::metrics::Metric;
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Duration;
use tch::nn::VarStore;
use tch::{Kind, Tensor};

/// The `distributed:` config section (read only in a multi-process launch).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DistributedConfig {
    /// BatchNorm statistics over the whole global batch instead of each rank's part.
    pub sync_batchnorm: bool,
    /// How long a collective (and the rendezvous) waits for the other ranks.
    pub timeout_s: f64,
    /// Gradients are all-reduced in flat buckets of at most this size.
    pub bucket_mb: f64,
}

impl Default for DistributedConfig {
    fn default() -> Self {
        // PyTorch's defaults: a 30-minute timeout and 25 MB buckets, as DDP uses.
        DistributedConfig { sync_batchnorm: false, timeout_s: 1800.0, bucket_mb: 25.0 }
    }
}

impl DistributedConfig {
    pub fn is_default(&self) -> bool {
        *self == DistributedConfig::default()
    }
}

/// This process's ranks: one (no group) or a c10d group.
#[derive(Clone)]
pub struct Cluster {
    group: Option<Arc<Group>>,
    local_rank: usize,
    bucket_bytes: usize,
    sync_batchnorm: bool,
}

impl Cluster {
    pub fn single() -> Cluster {
        Cluster { group: None, local_rank: 0, bucket_bytes: 0, sync_batchnorm: false }
    }

    /// Joins the launch described by the environment, or stays single without one.
    pub fn from_env(cfg: &DistributedConfig) -> Result<Cluster> {
        let Some(launch) = Launch::from_env()? else {
            return Ok(Cluster::single());
        };
        let group = Group::connect(&launch, Duration::from_secs_f64(cfg.timeout_s))?;
        Ok(Cluster {
            group: Some(Arc::new(group)),
            local_rank: launch.local_rank,
            bucket_bytes: (cfg.bucket_mb * 1e6) as usize,
            sync_batchnorm: cfg.sync_batchnorm,
        })
    }

    pub fn rank(&self) -> usize {
        self.group.as_ref().map_or(0, |g| g.rank())
    }

    pub fn world(&self) -> usize {
        self.group.as_ref().map_or(1, |g| g.world())
    }

    pub fn local_rank(&self) -> usize {
        self.local_rank
    }

    /// Rank 0 alone writes checkpoints, logs and results.
    pub fn is_writer(&self) -> bool {
        self.rank() == 0
    }

    pub fn shard(&self) -> Shard {
        Shard { rank: self.rank(), world: self.world() }
    }

    /// The group BatchNorm synchronises over, when `distributed.sync_batchnorm` asks.
    pub fn batchnorm_group(&self) -> Option<Arc<Group>> {
        self.group.clone().filter(|_| self.sync_batchnorm)
    }

    /// `t` becomes its sum over ranks.
    pub fn sum(&self, t: &mut Tensor) -> Result<()> {
        match &self.group {
            Some(g) => g.all_reduce_sum(t),
            None => Ok(()),
        }
    }

    /// One training step's loss, its logged parts and the stop request, agreed over ranks:
    /// the means of the losses (so a NaN anywhere is seen everywhere), and a stop asked on
    /// any rank stops all of them after the same batch.
    pub fn step_values(&self, loss: f64, parts: &[(Metric, f64)], stop: bool) -> Result<StepValues> {
        let mut v = vec![loss];
        v.extend(parts.iter().map(|p| p.1));
        v.push(stop as u8 as f64);
        let mut t = Tensor::from_slice(&v);
        self.sum(&mut t)?;
        let v = Vec::<f64>::try_from(&t)?;
        let world = self.world() as f64;
        let n = parts.len();
        Ok(StepValues { loss: v[0] / world, parts: v[1..=n].iter().map(|x| x / world).collect(), stop: v[n + 1] > 0.0 })
    }

    /// Rank 0's values of `values` on every rank (a decision only rank 0 can make).
    pub fn agree(&self, values: &[i64]) -> Result<Vec<i64>> {
        let Some(g) = &self.group else { return Ok(values.to_vec()) };
        let mut t = Tensor::from_slice(values);
        g.broadcast(&mut t, 0)?;
        Ok(Vec::<i64>::try_from(&t)?)
    }

    /// Rank 0's float64 rows (any count) on every rank.
    pub fn share_rows(&self, rows: Tensor) -> Result<Tensor> {
        let Some(g) = &self.group else { return Ok(rows) };
        let size = self.agree(&rows.size())?;
        let mut t = if self.is_writer() {
            rows.to_kind(Kind::Double)
        } else {
            Tensor::zeros(&size, (Kind::Double, rows.device()))
        };
        g.broadcast(&mut t, 0)?;
        Ok(t)
    }

    /// Rank 0's parameters and buffers on every rank (at the start and after a resume).
    pub fn broadcast_variables(&self, vs: &VarStore) -> Result<()> {
        self.broadcast_selected(vs, |_| true)
    }

    /// Rank 0's buffers (BatchNorm running statistics) on every rank, after a step, so
    /// that the replicas stay identical.
    pub fn broadcast_buffers(&self, vs: &VarStore) -> Result<()> {
        self.broadcast_selected(vs, |t| !t.requires_grad())
    }

    /// Rank 0's values of the variables `keep` selects; a single process (every step, for
    /// the buffers) does not even list them.
    fn broadcast_selected(&self, vs: &VarStore, keep: impl Fn(&Tensor) -> bool) -> Result<()> {
        match self.group {
            Some(_) => self.broadcast(sorted(vs, keep)),
            None => Ok(()),
        }
    }

    /// Rank 0's values of `tensors` on every rank, in buckets.
    pub fn broadcast(&self, tensors: Vec<Tensor>) -> Result<()> {
        let Some(g) = &self.group else { return Ok(()) };
        tch::no_grad(|| each_bucket(&tensors, self.bucket_bytes, |flat| g.broadcast(flat, 0)))
    }

    /// Replaces every parameter's gradient by its mean over ranks, bucket by bucket.
    pub fn average_gradients(&self, vs: &VarStore) -> Result<()> {
        let Some(g) = &self.group else { return Ok(()) };
        let mut grads = Vec::new();
        for (name, p) in sorted_named(vs, |t| t.requires_grad()) {
            let grad = p.grad();
            if !grad.defined() {
                // Buckets must line up across ranks: a parameter without a gradient on one
                // rank would shift every later one.
                bail!(
                    "rank {}: parameter {name} received no gradient; every parameter must take part in the loss",
                    g.rank()
                );
            }
            grads.push(grad);
        }
        let world = g.world() as f64;
        tch::no_grad(|| {
            each_bucket(&grads, self.bucket_bytes, |flat| {
                g.all_reduce_sum(flat)?;
                let _ = flat.g_div_scalar_(world);
                Ok(())
            })
        })
    }
}

/// What every rank agrees on after a training step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepValues {
    pub loss: f64,
    pub parts: Vec<f64>,
    pub stop: bool,
}

/// The variables of `vs` that `keep` selects, in name order: the order every rank shares
/// (a VarStore's own order is a hash map's).
fn sorted_named(vs: &VarStore, keep: impl Fn(&Tensor) -> bool) -> Vec<(String, Tensor)> {
    let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(_, t)| keep(t)).collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    named
}

fn sorted(vs: &VarStore, keep: impl Fn(&Tensor) -> bool) -> Vec<Tensor> {
    sorted_named(vs, keep).into_iter().map(|(_, t)| t).collect()
}

/// Runs `op` on flat copies of consecutive runs of `tensors` (same kind and device, at most
/// `bytes` each, one tensor at least), then copies the results back: one collective per
/// bucket rather than per tensor.
fn each_bucket(tensors: &[Tensor], bytes: usize, mut op: impl FnMut(&mut Tensor) -> Result<()>) -> Result<()> {
    let mut start = 0;
    while start < tensors.len() {
        let key = |t: &Tensor| (t.kind(), t.device());
        let mut end = start + 1;
        let mut size = tensors[start].numel() * tensors[start].kind().elt_size_in_bytes();
        while end < tensors.len() && key(&tensors[end]) == key(&tensors[start]) {
            let next = tensors[end].numel() * tensors[end].kind().elt_size_in_bytes();
            if size + next > bytes {
                break;
            }
            size += next;
            end += 1;
        }
        let part = &tensors[start..end];
        let mut flat = Tensor::cat(&part.iter().map(|t| t.reshape([-1])).collect::<Vec<_>>(), 0);
        op(&mut flat)?;
        let mut offset = 0;
        for t in part {
            let n = t.numel() as i64;
            t.shallow_clone().copy_(&flat.narrow(0, offset, n).view_as(t));
            offset += n;
        }
        start = end;
    }
    Ok(())
}

/// Sends this process's standard output to /dev/null (the other ranks of a distributed run,
/// whose lines rank 0 already prints).
pub fn silence_stdout() -> Result<()> {
    use anyhow::Context as _;
    use std::io::Write;
    use std::os::fd::AsRawFd;
    let null = std::fs::OpenOptions::new().write(true).open("/dev/null").context("cannot open /dev/null")?;
    std::io::stdout().flush()?;
    // SAFETY: both descriptors are open; dup2 replaces descriptor 1 atomically.
    if unsafe { libc::dup2(null.as_raw_fd(), libc::STDOUT_FILENO) } < 0 {
        bail!("cannot redirect standard output: {}", std::io::Error::last_os_error());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_cover_every_tensor_once_in_order_and_respect_the_size() {
        let ts: Vec<Tensor> =
            [3i64, 5, 2, 7].iter().map(|&n| Tensor::ones([n], (Kind::Float, tch::Device::Cpu))).collect();
        let mut sizes = Vec::new();
        // 8 floats = 32 bytes: [3, 5], [2], [7] (a tensor larger than the rest of a bucket
        // starts a new one).
        each_bucket(&ts, 32, |flat| {
            sizes.push(flat.numel());
            let _ = flat.g_mul_scalar_(2.0);
            Ok(())
        })
        .unwrap();
        assert_eq!(sizes, vec![8, 2, 7]);
        for t in &ts {
            assert_eq!(t.sum(Kind::Float).double_value(&[]), 2.0 * t.numel() as f64);
        }
    }

    #[test]
    fn a_bucket_never_mixes_kinds() {
        let ts = vec![
            Tensor::ones([2], (Kind::Float, tch::Device::Cpu)),
            Tensor::ones([2], (Kind::Int64, tch::Device::Cpu)),
        ];
        let mut kinds = Vec::new();
        each_bucket(&ts, 1 << 20, |flat| {
            kinds.push(flat.kind());
            Ok(())
        })
        .unwrap();
        assert_eq!(kinds, vec![Kind::Float, Kind::Int64]);
    }

    #[test]
    fn a_single_process_cluster_changes_nothing() {
        let c = Cluster::single();
        let mut t = Tensor::from_slice(&[1.0f32, 2.0]);
        c.sum(&mut t).unwrap();
        assert_eq!(Vec::<f32>::try_from(&t).unwrap(), vec![1.0, 2.0]);
        assert_eq!(c.agree(&[4, 5]).unwrap(), vec![4, 5]);
        assert!(c.is_writer() && c.world() == 1);
    }
}
