//! What an EVE head says of a batch of frames, read by name: either head's raw output
//! (the paper's `B×1`, the Doppler-fit head's `B×(6 + N)`, whose columns `fit_head` lays out),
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
    /// The static weight `B×N` of each point of the frame MOS takes with this estimate
    /// (`model.mos_static_weight`), where the head gives one: the head's own weights of
    /// the points it weighed, or those carried over to other points of the frame
    /// (`egomotion::static_weights_at`).
    pub static_weight: Option<Tensor>,
}

impl EveOutput {
    /// Either head's raw output.
    pub fn of(out: &Tensor) -> EveOutput {
        EveOutput {
            forward: fit_head::speed(out),
            lateral: fit_head::lateral(out),
            sigma: fit_head::sigma(out),
            lateral_sigma: fit_head::lateral_sigma(out),
            static_weight: fit_head::static_weights(out),
        }
    }

    /// One frame's estimate for each of `b` samples of it.
    pub fn repeated(e: EgoEstimate, b: i64, device: Device) -> EveOutput {
        let column = |v: f32| Tensor::full([b, 1], v as f64, (Kind::Float, device));
        EveOutput {
            forward: column(e.speed),
            lateral: e.lateral.map(column),
            sigma: e.sigma.map(column),
            lateral_sigma: e.lateral_sigma.map(column),
            static_weight: None,
        }
    }

    /// One frame's estimate as a `1×1` output.
    pub fn of_estimate(e: EgoEstimate) -> EveOutput {
        let column = |v: f32| Tensor::from_slice(&[v]).view([1, 1]);
        EveOutput {
            forward: column(e.speed),
            lateral: e.lateral.map(column),
            sigma: e.sigma.map(column),
            lateral_sigma: e.lateral_sigma.map(column),
            static_weight: None,
        }
    }

    /// Row `i` alone, `1×1` columns.
    pub fn rows(&self, i: i64) -> EveOutput {
        let row = |t: &Tensor| t.narrow(0, i, 1);
        EveOutput {
            forward: row(&self.forward),
            lateral: self.lateral.as_ref().map(row),
            sigma: self.sigma.as_ref().map(row),
            lateral_sigma: self.lateral_sigma.as_ref().map(row),
            static_weight: self.static_weight.as_ref().map(row),
        }
    }

    /// The rows of several outputs one after the other.
    pub fn cat(parts: &[EveOutput]) -> EveOutput {
        let all = |f: &dyn Fn(&EveOutput) -> Option<Tensor>| -> Option<Tensor> {
            parts.iter().map(f).collect::<Option<Vec<Tensor>>>().map(|v| Tensor::cat(&v, 0))
        };
        EveOutput {
            forward: all(&|o| Some(o.forward.shallow_clone())).expect("a forward speed in every part"),
            lateral: all(&|o| o.lateral.as_ref().map(Tensor::shallow_clone)),
            sigma: all(&|o| o.sigma.as_ref().map(Tensor::shallow_clone)),
            lateral_sigma: all(&|o| o.lateral_sigma.as_ref().map(Tensor::shallow_clone)),
            static_weight: all(&|o| o.static_weight.as_ref().map(Tensor::shallow_clone)),
        }
    }

    /// The output in the Doppler-fit head's layout `B×6`, then the static weights where
    /// it has them, as the exported modules pass it on: the forward speed in place of the
    /// prior and the first pass, NaN for what it does not give.
    pub fn packed(&self) -> Tensor {
        let nan = || self.forward.full_like(f64::NAN);
        let or_nan = |t: &Option<Tensor>| t.as_ref().map_or_else(nan, Tensor::shallow_clone);
        let mut columns: Vec<Tensor> = (0..6).map(|_| nan()).collect();
        columns[fit_head::FORWARD as usize] = self.forward.shallow_clone();
        columns[fit_head::LATERAL as usize] = or_nan(&self.lateral);
        columns[fit_head::SIGMA as usize] = or_nan(&self.sigma);
        columns[fit_head::PRIOR as usize] = self.forward.shallow_clone();
        columns[fit_head::FIRST_PASS as usize] = self.forward.shallow_clone();
        columns[fit_head::LATERAL_SIGMA as usize] = or_nan(&self.lateral_sigma);
        columns.extend(self.static_weight.as_ref().map(Tensor::shallow_clone));
        Tensor::cat(&columns, -1)
    }

    /// The (lateral, forward) σ `B×2` that `egomotion::evidence` takes, where the head
    /// gives both.
    pub fn velocity_sigma(&self) -> Option<Tensor> {
        Some(Tensor::cat(&[self.lateral_sigma.as_ref()?.shallow_clone(), self.sigma.as_ref()?.shallow_clone()], -1))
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
        let sigma = self.sigma.zip(self.lateral_sigma).map(|(s, l)| [l, s]);
        crate::egomotion::Velocity { forward: self.speed, lateral: self.lateral.unwrap_or(0.0), sigma }
    }
}
