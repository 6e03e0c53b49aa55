//! How a command takes a config on its command line.

use super::Config;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// `--config FILE` plus Hydra-style `key.sub=value` overrides.
#[derive(Args, Debug)]
pub struct ConfigArgs {
    /// YAML experiment file; the built-in defaults when absent.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Overrides such as `model.transformer_dim=128 batch_size=8`.
    pub overrides: Vec<String>,
}

impl ConfigArgs {
    pub fn load(&self) -> Result<Config> {
        Config::load(self.config.as_deref(), &self.overrides)
    }
}
