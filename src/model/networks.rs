//! The encoder shared by both tasks, the EVE regressor and the MOS U-Net.

use super::attention::{Neighbourhood, PointAttention};
use super::fit_head::{DopplerFitHead, Irls};
use super::layers::{BnSettings, Mlp, Mode};
use super::trace::Trace;
use super::transition::{TransitionDown, TransitionUp};
use crate::config::{EveHead, ModelConfig, MosHead, MosVelocity, NetConfig, ObjectAttention, ScenarioAttention};
use crate::egomotion::{Evidence, EVIDENCE_BASE_CHANNELS};
use crate::neighbours::NeighbourSearch;
use tch::nn::Path;
use tch::{Kind, Tensor};

/// Settings every layer of one network shares.
#[derive(Debug, Clone)]
pub struct Shared {
    pub nb: NeighbourSearch,
    pub bn: BnSettings,
}

/// Channels of encoder level `i` (0 = full resolution).
pub fn level_channels(i: i64) -> i64 {
    32 << i
}

/// One resolution level of a frame: positions and features.
#[derive(Debug)]
pub struct Level {
    pub xyz: Tensor,
    pub feats: Tensor,
}

/// Point-transformer encoder applied to both frames with the same weights, then
/// cross-attention between their coarsest levels.
#[derive(Debug)]
pub struct Encoder {
    fc1: Mlp,
    transformer1: PointAttention,
    transition_downs: Vec<TransitionDown>,
    transformers: Vec<PointAttention>,
    /// Absent when the ablation switches cross-attention off.
    cross_attention: Option<PointAttention>,
    /// What of a point the first layer sees.
    features: Features,
}

/// Where the residual head's margin is in MOS's input: after x, y, z, v' and the
/// evidence's first channels (`egomotion::Evidence`).
const MARGIN_CHANNEL: i64 = 4 + EVIDENCE_BASE_CHANNELS;

/// The channels MOS takes after v' from the ego motion: the evidence
/// (`model.mos_evidence`, with the margin for `model.mos_head: residual` and the support
/// for `model.mos_support`), then the static weight (`model.mos_static_weight`).
fn ego_input_channels(m: &ModelConfig) -> i64 {
    let evidence = Evidence::channels_with(m.mos_head == MosHead::Residual, m.mos_support);
    evidence * m.mos_evidence as i64 + m.mos_static_weight as i64
}

/// The residual head's scale of the margin at step 0: a point 1σ past the threshold is
/// moving with probability 0.73.
const INITIAL_MARGIN_SCALE: f64 = 1.0;

/// What of a point (x, y, z, v) the encoder's first layer sees; x, y, z always place the
/// neighbourhoods.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Features {
    /// x, y, z and v: the paper.
    PositionVelocity,
    /// x, y, z: the Table 4 ablation without velocity.
    Position,
    /// v alone: MOS's sanity model, which can do what a threshold on v does and no more.
    Velocity,
    /// x, y, z, v and that many channels from the ego motion after it
    /// (`ego_input_channels`).
    PositionVelocityEgo(i64),
}

impl Features {
    fn of(&self, x: &Tensor) -> Tensor {
        match self {
            Features::PositionVelocity | Features::PositionVelocityEgo(_) => x.shallow_clone(),
            Features::Position => x.narrow(-1, 0, 3),
            Features::Velocity => x.narrow(-1, 3, 1),
        }
    }

    fn channels(&self, input_dim: i64) -> i64 {
        match self {
            Features::PositionVelocity => input_dim,
            Features::Position => 3,
            Features::Velocity => 1,
            Features::PositionVelocityEgo(extra) => input_dim + extra,
        }
    }
}

/// The object-attention neighbourhood (ball query, or kNN in the ablation).
fn object_hood(m: &ModelConfig) -> Neighbourhood {
    match m.object_attention {
        ObjectAttention::Ball => Neighbourhood::Ball(m.ball_radius),
        ObjectAttention::Knn => Neighbourhood::Knn,
    }
}

/// The scenario-attention neighbourhood (dilated kNN, or kNN in the ablation).
fn scenario_hood(m: &ModelConfig) -> Neighbourhood {
    match m.scenario_attention {
        ScenarioAttention::Dilated => Neighbourhood::Dilated,
        ScenarioAttention::Knn => Neighbourhood::Knn,
    }
}

impl Encoder {
    fn new(p: &Path, cfg: &NetConfig, deep_cross_position: bool, features: Features, bn: &BnSettings) -> Self {
        let m = &cfg.model;
        let (d, k) = (m.transformer_dim, m.nneighbor);
        let ball = object_hood(m);
        let mut transition_downs = Vec::new();
        let mut transformers = Vec::new();
        for i in 0..m.nblocks {
            let c = level_channels(i + 1);
            let td =
                TransitionDown::new(&(p / "transition_downs" / i), cfg.level_points(i + 1), k, &[c / 2 + 3, c, c], bn);
            transition_downs.push(td);
            let hood = if i == 0 { ball } else { scenario_hood(m) };
            transformers.push(PointAttention::self_attention(&(p / "transformers" / i), c, d, k, hood));
        }
        let top = level_channels(m.nblocks);
        Encoder {
            fc1: Mlp::new(&(p / "fc1"), &[features.channels(m.input_dim), 32, 32], false),
            transformer1: PointAttention::self_attention(&(p / "transformer1"), 32, d, k, ball),
            transition_downs,
            transformers,
            cross_attention: m
                .cross_attention
                .then(|| PointAttention::cross_attention(&(p / "cross_attention"), top, d, k, deep_cross_position)),
            features,
        }
    }

    /// Whether the previous frame is used (cross-attention is on).
    fn uses_previous(&self) -> bool {
        self.cross_attention.is_some()
    }

    /// One frame's levels, full resolution first: what a stream computes once per frame.
    fn frame(&self, x: &Tensor, s: &Shared, mode: Mode, trace: &mut Trace) -> Vec<Level> {
        // Contiguous once here: every neighbour search on the full level reads a host copy
        // of it, which a strided view would make each time.
        let xyz = x.narrow(-1, 0, 3).contiguous();
        let (feats, attn) = self.transformer1.forward_self(&xyz, &self.fc1.forward(&self.features.of(x)), &s.nb, mode);
        trace.record_attended("transformer1", &feats, attn.as_ref());
        let mut levels = vec![Level { xyz, feats }];
        for (i, (td, tf)) in self.transition_downs.iter().zip(&self.transformers).enumerate() {
            let last = levels.last().unwrap();
            let (xyz, f) = td.forward(&last.xyz, &last.feats, &s.nb, mode);
            trace.record(&format!("transition_downs.{i}"), &[&xyz, &f]);
            let (feats, attn) = tf.forward_self(&xyz, &f, &s.nb, mode);
            trace.record_attended(&format!("transformers.{i}"), &feats, attn.as_ref());
            levels.push(Level { xyz, feats });
        }
        levels
    }

    /// The current frame's cross-attended coarsest features and all its levels (without
    /// cross-attention, its own coarsest features).
    fn forward(&self, x1: &Tensor, x2: &Tensor, s: &Shared, mode: Mode, trace: &mut Trace) -> (Tensor, Vec<Level>) {
        let current = self.frame(x1, s, mode, trace);
        let previous = self.uses_previous().then(|| self.frame(x2, s, mode, trace));
        let f = self.combine(&current, previous.as_deref(), s, mode, trace);
        (f, current)
    }

    /// Cross-attention of the current frame's coarsest level onto the previous frame's
    /// (without cross-attention, the current frame's coarsest features).
    fn combine(
        &self,
        current: &[Level],
        previous: Option<&[Level]>,
        s: &Shared,
        mode: Mode,
        trace: &mut Trace,
    ) -> Tensor {
        let c = current.last().unwrap();
        let (Some(cross), Some(previous)) = (&self.cross_attention, previous) else {
            return c.feats.shallow_clone();
        };
        let p = previous.last().unwrap();
        let (f, attn) = cross.forward_cross((&c.xyz, &c.feats), (&p.xyz, &p.feats), &s.nb, mode);
        trace.record_attended("cross_attention", &f, attn.as_ref());
        f
    }
}

/// Ego-velocity estimation: (current, previous frame) → forward ego speed `B×1` (the
/// paper's head), or (forward, lateral, σ, prior, first pass, lateral σ) and the points'
/// static weights `B×(6 + N)` (the Doppler-fit head, whose `fit_head` columns name them).
#[derive(Debug)]
pub struct EveNet {
    backbone: Encoder,
    fc_speed2: Mlp,
    fc_speed3: Mlp,
    /// The Doppler-fit head, on top of the paper's, whose speed is its prior.
    fit: Option<DopplerFitHead>,
}

impl EveNet {
    pub fn new(p: &Path, cfg: &NetConfig, bn: &BnSettings) -> Self {
        let top = level_channels(cfg.model.nblocks);
        let eve_features = if cfg.model.eve_velocity { Features::PositionVelocity } else { Features::Position };
        EveNet {
            backbone: Encoder::new(&(p / "backbone"), cfg, false, eve_features, bn),
            fc_speed2: Mlp::new(&(p / "fc_speed2"), &[top, 256], true),
            fc_speed3: Mlp::new(&(p / "fc_speed3"), &[256, 64, 1], false),
            fit: (cfg.model.eve_head == EveHead::DopplerFit).then(|| {
                let irls = Irls { steps: cfg.model.eve_irls_steps, width: cfg.model.eve_irls_width };
                DopplerFitHead::new(&(p / "fit"), top, irls)
            }),
        }
    }

    pub fn forward(&self, x1: &Tensor, x2: &Tensor, s: &Shared, mode: Mode, trace: &mut Trace) -> Tensor {
        let (f, _) = self.backbone.forward(x1, x2, s, mode, trace);
        self.head(&f, x1, mode.train)
    }

    /// Sets the Doppler-fit head's σ calibration; false for the paper's head, which has no σ.
    pub fn set_sigma_scale(&self, scale: f64) -> bool {
        self.fit.as_ref().map(|fit| fit.set_sigma_scale(scale)).is_some()
    }

    /// `frame` is the current frame as the network took it: only the Doppler-fit head,
    /// whose fit and point features read it, needs it.
    fn head(&self, f: &Tensor, frame: &Tensor, train: bool) -> Tensor {
        let pooled = f.mean_dim(1, false, Kind::Float);
        let speed = self.fc_speed3.forward(&self.fc_speed2.forward(&pooled));
        match &self.fit {
            None => speed,
            Some(fit) => fit.forward(frame, &pooled, &speed, train),
        }
    }
}

/// Moving object segmentation: (compensated current, compensated previous) → logits `B×N×2`.
#[derive(Debug)]
pub struct MosNet {
    encoder: Encoder,
    fc2: Mlp,
    transformer2: PointAttention,
    transition_ups: Vec<TransitionUp>,
    transformers: Vec<PointAttention>,
    mlp: Mlp,
    /// The residual head's learned scale of the threshold's margin (`model.mos_head:
    /// residual`): the logits are the threshold's, [0, scale · margin], plus `mlp`'s.
    margin_scale: Option<Tensor>,
}

impl MosNet {
    pub fn new(p: &Path, cfg: &NetConfig, bn: &BnSettings) -> Self {
        let m = &cfg.model;
        let (d, k, nblocks) = (m.transformer_dim, m.nneighbor, m.nblocks);
        let top = level_channels(nblocks);
        let features = match m.mos_velocity {
            MosVelocity::Compensated if ego_input_channels(m) > 0 => {
                Features::PositionVelocityEgo(ego_input_channels(m))
            }
            MosVelocity::Compensated | MosVelocity::Raw => Features::PositionVelocity,
            MosVelocity::None => Features::Position,
            MosVelocity::CompensatedOnly => Features::Velocity,
        };
        let mut transition_ups = Vec::new();
        let mut transformers = Vec::new();
        for i in 0..nblocks {
            let (coarse, fine) = (level_channels(nblocks - i), level_channels(nblocks - i - 1));
            transition_ups.push(TransitionUp::new(&(p / "transition_ups" / i), coarse, fine, fine, bn));
            // Ball attention at full resolution, dilated on every coarser level.
            let hood = if i + 1 == nblocks { object_hood(m) } else { scenario_hood(m) };
            transformers.push(PointAttention::self_attention(&(p / "transformers" / i), fine, d, k, hood));
        }
        let mlp = Mlp::new(&(p / "mlp"), &[32, 64, 64, 2], false);
        let margin_scale = (m.mos_head == MosHead::Residual).then(|| {
            // The correction starts at nothing: at step 0 the model is the threshold.
            mlp.zero_last();
            p.var("margin_scale", &[1], tch::nn::Init::Const(INITIAL_MARGIN_SCALE))
        });
        MosNet {
            encoder: Encoder::new(&(p / "encoder"), cfg, true, features, bn),
            fc2: Mlp::new(&(p / "fc2"), &[top, 512, 512, top], false),
            transformer2: PointAttention::self_attention(&(p / "transformer2"), top, d, k, scenario_hood(m)),
            transition_ups,
            transformers,
            mlp,
            margin_scale,
        }
    }

    pub fn forward(&self, x1: &Tensor, x2: &Tensor, s: &Shared, mode: Mode, trace: &mut Trace) -> Tensor {
        let (f, levels) = self.encoder.forward(x1, x2, s, mode, trace);
        let logits = self.decoder(&f, &levels, s, mode, trace);
        self.with_threshold(logits, || x1.narrow(-1, MARGIN_CHANNEL, 1))
    }

    /// The residual head's logits: the threshold's own on the points' margin `B×N×1`,
    /// plus the network's; the network's alone for the paper's head.
    fn with_threshold(&self, logits: Tensor, margin: impl FnOnce() -> Tensor) -> Tensor {
        if self.margin_scale.is_none() {
            return logits;
        }
        let moving = self.threshold_logit(&margin().to_kind(logits.kind())).expect("the residual head");
        logits + Tensor::cat(&[moving.zeros_like(), moving], -1)
    }

    /// The residual head's threshold logit of points with this margin `B×N×1` (the
    /// evidence's, `egomotion::Evidence`): its learned scale times the margin, the part of
    /// the moving logit that is each point's own; none for the paper's head.
    pub fn threshold_logit(&self, margin: &Tensor) -> Option<Tensor> {
        Some(margin * self.margin_scale.as_ref()?.to_kind(margin.kind()))
    }

    fn decoder(&self, f: &Tensor, levels: &[Level], s: &Shared, mode: Mode, trace: &mut Trace) -> Tensor {
        let top = levels.last().unwrap();
        let (mut feats, attn) = self.transformer2.forward_self(&top.xyz, &self.fc2.forward(f), &s.nb, mode);
        trace.record_attended("decoder.transformer2", &feats, attn.as_ref());
        let mut xyz = top.xyz.shallow_clone();
        for (i, (tu, tf)) in self.transition_ups.iter().zip(&self.transformers).enumerate() {
            let fine = &levels[levels.len() - 2 - i];
            let up = tu.forward((&xyz, &feats), (&fine.xyz, &fine.feats), &s.nb, mode);
            trace.record(&format!("decoder.transition_ups.{i}"), &[&up]);
            let (f, attn) = tf.forward_self(&fine.xyz, &up, &s.nb, mode);
            trace.record_attended(&format!("decoder.transformers.{i}"), &f, attn.as_ref());
            feats = f;
            xyz = fine.xyz.shallow_clone();
        }
        self.mlp.forward(&feats)
    }
}

/// The per-frame half and the two-frame half of a network, for streams: `encode` runs once
/// per frame; `decode` joins a frame's levels with the previous frame's. Together they
/// compute exactly what `forward` computes.
pub trait Staged {
    fn encode(&self, x: &Tensor, s: &Shared, mode: Mode) -> Vec<Level>;
    fn decode(&self, current: &[Level], previous: Option<&[Level]>, s: &Shared, mode: Mode) -> Tensor;
    /// Whether `decode` reads the previous frame (cross-attention is on).
    fn uses_previous(&self) -> bool;
}

/// With the Doppler-fit head, an EVE frame's levels start with the frame itself (as a
/// level whose features are its x, y, z, v), which the head's fit needs at decode time.
impl Staged for EveNet {
    fn encode(&self, x: &Tensor, s: &Shared, mode: Mode) -> Vec<Level> {
        let levels = self.backbone.frame(x, s, mode, &mut Trace::off());
        match self.fit {
            None => levels,
            Some(_) => {
                let input = Level { xyz: x.narrow(-1, 0, 3), feats: x.shallow_clone() };
                std::iter::once(input).chain(levels).collect()
            }
        }
    }

    fn decode(&self, current: &[Level], previous: Option<&[Level]>, s: &Shared, mode: Mode) -> Tensor {
        let skip = self.fit.is_some() as usize;
        let (cur, prev) = (&current[skip..], previous.map(|p| &p[skip..]));
        let f = self.backbone.combine(cur, prev, s, mode, &mut Trace::off());
        self.head(&f, &current[0].feats, mode.train)
    }

    fn uses_previous(&self) -> bool {
        self.backbone.uses_previous()
    }
}

/// With the residual head, a MOS frame's levels start with its margin (as a level whose
/// features are that channel), which the decode adds the threshold's logits from.
impl Staged for MosNet {
    fn encode(&self, x: &Tensor, s: &Shared, mode: Mode) -> Vec<Level> {
        let levels = self.encoder.frame(x, s, mode, &mut Trace::off());
        match self.margin_scale {
            None => levels,
            Some(_) => {
                let margin = Level { xyz: x.narrow(-1, 0, 3), feats: x.narrow(-1, MARGIN_CHANNEL, 1) };
                std::iter::once(margin).chain(levels).collect()
            }
        }
    }

    fn decode(&self, current: &[Level], previous: Option<&[Level]>, s: &Shared, mode: Mode) -> Tensor {
        let skip = self.margin_scale.is_some() as usize;
        let (cur, prev) = (&current[skip..], previous.map(|p| &p[skip..]));
        let f = self.encoder.combine(cur, prev, s, mode, &mut Trace::off());
        let logits = self.decoder(&f, cur, s, mode, &mut Trace::off());
        self.with_threshold(logits, || current[0].feats.shallow_clone())
    }

    fn uses_previous(&self) -> bool {
        self.encoder.uses_previous()
    }
}
