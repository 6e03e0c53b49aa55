//! Adam with L2 weight decay added to the gradient (torch.optim.Adam semantics, not
//! AdamW), with its state saved and restored so that training resumes exactly. tch's
//! optimizers cannot save their state, hence this one.

use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::path::Path;
use tch::nn::VarStore;
use tch::Tensor;

pub struct Adam {
    params: Vec<(String, Tensor)>,
    exp_avg: Vec<Tensor>,
    exp_avg_sq: Vec<Tensor>,
    step: i64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl Adam {
    pub fn new(vs: &VarStore, weight_decay: f64) -> Self {
        // Buffers (running statistics, counters) never require grad.
        let mut params: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let zeros = |p: &[(String, Tensor)]| p.iter().map(|(_, t)| t.zeros_like()).collect();
        Adam {
            exp_avg: zeros(&params),
            exp_avg_sq: zeros(&params),
            params,
            step: 0,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay,
        }
    }

    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.detach_().zero_();
            }
        }
    }

    /// One update at learning rate `lr`, as torch.optim.Adam computes it.
    pub fn step(&mut self, lr: f64) {
        self.step += 1;
        let bias1 = 1.0 - self.beta1.powi(self.step as i32);
        let bias2 = 1.0 - self.beta2.powi(self.step as i32);
        tch::no_grad(|| {
            for (i, (_, p)) in self.params.iter_mut().enumerate() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let g = if self.weight_decay != 0.0 { g + &*p * self.weight_decay } else { g };
                let m = &mut self.exp_avg[i];
                let _ = m.lerp_(&g, 1.0 - self.beta1);
                let v = &mut self.exp_avg_sq[i];
                let _ = v.g_mul_scalar_(self.beta2).g_add_(&(&g * &g * (1.0 - self.beta2)));
                let denom = v.sqrt() / bias2.sqrt() + self.eps;
                let _ = p.g_sub_(&(&*m / denom * (lr / bias1)));
            }
        });
    }

    pub fn steps(&self) -> i64 {
        self.step
    }

    /// Sets the step count (to rank 0's, with `moments`).
    pub fn set_steps(&mut self, step: i64) {
        self.step = step;
    }

    /// The first and second moments, every parameter's, in name order: the state a replica
    /// takes from rank 0.
    pub fn moments(&self) -> Vec<Tensor> {
        self.exp_avg.iter().chain(&self.exp_avg_sq).map(|t| t.shallow_clone()).collect()
    }

    /// Writes the moments (`exp_avg.<name>`, `exp_avg_sq.<name>`) and the step count.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (i, (name, _)) in self.params.iter().enumerate() {
            named.push((format!("exp_avg.{name}"), self.exp_avg[i].to_device(tch::Device::Cpu)));
            named.push((format!("exp_avg_sq.{name}"), self.exp_avg_sq[i].to_device(tch::Device::Cpu)));
        }
        named.push(("step".into(), Tensor::from_slice(&[self.step])));
        crate::fsutil::replace_atomic(path, |tmp| {
            Tensor::write_safetensors(&named, tmp).with_context(|| format!("cannot write {}", tmp.display()))
        })
    }

    pub fn load(&mut self, path: &Path) -> Result<()> {
        let found: BTreeMap<String, Tensor> = Tensor::read_safetensors(path)
            .with_context(|| format!("cannot read optimizer state {}", path.display()))?
            .into_iter()
            .collect();
        let get = |k: &str, like: &Tensor| -> Result<Tensor> {
            let t = found
                .get(k)
                .with_context(|| format!("{}: no `{k}`: the state is from another model", path.display()))?;
            if t.size() != like.size() {
                bail!("{}: `{k}` has shape {:?}, the model needs {:?}", path.display(), t.size(), like.size());
            }
            Ok(t.to_device(like.device()))
        };
        for (i, (name, p)) in self.params.iter().enumerate() {
            self.exp_avg[i] = get(&format!("exp_avg.{name}"), p)?;
            self.exp_avg_sq[i] = get(&format!("exp_avg_sq.{name}"), p)?;
        }
        self.step = found.get("step").with_context(|| format!("{}: no `step`", path.display()))?.int64_value(&[0]);
        Ok(())
    }
}

/// The reference's per-epoch schedule: `max(start · decay^(epoch // step), floor)`, used for
/// both the learning rate and the BatchNorm momentum.
pub fn step_decay(start: f64, decay: f64, step: i64, floor: f64, epoch: i64) -> f64 {
    (start * decay.powi((epoch / step) as i32)).max(floor)
}
