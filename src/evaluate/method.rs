//! What a row of the tables is: a method, named by its `MethodId`, that gives every
//! evaluated frame an estimate (EVE) or a label per point (MOS). The tables of any subset
//! of frames (all, a category, the turning frames) are computed from these rows.

use super::context::{Context, Learned, MosData};
use super::samples::RawSample;
use crate::egomotion::EgoFit;
use crate::predict::{ClassRow, SpeedRow};
use anyhow::Result;
use serde::{Deserialize, Serialize};

/// Which method a row of `results.json` is: the display name may carry a chosen parameter
/// (the consensus window's k, the threshold), the id does not, so readers (`report`,
/// `study`) find a method by it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MethodId {
    /// The paper's EVE network.
    Learned,
    /// The EVE network with the Doppler-fit head.
    LearnedDopplerFit,
    RansacPaper,
    RansacFull,
    Consensus,
    Selection,
    Icp,
    /// The Doppler-fit head's estimate refitted on the full frame.
    Refit,
    /// The MOS network.
    LearnedMos,
    /// The MOS network on every point of the frame.
    LearnedMosFullFrame,
    ThresholdRansacPaper,
    ThresholdRansacFull,
    ThresholdRansacFullPlanar,
    IcpResidual,
    /// The threshold with the velocity pass's speed (the network's or the selection's).
    ThresholdPass,
    ThresholdPassPropagated,
    /// The threshold with the velocity pass's speed, unsupported points static.
    ThresholdPassSupported,
    ThresholdPassPlanar,
    /// The threshold with the sensor's true velocity.
    ThresholdTrueVelocity,
    /// No point moving: what the per-frame IoU gives for labelling nothing.
    AllStatic,
}

impl MethodId {
    /// The id as `results.json` writes it.
    pub fn key(self) -> String {
        serde_json::to_value(self).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default()
    }

    /// The learned model's row, which a study aggregates.
    pub fn is_learned(self) -> bool {
        matches!(self, MethodId::Learned | MethodId::LearnedDopplerFit | MethodId::LearnedMos)
    }
}

/// One frame's estimate.
#[derive(Debug, Clone, Copy)]
pub struct EveEstimate {
    pub frame: u32,
    pub speed: f32,
    pub truth: f32,
    /// NaN where the method gives no σ.
    pub sigma: f32,
    /// The lateral speed (m/s, to the right); NaN where the method solves for none.
    pub lateral: f32,
}

impl EveEstimate {
    pub fn of(r: &SpeedRow) -> EveEstimate {
        EveEstimate { frame: r.frames.0, speed: r.speed, truth: r.truth, sigma: r.sigma, lateral: r.lateral }
    }

    /// A fit of sample `x`: speed 0 and σ infinite where there was no fit.
    pub fn of_fit(x: &RawSample, fit: Option<EgoFit>) -> EveEstimate {
        let (speed, sigma, lateral) =
            fit.map_or((0.0, f32::INFINITY, 0.0), |f| (f.forward_speed() as f32, f.sigma as f32, f.velocity[0] as f32));
        EveEstimate { frame: x.frame, speed, truth: x.speed, sigma, lateral }
    }

    /// A fit of sample `x` that starts from a learned estimate: that estimate where there
    /// was no fit.
    pub fn of_fit_or(x: &RawSample, fit: Option<EgoFit>, learned: Learned) -> EveEstimate {
        match fit {
            Some(f) => EveEstimate::of_fit(x, Some(f)),
            None => EveEstimate {
                frame: x.frame,
                speed: learned.speed,
                truth: x.speed,
                sigma: learned.sigma,
                lateral: learned.lateral,
            },
        }
    }
}

/// A method's estimate of every evaluated frame.
pub struct EveRows {
    pub id: MethodId,
    pub name: String,
    pub rows: Vec<EveEstimate>,
    /// σ₂ / σ, the σ for 2σ and 3σ (`Calibration::compute_with_tail`): 1 for a Gaussian σ.
    pub tail: f32,
}

/// A method's labels of every evaluated frame's points.
pub struct MosRows {
    pub id: MethodId,
    pub name: String,
    pub rows: Vec<ClassRow>,
    pub scored: Scored,
}

/// Which points of a frame a MOS row labels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scored {
    /// The `num_point` points sampled from it, as the paper scores (`RawSample::cur`).
    Sampled,
    /// Every point, in the frame's order.
    Frame,
}

/// A row of the EVE table. `run` adds what the table's notes say about the method (a
/// parameter it chose, its protocol) to `notes`, and gives `None` where the method does
/// not apply to the run (the full-frame refit of the paper's head).
pub trait EveMethod {
    fn run(&self, cx: &Context, notes: &mut Vec<String>) -> Result<Option<EveRows>>;
}

/// A row of the MOS table, over the split's MOS samples (`Context::mos`).
pub trait MosMethod {
    fn run(&self, cx: &Context, m: &MosData, notes: &mut Vec<String>) -> Result<Option<MosRows>>;
}
