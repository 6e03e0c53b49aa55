//! `radarmoseve import`: a reference `.pth` checkpoint as this project's safetensors.

use crate::config::Config;
use crate::model::Model;
use crate::task::Task;
use crate::weights;
use anyhow::Result;
use std::path::Path;

/// Converts `from` into `to` for the `task` model that `cfg` shapes, saying what it wrote.
pub fn command(task: Task, from: &Path, to: &Path, cfg: &Config) -> Result<()> {
    let model = Model::new(task, &cfg.net(), tch::Device::Cpu);
    let imported = weights::import_pth(from, to, &model.vs)?;
    let epoch = imported.epoch.map_or("no epoch recorded".to_string(), |e| format!("epoch {e}"));
    println!("wrote {} ({} tensors, {epoch})", to.display(), model.vs.variables().len());
    Ok(())
}
