//! `radarmoseve forward`: one eval-mode pass of a network on tensors from a safetensors
//! file, for checking a model against another implementation.

use crate::config::Config;
use crate::fsutil;
use crate::model::{Model, Trace};
use crate::neighbours::FpsStart;
use crate::task::Task;
use crate::weights;
use anyhow::{bail, Context, Result};
use std::path::Path;
use tch::Tensor;

/// Runs `task` with `weights_path` on `x1`, `x2` (`B×N×4`) of `inputs`, with FPS from the
/// first point, and writes `output` into `output_path` (replaced only with `force`).
pub fn forward_file(
    task: Task,
    weights_path: &Path,
    inputs: &Path,
    output_path: &Path,
    force: bool,
    cfg: &Config,
) -> Result<Vec<i64>> {
    if output_path.exists() && !force {
        bail!("{} exists; pass --force to replace it", output_path.display());
    }
    let device = crate::device::init_runtime(&cfg.runtime(), 0)?;
    let mut model = Model::new(task, &cfg.net(), device);
    model.shared.nb.fps_start = FpsStart::First;
    weights::load(&model.vs, weights_path)?;
    let read = Tensor::read_safetensors(inputs).with_context(|| format!("cannot read {}", inputs.display()))?;
    let get = |name: &str| -> Result<Tensor> {
        let t = read
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, t)| t.to_device(device))
            .with_context(|| format!("{}: no tensor `{name}` (expected x1 and x2, B×N×4)", inputs.display()))?;
        let size = t.size();
        if size.len() != 3 || size[2] != 4 {
            bail!("{}: `{name}` has shape {size:?}, expected B×N×4", inputs.display());
        }
        if t.kind() != tch::Kind::Float {
            bail!("{}: `{name}` is {:?}; the networks take float32", inputs.display(), t.kind());
        }
        if size[1] != cfg.num_point {
            let div = 4i64.pow(cfg.model.nblocks as u32);
            let hint = if size[1] > 0 && size[1] % div == 0 {
                format!("pass num_point={}", size[1])
            } else {
                format!("N must be a positive multiple of 4^nblocks = {div}")
            };
            bail!("{}: `{name}` has N = {}, but num_point = {}; {hint}", inputs.display(), size[1], cfg.num_point);
        }
        if !bool::try_from(t.isfinite().all()).unwrap_or(false) {
            bail!("{}: `{name}` holds NaN or Inf", inputs.display());
        }
        Ok(t)
    };
    let (x1, x2) = (get("x1")?, get("x2")?);
    if x1.size()[0] != x2.size()[0] {
        bail!("{}: x1 has batch size {} but x2 {}; they must match", inputs.display(), x1.size()[0], x2.size()[0]);
    }
    if let Some((name, _)) = model
        .vs
        .variables()
        .into_iter()
        .find(|(_, v)| v.is_floating_point() && !bool::try_from(v.isfinite().all()).unwrap_or(false))
    {
        bail!("{}: weight `{name}` holds NaN or Inf", weights_path.display());
    }
    let out = tch::no_grad(|| model.forward(&x1, &x2, false, &mut Trace::off()));
    let out = out.to_device(tch::Device::Cpu).contiguous();
    fsutil::replace_atomic(output_path, |tmp| {
        Tensor::write_safetensors(&[("output", &out)], tmp).with_context(|| format!("cannot write {}", tmp.display()))
    })?;
    Ok(out.size())
}
