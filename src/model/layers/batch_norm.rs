//! BatchNorm with PyTorch's parameter names, a momentum the trainer changes per epoch, and
//! statistics synchronised over the ranks of a distributed run.

use super::mode::Mode;
use super::precision::full_precision;
use crate::distributed::Group;
use crate::ops::untracked_view;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use tch::nn::{Init, Path};
use tch::{Kind, Tensor};

/// What every BatchNorm of a model shares: the momentum, which the trainer decays per
/// epoch, and in synchronised distributed training the group whose ranks pool their
/// batch statistics.
#[derive(Clone)]
pub struct BnSettings(Arc<BnShared>);

struct BnShared {
    momentum: AtomicU64,
    sync: RwLock<Option<Arc<Group>>>,
    /// Why a synchronised pass fell back to this rank's statistics.
    failure: Mutex<Option<String>>,
}

impl std::fmt::Debug for BnSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "BnSettings(momentum {}, synchronised {})", self.get(), self.sync().is_some())
    }
}

impl BnSettings {
    pub fn new(m: f64) -> Self {
        BnSettings(Arc::new(BnShared {
            momentum: AtomicU64::new(m.to_bits()),
            sync: RwLock::new(None),
            failure: Mutex::new(None),
        }))
    }
    pub fn get(&self) -> f64 {
        f64::from_bits(self.0.momentum.load(Ordering::Relaxed))
    }
    pub fn set(&self, m: f64) {
        self.0.momentum.store(m.to_bits(), Ordering::Relaxed)
    }
    /// Training-mode statistics over every rank of `group` (None: this process's batch).
    pub fn set_sync(&self, group: Option<Arc<Group>>) {
        *self.0.sync.write().expect("BatchNorm settings") = group;
    }
    /// The failure of a synchronised pass since the last call: the step that saw it must
    /// not go on.
    pub fn take_failure(&self) -> Option<String> {
        self.0.failure.lock().expect("BatchNorm settings").take()
    }
    fn sync(&self) -> Option<Arc<Group>> {
        self.0.sync.read().expect("BatchNorm settings").clone()
    }
}

/// BatchNorm over the last axis (the channel axis), with statistics over all others:
/// BatchNorm1d/2d of the reference after its axis swaps.
#[derive(Debug)]
pub struct BatchNorm {
    weight: Tensor,
    bias: Tensor,
    running_mean: Tensor,
    running_var: Tensor,
    num_batches_tracked: Tensor,
    settings: BnSettings,
}

const BN_EPS: f64 = 1e-5;

impl BatchNorm {
    pub fn new(p: &Path, c: i64, settings: &BnSettings) -> Self {
        let num_batches_tracked = p.add("num_batches_tracked", Tensor::zeros([], (Kind::Int64, p.device())), false);
        BatchNorm {
            weight: p.var("weight", &[c], Init::Const(1.0)),
            bias: p.var("bias", &[c], Init::Const(0.0)),
            running_mean: p.zeros_no_train("running_mean", &[c]),
            running_var: p.ones_no_train("running_var", &[c]),
            num_batches_tracked,
            settings: settings.clone(),
        }
    }

    pub fn forward(&self, x: &Tensor, mode: Mode) -> Tensor {
        let shape = x.size();
        let c = *shape.last().unwrap();
        let flat = full_precision(x).reshape([-1, c]);
        let pooled = self.settings.sync().filter(|_| mode.train).and_then(|g| self.synchronised(&flat, &g));
        let y = match pooled {
            Some(y) => y,
            None => flat.batch_norm(
                Some(&self.weight),
                Some(&self.bias),
                Some(&self.running_mean),
                Some(&self.running_var),
                mode.train,
                self.settings.get(),
                BN_EPS,
                true,
            ),
        };
        if mode.train {
            tch::no_grad(|| {
                let mut n = self.num_batches_tracked.shallow_clone();
                let _ = n.g_add_scalar_(1);
            });
        }
        untracked_view(&y, &shape)
    }

    /// The evaluation-mode map y ↦ scale·y + shift per channel (float32): weight /
    /// √(running_var + ε) and bias − running_mean · scale.
    pub(super) fn affine(&self) -> (Tensor, Tensor) {
        let scale = &self.weight / (&self.running_var + BN_EPS).sqrt();
        let shift = &self.bias - &self.running_mean * &scale;
        (scale, shift)
    }

    /// The tensors `affine` reads.
    pub(super) fn parameters(&self) -> [&Tensor; 4] {
        [&self.weight, &self.bias, &self.running_mean, &self.running_var]
    }

    /// Training-mode BatchNorm with the mean and variance of the rows of every rank. Each
    /// rank's (count, mean, biased variance) are gathered with autograd, so the backward
    /// pass carries every rank's share of the gradient as SyncBatchNorm's does. The pooled
    /// variance adds the spread of the ranks' means to their variances, which stays exact
    /// where sum-of-squares formulas cancel. None when the gather fails, with the failure
    /// kept for `BnSettings::take_failure`: the forward pass cannot return it.
    fn synchronised(&self, flat: &Tensor, group: &Group) -> Option<Tensor> {
        let rows = flat.size()[0] as f64;
        let mean = flat.mean_dim([0i64].as_slice(), false, Kind::Float);
        let var = flat.var_correction([0i64].as_slice(), 0, false);
        let count = Tensor::full([1], rows, (Kind::Float, flat.device()));
        let stats = Tensor::cat(&[count, mean, var], 0);
        let all = match group.all_gather(&stats) {
            Ok(all) => all,
            Err(e) => {
                *self.settings.0.failure.lock().expect("BatchNorm settings") = Some(format!("{e:#}"));
                return None;
            }
        };
        let c = flat.size()[1];
        let counts = all.narrow(1, 0, 1);
        let total = counts.sum(Kind::Float);
        let means = all.narrow(1, 1, c);
        let vars = all.narrow(1, 1 + c, c);
        let g_mean = (&means * &counts).sum_dim_intlist([0i64].as_slice(), false, Kind::Float) / &total;
        let spread = (&means - &g_mean).square();
        let g_var = ((vars + spread) * &counts).sum_dim_intlist([0i64].as_slice(), false, Kind::Float) / &total;
        tch::no_grad(|| {
            let n = total.double_value(&[]);
            let m = self.settings.get();
            let unbiased = &g_var * (n / (n - 1.0).max(1.0));
            let _ = self.running_mean.shallow_clone().lerp_(&g_mean.detach(), m);
            let _ = self.running_var.shallow_clone().lerp_(&unbiased.detach(), m);
        });
        Some((flat - g_mean) / (g_var + BN_EPS).sqrt() * &self.weight + &self.bias)
    }
}
