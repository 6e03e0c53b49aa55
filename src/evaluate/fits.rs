//! The classical fits of one sample, as the EVE and the MOS rows both use them: each takes
//! the `baselines` section it is configured by.

use super::samples::RawSample;
use crate::baselines::{icp, IcpFit};
use crate::config::BaselineConfig;
use crate::egomotion::{ransac_adaptive, ransac_ego_velocity, EgoFit};

/// RANSAC by the paper's protocol: the N resampled points, a fixed number of hypotheses.
pub fn ransac_paper(b: &BaselineConfig, x: &RawSample) -> Option<EgoFit> {
    ransac_ego_velocity(&x.cur, b.ransac_threshold, b.ransac_iterations, x.seed)
}

/// RANSAC on every point of the frame, adaptive hypotheses.
pub fn ransac_full(b: &BaselineConfig, x: &RawSample) -> Option<EgoFit> {
    ransac_adaptive(&x.full, &b.full_frame_ransac(), x.seed)
}

/// ICP of the current frame onto the previous one.
pub fn icp_fit(b: &BaselineConfig, x: &RawSample) -> Option<IcpFit> {
    icp(&x.cur, &x.prev, b.icp_iterations, b.icp_max_distance)
}
