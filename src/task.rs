//! The two tasks of the paper, each a network and a training stage: ego-velocity
//! estimation and moving object segmentation.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Task {
    /// Ego-velocity estimation.
    Eve,
    /// Moving object segmentation.
    Mos,
}

impl std::fmt::Display for Task {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Task::Eve => "eve",
            Task::Mos => "mos",
        })
    }
}
