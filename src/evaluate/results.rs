//! The tables of an evaluation as `results.json` holds them, read back typed by `report`
//! and `study`.

use super::method::MethodId;
use crate::data::categories::Category;
use crate::data::Split;
use crate::metrics::{Calibration, EveMetrics, MosMetrics};
use anyhow::{Context as _, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Serialize, Deserialize)]
pub struct EveRow {
    pub id: MethodId,
    pub method: String,
    #[serde(flatten)]
    pub metrics: EveMetrics,
    /// Where the method gives a σ per frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<Calibration>,
    /// The lateral speed's MAE (m/s), where the method solves for it and the dataset
    /// records the true motion (`motion.csv`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lateral_mae: Option<f64>,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct MosRow {
    pub id: MethodId,
    pub method: String,
    #[serde(flatten)]
    pub metrics: MosMetrics,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct Results {
    pub split: Split,
    pub eve_pairs: usize,
    pub mos_pairs: usize,
    pub eve: Vec<EveRow>,
    pub mos: Vec<MosRow>,
    /// The same tables over the frames of each difficulty category, where the dataset
    /// has categories (`frames.csv`).
    pub categories: Vec<CategoryResults>,
    /// The same tables over the turning frames, where the dataset records the true
    /// motion (`motion.csv`) and some evaluated frames turn.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turning: Option<TurningResults>,
    /// Each MOS row's errors by the origin of the points, where the dataset records
    /// origins (`origins.csv`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub origins: Option<Vec<super::origins::OriginErrors>>,
    pub notes: Vec<String>,
}

/// The tables over some of the evaluated frames.
#[derive(Debug, Serialize, Deserialize)]
pub struct Subset {
    pub eve_pairs: usize,
    pub mos_pairs: usize,
    pub eve: Vec<EveRow>,
    pub mos: Vec<MosRow>,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct CategoryResults {
    pub category: Category,
    #[serde(flatten)]
    pub tables: Subset,
}

/// The frames whose |yaw rate| is above `yaw_rate_above` (rad/s).
#[derive(Debug, Serialize, Deserialize)]
pub struct TurningResults {
    pub yaw_rate_above: f64,
    #[serde(flatten)]
    pub tables: Subset,
}

impl Results {
    /// A `results.json`, naming the file where it cannot be read or is not one this
    /// version writes.
    pub fn read(path: &Path) -> Result<Results> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| {
            format!(
                "{}: not the results of this version's `evaluate` (damaged, or older: evaluate again)",
                path.display()
            )
        })
    }

    /// The learned model's row of the EVE and of the MOS table, where there is one.
    pub fn learned(&self) -> (Option<&EveRow>, Option<&MosRow>) {
        (self.eve.iter().find(|r| r.id.is_learned()), self.mos.iter().find(|r| r.id.is_learned()))
    }
}
