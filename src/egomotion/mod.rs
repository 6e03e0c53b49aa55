//! Ego-motion and Doppler, in one place: a static point's radial velocity is the negative
//! of the sensor's velocity along the point's direction. `doppler` holds the projections
//! and the velocity compensation, `fit` the least-squares ego velocity, `ransac` the
//! consensus fits of the classical baselines, `weighted` the batched, differentiable
//! weighted fit of the Doppler-fit EVE head, `static_weight` its weights as MOS's input, and `select` the learned choice among a
//! frame's consistent sets; the readers, the baselines, calibration, the losses and the
//! networks all use them.

mod doppler;
mod fit;
mod ransac;
pub mod select;
mod static_weight;
mod weighted;

pub use doppler::{
    compensate, compensate_planar, forward_projection, to_xy_plane, Doppler, Evidence, Support, Velocity,
    EVIDENCE_BASE_CHANNELS,
};
pub use fit::{fit_ego_velocity, robust_residual_sigma, OFF_FIT};
pub use ransac::{
    consensus_near, iterations_needed, ransac_adaptive, ransac_ego_velocity, refine_near, Adaptive, EgoFit,
};
pub use static_weight::{static_weight_input, static_weights_at};
pub use weighted::{unit_xy, weighted_fit, WeightedFit, FALLBACK_SIGMA, MIN_SUPPORT, RIDGE};
