//! Ego-motion and Doppler, in one place: a static point's radial velocity is the negative
//! of the sensor's velocity along the point's direction. `doppler` holds the projections
//! and the velocity compensation, `fit` the least-squares ego velocity; the readers, the
//! baselines, calibration, the losses and the networks' inputs all use them.

mod doppler;
mod fit;

pub use doppler::{compensate, compensated_doppler, forward_projection, to_xy_plane, xy_plane_points};
pub use fit::fit_ego_velocity;
