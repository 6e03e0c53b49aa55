//! The run's best EVE and MOS models loaded together, as deployment uses them.

use super::selection;
use crate::config::{Config, EgoMotion, EveEstimate, MosVelocity};
use crate::egomotion::select::Ready;
use crate::egomotion::{compensate, compensate_planar, static_weight_input, Doppler, Evidence};
use crate::model::{EveOutput, Model, Trace};
use crate::neighbours::{FpsStart, NeighbourBackend};
use crate::run::RunDir;
use crate::task::Task;
use crate::weights;
use anyhow::{bail, Context, Result};
use tch::{Device, Tensor};

/// The deployable model: EVE on (t, t−a) and (t−a, t−2a), compensation of both frames
/// with their own speed, then MOS. Inputs are raw frames (radial velocity as measured).
pub struct Deployable {
    pub eve: Model,
    pub mos: Model,
    /// Whether MOS takes compensated frames (the paper) or raw ones (an ablation).
    compensated: bool,
    /// Whether the compensation uses the lateral speed as well (`model.ego_motion`).
    planar: bool,
    /// The ego-motion's evidence, where MOS takes it (`model.mos_evidence`).
    evidence: Option<Evidence>,
    /// Whether MOS takes the Doppler-fit head's static weights (`model.mos_static_weight`).
    static_weight: bool,
    /// The learned selection that replaces EVE's estimate (`model.eve_estimate`).
    selector: Option<Ready>,
    /// How a raw frame's v is moved into the XY plane (`data.doppler`).
    doppler: Doppler,
}

impl Deployable {
    /// Loads the run's best models with FPS from the first point, so that results repeat.
    /// Export uses the `torch` backend on the CPU; inference any backend and device.
    pub fn from_run(cfg: &Config, run: &RunDir, backend: NeighbourBackend, device: Device) -> Result<Deployable> {
        let load = |task: Task| -> Result<Model> {
            let mut m = Model::new(task, &cfg.net(), device);
            m.shared.nb.backend = backend;
            m.shared.nb.fps_start = FpsStart::First;
            let best = run.best(task);
            if !best.exists() {
                bail!("{}: no {task} model in this run", best.display());
            }
            weights::load(&m.vs, &best)?;
            // Weights become constants of the traced graph, which must not require grad.
            m.vs.freeze();
            Ok(m)
        };
        let selector = match cfg.model.eve_estimate {
            EveEstimate::Network => None,
            EveEstimate::Selection => Some(
                run.selector()?
                    .with_context(|| {
                        format!(
                            "{}: model.eve_estimate = selection, and the velocity pass fitted none; run `radarmoseve compensate --force`",
                            run.velocity_pred().display()
                        )
                    })?
                    .on(device),
            ),
        };
        let d = Deployable::new(load(Task::Eve)?, load(Task::Mos)?, cfg);
        Ok(match selector {
            Some(s) => d.with_selector(s),
            None => d,
        })
    }

    /// The pair from models in memory (MOS on the velocity input it was built for,
    /// compensated with the ego motion it was trained on).
    pub fn new(eve: Model, mos: Model, cfg: &Config) -> Deployable {
        let m = &cfg.model;
        Deployable {
            eve,
            mos,
            compensated: m.mos_velocity != MosVelocity::Raw,
            planar: m.ego_motion == EgoMotion::Planar,
            evidence: cfg.mos_evidence(),
            static_weight: m.mos_static_weight,
            selector: None,
            doppler: cfg.data.doppler,
        }
    }

    /// The ego estimate of each frame of a batch from the network's: the learned
    /// selection's over the frame's own points (`full` `B×M×4`, v in the XY plane) where
    /// the run has one, else the network's as it is.
    pub fn estimate(&self, full: &Tensor, network: EveOutput) -> EveOutput {
        match &self.selector {
            None => network,
            Some(s) => {
                let b = network.forward.size()[0];
                EveOutput::cat(
                    &(0..b).map(|i| selection::estimate(s, &full.get(i), &network.rows(i))).collect::<Vec<_>>(),
                )
            }
        }
    }

    /// The pair with a learned selection in place of EVE's estimate.
    pub fn with_selector(self, selector: Ready) -> Deployable {
        Deployable { selector: Some(selector), ..self }
    }

    /// Whether MOS takes the Doppler-fit head's static weights (`model.mos_static_weight`).
    pub fn takes_static_weights(&self) -> bool {
        self.static_weight
    }

    /// σ₂ / σ of the estimate's σ: the σ for 2σ and 3σ is this times the σ given (the
    /// selection's `Scorer::tail`; 1 for the network's).
    pub fn sigma_tail(&self) -> f64 {
        self.selector.as_ref().map_or(1.0, Ready::tail)
    }

    /// Raw points `…×4` with v in the XY plane, as the networks take them (`data.doppler`).
    pub fn to_xy_plane(&self, raw: &Tensor) -> Tensor {
        self.doppler.to_xy_plane(raw)
    }

    /// A frame's raw points as the selection and the support take them: `M×4`, v in the
    /// XY plane.
    pub fn frame_points(&self, raw: &[[f32; 4]]) -> Tensor {
        selection::frame_points(raw, self.doppler)
    }

    /// Whether the estimate is the learned selection's.
    pub fn selects(&self) -> bool {
        self.selector.is_some()
    }

    /// The EVE output for the current frame from the network inputs (v in the XY plane):
    /// the ego speed `B×1`, or the Doppler-fit head's `B×(6 + N)` (`fit_head`'s columns).
    pub fn eve(&self, x1: &Tensor, x2: &Tensor) -> Tensor {
        self.eve.forward(x1, x2, false, &mut Trace::off())
    }

    /// Logits (`B×N×2`) from compensated frames.
    pub fn mos(&self, c1: &Tensor, c2: &Tensor) -> Tensor {
        self.mos.forward(c1, c2, false, &mut Trace::off())
    }

    /// (P_t, P_{t−a}, P_{t−2a}) raw → (ego speed of t `B×1`, logits of t `B×N×2`); the
    /// selection, where the run has one, chooses among the sets of these points, and they
    /// are the whole frames the support comes from.
    pub fn forward(&self, p0: &Tensor, p1: &Tensor, p2: &Tensor) -> (Tensor, Tensor) {
        let (x0, x1, x2) = (self.to_xy_plane(p0), self.to_xy_plane(p1), self.to_xy_plane(p2));
        let s0 = self.estimate(&x0, EveOutput::of(&self.eve(&x0, &x1)));
        let s1 = self.estimate(&x1, EveOutput::of(&self.eve(&x1, &x2)));
        let logits = self.mos(&self.mos_input(&x0, &s0, &x0), &self.mos_input(&x1, &s1, &x1));
        (s0.forward, logits)
    }

    /// Points (v in the XY plane) as MOS takes them: compensated with their frame's forward
    /// speed or, for planar ego-motion, with its forward and lateral speed; unless the model
    /// was trained on the raw velocity. With the ego inputs after v' (`with_ego_inputs`),
    /// whose support comes from every point of the `frame` (`B×M×4`, v in the XY plane).
    pub fn mos_input(&self, x: &Tensor, eve: &EveOutput, frame: &Tensor) -> Tensor {
        // Only the support reads the frame.
        let frame = if self.evidence.is_some_and(|e| e.support.is_some()) {
            self.compensated(frame, eve)
        } else {
            frame.shallow_clone()
        };
        self.with_ego_inputs(&self.compensated(x, eve), eve, &frame)
    }

    fn compensated(&self, x: &Tensor, eve: &EveOutput) -> Tensor {
        match (self.compensated, self.planar) {
            (false, _) => x.shallow_clone(),
            (true, false) => compensate(x, &eve.forward),
            (true, true) => compensate_planar(x, &eve.velocity()),
        }
    }

    /// The residual MOS head's threshold logit of every point of a frame (`B×M×4`, v in
    /// the XY plane) with its estimate, `B×M`: the part of a point's moving logit that is
    /// its own, so that a point the sample left out takes the network's correction from
    /// its nearest sampled point and its threshold from itself (`StreamOutput::frame_moving`).
    /// None for the paper's head.
    pub fn threshold_logits(&self, frame: &Tensor, eve: &EveOutput) -> Option<Tensor> {
        let evidence = self.evidence.filter(|e| e.margin.is_some())?;
        let compensated = self.compensated(frame, eve);
        let margin = evidence.margin_of(&compensated, &eve.velocity_sigma()?, &compensated)?;
        Some(self.mos.threshold_logit(&margin.unsqueeze(-1))?.squeeze_dim(-1))
    }

    /// Compensated points `B×N×4` with what MOS takes from the ego motion after v': the
    /// evidence (`model.mos_evidence`; its support from the compensated `frame` `B×M×4`),
    /// then the static weight (`model.mos_static_weight`), whose `B×N` weights `eve` gives
    /// for these very points; as they are, where it takes neither.
    pub fn with_ego_inputs(&self, compensated: &Tensor, eve: &EveOutput, frame: &Tensor) -> Tensor {
        let mut columns = vec![compensated.shallow_clone()];
        if let Some(evidence) = &self.evidence {
            // Config validation makes the evidence need the Doppler-fit head, which gives both σs.
            let sigma = eve.velocity_sigma().expect("the Doppler-fit head's σs");
            columns.push(evidence.of(compensated, &sigma, frame));
        }
        if self.static_weight {
            // Config validation makes the weights need the Doppler-fit head, which gives them.
            let weights = eve.static_weight.as_ref().expect("the Doppler-fit head's static weights");
            columns.push(static_weight_input(&weights.to_kind(compensated.kind())));
        }
        match columns.len() {
            1 => compensated.shallow_clone(),
            _ => Tensor::cat(&columns, -1),
        }
    }
}
