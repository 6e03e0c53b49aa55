//! The typed sections of an experiment config, with their defaults.

use crate::data::pairs::VelocityFrames;
use crate::neighbours::{FpsStart, NeighbourBackend};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct StageConfig {
    #[serde(skip_serializing_if = "Option::is_none")]
    /// The stage's epochs; none: the top-level `epoch`.
    pub epoch: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    /// The stage's epochs between learning-rate decays; none: the top-level `step_size`.
    pub step_size: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    /// The stage's initial learning rate; none: the top-level `learning_rate`.
    pub learning_rate: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    /// The stage's frame pairs a step; none: the top-level `batch_size`.
    pub batch_size: Option<i64>,
}

/// Schedule floors, loss weights and where runs go.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// The learning rate never decays below this.
    pub lr_floor: f64,
    /// BatchNorm momentum at epoch 0, decayed by `lr_decay` every `step_size` epochs.
    #[schemars(range(min = 0, max = 1))]
    pub bn_momentum: f64,
    /// The BatchNorm momentum never decays below this.
    #[schemars(range(min = 0, max = 1))]
    pub bn_momentum_floor: f64,
    /// MOS cross-entropy weights for (static, moving).
    pub class_weights: [f64; 2],
    /// Weight of EVE's Doppler loss next to its MSE (1 as the reference; 0 turns it off, the
    /// paper's supplementary ablation).
    #[schemars(range(min = 0))]
    pub doppler_loss_weight: f64,
    /// Run folders are `<out_dir>/<experiment>`.
    pub out_dir: String,
    /// The validation value that selects MOS's best epoch.
    pub mos_selection: MosSelection,
    /// A finished run folder whose best models start each stage instead of a random
    /// initialisation: fine-tuning (`adapt` sets it). Its architecture must be this run's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub init_from: Option<String>,
    /// MOS only: the weight of the mean-teacher consistency loss, the mean squared
    /// difference between the student's moving probability and a teacher's over every
    /// sampled point, labelled or not; the teacher is an exponential moving average of the
    /// student's weights (`teacher_decay`) and predicts without dropout, from BatchNorm's
    /// running statistics. 0 turns it off. `adapt` sets it to 1 unless overridden: where
    /// pseudo-labels leave points unknown, it is what trains on them.
    #[serde(skip_serializing_if = "is_zero")]
    #[schemars(range(min = 0))]
    pub consistency_weight: f64,
    /// The teacher's weights after each step: this times themselves plus (1 − this) times
    /// the student's.
    #[serde(skip_serializing_if = "is_default_decay")]
    #[schemars(range(min = 0, max = 1))]
    pub teacher_decay: f64,
}

/// The mean teacher's default decay: its weights average about the last 100 steps.
const TEACHER_DECAY: f64 = 0.99;

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn is_default_decay(x: &f64) -> bool {
    *x == TEACHER_DECAY
}

/// The validation value that selects MOS's best epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema, Default)]
#[serde(rename_all = "lowercase")]
pub enum MosSelection {
    /// The mean over frames of each frame's mIoU (`val_miou`), as the reference selects. A
    /// frame without movers scores a moving IoU of 1 when nothing is labelled moving, so
    /// on a split of mostly such frames it can select a model that finds no mover.
    #[default]
    Frame,
    /// The mIoU of the split's confusion matrix (`val_miou_confusion`): every point counts
    /// once, and labelling nothing moving scores a moving IoU of 0.
    Split,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            lr_floor: 1e-5,
            bn_momentum: 0.1,
            bn_momentum_floor: 0.01,
            class_weights: [1.0, 1.0],
            doppler_loss_weight: 1.0,
            out_dir: "checkpoints".into(),
            mos_selection: MosSelection::Frame,
            init_from: None,
            consistency_weight: 0.0,
            teacher_decay: TEACHER_DECAY,
        }
    }
}

/// The classical baselines of the paper (Tables 1–2; docs/reference.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct BaselineConfig {
    /// RANSAC inlier threshold on the XY-plane Doppler residual (m/s).
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub ransac_threshold: f64,
    /// RANSAC's hypotheses under the paper's protocol.
    #[schemars(range(min = 1))]
    pub ransac_iterations: usize,
    /// A point moves when its compensated |v'| exceeds this (m/s).
    pub mos_threshold: f64,
    /// ICP's alignment iterations.
    pub icp_iterations: usize,
    /// ICP rejects nearest-neighbour pairs farther apart than this (m).
    pub icp_max_distance: f64,
    /// ICP's MOS: a point moves when its residual after alignment exceeds this (m).
    pub icp_moving_residual: f64,
    /// "RANSAC, full frame": every point of the frame, inliers within this (m/s; REVE's
    /// 0.15), as many hypotheses as the inlier ratio needs at `ransac_confidence`, at most
    /// `ransac_max_iterations`.
    pub ransac_full_threshold: f64,
    /// "RANSAC, full frame": the probability of drawing one clean sample that sets its hypotheses' count.
    #[schemars(extend("exclusiveMinimum" = 0, "exclusiveMaximum" = 1))]
    pub ransac_confidence: f64,
    /// "RANSAC, full frame": at most this many hypotheses.
    pub ransac_max_iterations: usize,
    /// The learned-prior consensus: hypotheses within k σ of the learned speed, k chosen
    /// on the validation split from these (σ is the head's own, or its validation MAE).
    pub consensus_windows: Vec<f64>,
    /// Fewer inliers than this near the prior: the learned speed stands.
    pub consensus_min_inliers: usize,
    /// The threshold propagated over objects: points within r m share a cluster, labelled
    /// moving where most of its points pass the threshold; r chosen on the validation
    /// split from these.
    pub cluster_radii: Vec<f64>,
    /// A point is supported by another within this (m) whose v' is within
    /// `support_doppler` of its own: MOS's support evidence (`model.mos_support`) and the
    /// threshold that calls unsupported points static.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub support_radius: f64,
    /// The most a supporting point's v' may differ from the point's own (m/s); see
    /// `support_radius`.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub support_doppler: f64,
}

impl Default for BaselineConfig {
    fn default() -> Self {
        BaselineConfig {
            ransac_threshold: 0.25,
            ransac_iterations: 200,
            mos_threshold: 0.6,
            icp_iterations: 20,
            icp_max_distance: 3.0,
            icp_moving_residual: 1.0,
            ransac_full_threshold: 0.15,
            ransac_confidence: 0.9999,
            ransac_max_iterations: 5000,
            consensus_windows: vec![0.5, 1.0, 2.0, 3.0, 4.0, 6.0],
            consensus_min_inliers: 5,
            cluster_radii: vec![0.5, 1.0, 2.0, 4.0],
            support_radius: 3.0,
            support_doppler: 1.0,
        }
    }
}

impl BaselineConfig {
    /// The support a moving return needs (`support_radius`, `support_doppler`).
    pub fn support(&self) -> crate::egomotion::Support {
        crate::egomotion::Support { radius: self.support_radius, doppler: self.support_doppler }
    }

    /// The settings of "RANSAC, full frame".
    pub fn full_frame_ransac(&self) -> crate::egomotion::Adaptive {
        crate::egomotion::Adaptive {
            threshold: self.ransac_full_threshold,
            confidence: self.ransac_confidence,
            max_iterations: self.ransac_max_iterations,
        }
    }
}

/// The part of an experiment that shapes a network: the `model` section, the points per
/// frame (every encoder level divides it by 4) and the precision of the matrix products.
#[derive(Debug, Clone, PartialEq)]
pub struct NetConfig {
    pub model: ModelConfig,
    pub num_point: i64,
    pub precision: Precision,
    pub fused_attention: bool,
}

impl NetConfig {
    /// Number of points at encoder level `i` (0 = full resolution), as the reference
    /// computes it from the configured `num_point`.
    pub fn level_points(&self, i: i64) -> i64 {
        self.num_point / 4i64.pow(i as u32)
    }
}

/// Training settings of one stage after stage overrides.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageSettings {
    pub epochs: i64,
    pub step_size: i64,
    pub learning_rate: f64,
    pub batch_size: i64,
}

/// Pairing, sampling and augmentation (docs/reference.md, Data pipeline).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// a: the previous frame of t is t − a.
    #[schemars(range(min = 1))]
    pub frame_interval: u32,
    /// A pair needs more than this many static points in each frame.
    pub min_static_points: usize,
    /// EVE: xyz scale factor range, one factor for both frames.
    pub scale_range: [f64; 2],
    /// MOS: xyz shift U(−s, s)^3, one shift for both frames.
    #[schemars(range(min = 0))]
    pub shift: f64,
    /// MOS: noise U(−n, n) on each frame's compensation speed in training.
    #[schemars(range(min = 0))]
    pub speed_noise: f64,
    /// Radar frame rate (Hz): turns ICP's displacement over a frames into a speed.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub frame_rate_hz: f64,
    /// Which frames the velocity pass predicts: `reference` (those whose pair passes the
    /// EVE filter, as the authors' code) or `all` (every frame with t − a, as at deployment).
    pub velocity_frames: VelocityFrames,
    /// What the radar's Doppler v is: `radial` (along the 3-D line of sight, moved into the
    /// XY plane by 1/cos φ, as the reference) or `horizontal` (its horizontal component, as
    /// it is); `data calibrate` fits both.
    pub doppler: crate::egomotion::Doppler,
}

impl DataConfig {
    /// Seconds between frame t and frame t − a.
    pub fn pair_dt(&self) -> f64 {
        self.frame_interval as f64 / self.frame_rate_hz
    }
}

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            frame_interval: 10,
            min_static_points: 5,
            scale_range: [0.8, 1.25],
            shift: 0.1,
            speed_noise: 0.2,
            frame_rate_hz: 10.0,
            velocity_frames: VelocityFrames::Reference,
            doppler: crate::egomotion::Doppler::Radial,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum Optimizer {
    Adam,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema, Default)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    F32,
    Bf16,
    /// Inference only (`infer`, `view`, `evaluate`, `compensate`, the stream, `bench`'s
    /// inference rows; training refuses it): the Linear layers' products in int8,
    /// weights quantized per output channel and inputs per call (dynamic quantization
    /// through libtorch's quantized engine), everything else in float32, on the CPU.
    Int8,
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Precision::F32 => "float32",
            Precision::Bf16 => "bf16 products",
            Precision::Int8 => "int8 products (dynamic quantization)",
        })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// K: the neighbours of each point's attention (kNN and ball query).
    pub nneighbor: i64,
    /// Encoder levels; each divides the points by 4 (1 to 6).
    #[schemars(range(min = 1, max = 6))]
    pub nblocks: i64,
    /// D: the width of every attention block.
    pub transformer_dim: i64,
    /// Point features fed to the network: x, y, z, v.
    pub input_dim: i64,
    /// Radius of the object-attention ball query, in metres.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub ball_radius: f64,
    /// Dropout probability of every attention block.
    #[schemars(range(min = 0), extend("exclusiveMaximum" = 1))]
    pub dropout: f64,
    pub fps_start: FpsStart,
    pub neighbours: NeighbourBackend,
    /// Ablations of the paper's Table 3: object attention by ball query (the paper) or the
    /// original Point Transformer's kNN.
    pub object_attention: ObjectAttention,
    /// Scenario attention by dilated kNN (the paper) or plain kNN.
    pub scenario_attention: ScenarioAttention,
    /// Cross-attention from the current frame to the previous one (the paper); without it
    /// the current frame's coarsest features go on alone and the previous frame is unused.
    pub cross_attention: bool,
    /// Table 4: EVE sees x, y, z and the radial velocity (the paper), or x, y, z only.
    pub eve_velocity: bool,
    /// Table 4: MOS sees the compensated velocity (the paper), the raw one, or none; or
    /// (`compensated_only`) the compensated velocity and no position as its input feature.
    pub mos_velocity: MosVelocity,
    /// The EVE head: the paper's regression from the pooled coarsest features, or a
    /// per-point static weight and the weighted least squares of the Doppler equation.
    pub eve_head: EveHead,
    /// Doppler-fit head: reweighting steps after its two learned passes, each multiplying
    /// the weights by a Cauchy kernel of the residual (width `eve_irls_width` m/s; REVE's
    /// inlier threshold). 3 had the lowest validation MAE of 0–3 on the demo's run.
    #[schemars(range(min = 0, max = 10))]
    pub eve_irls_steps: i64,
    /// The Cauchy kernel's width of the reweighting steps (m/s).
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub eve_irls_width: f64,
    /// What the velocity pass compensates: the forward speed (the paper), or the
    /// Doppler-fit head's planar velocity (forward and lateral), for sensors that also move
    /// sideways (a turn, with the radar ahead of the rear axle; a drifting boat).
    pub ego_motion: EgoMotion,
    /// The ego estimate the velocity pass, the stream and the export give: the EVE
    /// network's own (the paper), or the learned selection among the frame's consistent
    /// sets, with the network's estimate as one candidate (fitted by `compensate`).
    pub eve_estimate: EveEstimate,
    /// MOS also sees, per point, the ego-motion's evidence (`egomotion::evidence`): v' in
    /// units of the uncertainty the estimate's σ leaves on the point, and whether the
    /// point is in the static set the estimate explains. Off for the paper's model.
    pub mos_evidence: bool,
    /// MOS also sees, per point, the static weight the Doppler-fit head gave it in its
    /// fit (`egomotion::static_weights_at`): how much the learned ego motion relied on the
    /// point being static. Off for the paper's model.
    pub mos_static_weight: bool,
    /// MOS's output: the paper's (`paper`), or `residual`: the moving logit is the
    /// threshold's own on |v'| (`baselines.mos_threshold`), a learned scale times the
    /// point's margin (|v'| − τ) in units of the ego-motion's σ, plus the network's
    /// correction, whose last layer starts at zero. At step 0 it is the threshold; the
    /// model the stage starts from is validated as epoch 0, so that training keeps what
    /// improves on it, except on pseudo-labels, which hold that model's own decisions.
    /// Needs `model.mos_evidence`.
    pub mos_head: MosHead,
    /// MOS also sees, per point, whether another point within `baselines.support_radius`
    /// has a v' within `baselines.support_doppler` of its own (`egomotion::Support`): a
    /// real object returns several such points, a spurious detection one. With
    /// `model.mos_head: residual`, the head starts from the threshold that also calls an
    /// unsupported point static. Needs `model.mos_evidence`.
    pub mos_support: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum MosHead {
    #[default]
    Paper,
    Residual,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum EveEstimate {
    #[default]
    Network,
    Selection,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum EgoMotion {
    #[default]
    Forward,
    Planar,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum EveHead {
    #[default]
    Regress,
    DopplerFit,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ObjectAttention {
    #[default]
    Ball,
    Knn,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ScenarioAttention {
    #[default]
    Dilated,
    Knn,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum MosVelocity {
    #[default]
    Compensated,
    Raw,
    None,
    /// The compensated velocity as the only point feature (positions still place the
    /// neighbourhoods): the sanity model, which can learn a threshold on v' and no more.
    #[serde(rename = "compensated_only")]
    CompensatedOnly,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            nneighbor: 16,
            nblocks: 2,
            transformer_dim: 512,
            input_dim: 4,
            ball_radius: 2.0,
            dropout: 0.2,
            fps_start: FpsStart::Random,
            neighbours: NeighbourBackend::Auto,
            object_attention: ObjectAttention::Ball,
            scenario_attention: ScenarioAttention::Dilated,
            cross_attention: true,
            eve_velocity: true,
            mos_velocity: MosVelocity::Compensated,
            mos_evidence: false,
            mos_static_weight: false,
            mos_head: MosHead::Paper,
            mos_support: false,
            eve_head: EveHead::Regress,
            eve_irls_steps: 3,
            eve_irls_width: 0.15,
            ego_motion: EgoMotion::Forward,
            eve_estimate: EveEstimate::Network,
        }
    }
}
