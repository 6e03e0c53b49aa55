//! The classical fits of one sample, as the EVE and the MOS rows both use them.

use super::samples::RawSample;
use crate::baselines::{icp, IcpFit};
use crate::egomotion::{ransac_adaptive, ransac_ego_velocity, EgoFit};
use crate::run::Session;

/// The seed of a frame's random hypotheses: the same frame gets the same ones in every row.
pub fn frame_seed(s: &Session, x: &RawSample) -> u64 {
    x.frame as u64 ^ s.cfg.seed as u64
}

/// RANSAC by the paper's protocol: the N resampled points, a fixed number of hypotheses.
pub fn ransac_paper(s: &Session, x: &RawSample) -> Option<EgoFit> {
    let b = &s.cfg.baselines;
    ransac_ego_velocity(&x.cur, b.ransac_threshold, b.ransac_iterations, frame_seed(s, x))
}

/// RANSAC on every point of the frame, adaptive hypotheses.
pub fn ransac_full(s: &Session, x: &RawSample) -> Option<EgoFit> {
    ransac_adaptive(&x.full, &s.cfg.baselines.full_frame_ransac(), frame_seed(s, x))
}

/// ICP of the current frame onto the previous one.
pub fn icp_fit(s: &Session, x: &RawSample) -> Option<IcpFit> {
    icp(&x.cur, &x.prev, s.cfg.baselines.icp_iterations, s.cfg.baselines.icp_max_distance)
}

/// Seconds between frame t and frame t − a.
pub fn pair_dt(s: &Session) -> f64 {
    s.cfg.data.frame_interval as f64 / s.cfg.data.frame_rate_hz
}
