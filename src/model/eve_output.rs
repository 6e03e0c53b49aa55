//! What an EVE head says of a batch of frames, read by name: either head's raw output
//! (the paper's `B×1`, the Doppler-fit head's `B×5`, whose columns `fit_head` lays out),
//! or one frame's estimate repeated over a batch. Everything after the head takes this,
//! so that no caller reads a column that one of the heads does not have.

use super::fit_head;
use tch::{Device, Kind, Tensor};

#[derive(Debug)]
pub struct EveOutput {
    /// Forward speed `B×1` (m/s).
    pub forward: Tensor,
    /// Lateral speed `B×1` (m/s, to the right), where the head solves for one.
    pub lateral: Option<Tensor>,
    /// The forward speed's σ `B×1` (m/s), where the head gives one.
    pub sigma: Option<Tensor>,
    /// The lateral speed's σ `B×1` (m/s), where the head gives one.
    pub lateral_sigma: Option<Tensor>,
}

impl EveOutput {
    /// Either head's raw output.
    pub fn of(out: &Tensor) -> EveOutput {
        EveOutput {
            forward: fit_head::speed(out),
            lateral: fit_head::lateral(out),
            sigma: fit_head::sigma(out),
            lateral_sigma: fit_head::lateral_sigma(out),
        }
    }

    /// One frame's forward (and lateral) speed for each of `b` samples of it.
    pub fn repeated(forward: f32, lateral: Option<f32>, b: i64, device: Device) -> EveOutput {
        let column = |v: f32| Tensor::full([b, 1], v as f64, (Kind::Float, device));
        EveOutput { forward: column(forward), lateral: lateral.map(column), sigma: None, lateral_sigma: None }
    }

    /// The planar (lateral, forward) velocity `B×2` that `compensate_planar` takes, lateral
    /// 0 where the head has none.
    pub fn velocity(&self) -> Tensor {
        let lateral = self.lateral.as_ref().map_or_else(|| self.forward.zeros_like(), Tensor::shallow_clone);
        Tensor::cat(&[lateral, self.forward.shallow_clone()], -1)
    }

    /// Row `i` as one frame's estimate.
    pub fn row(&self, i: i64) -> EgoEstimate {
        let at = |t: &Tensor| t.double_value(&[i, 0]) as f32;
        EgoEstimate {
            speed: at(&self.forward),
            sigma: self.sigma.as_ref().map(at),
            lateral: self.lateral.as_ref().map(at),
            lateral_sigma: self.lateral_sigma.as_ref().map(at),
        }
    }
}

/// One frame's ego estimate: the forward speed (m/s) and, where the head gives them, its
/// σ and the lateral speed with its σ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoEstimate {
    pub speed: f32,
    pub sigma: Option<f32>,
    /// The lateral speed (m/s, to the right), where the EVE head solves for one (the
    /// Doppler-fit head).
    pub lateral: Option<f32>,
    pub lateral_sigma: Option<f32>,
}

impl EgoEstimate {
    /// The planar velocity, lateral 0 where there is none.
    pub fn velocity(&self) -> crate::egomotion::Velocity {
        crate::egomotion::Velocity { forward: self.speed, lateral: self.lateral.unwrap_or(0.0) }
    }
}
