//! Whether a robot should use a frame's ego estimate.
//!
//! Two checks. The estimate's own σ, where the head gives one. And physical plausibility
//! against the last trusted estimate: a vehicle's speed cannot change by more than
//! `max_step` m/s per frame. The second is what catches the paper's ill-posed case, every
//! point moving with the sensor: their Doppler is then zero, exactly as if the sensor stood
//! still, so one frame cannot tell the two apart, and any Doppler fit is confidently wrong
//! (zero speed with a small σ). Only the history can: the speed it implies is a jump no
//! vehicle makes. An ill-posed stretch longer than (speed / `max_step`) frames becomes
//! plausible again, and only another sensor (wheels, an IMU) can tell it then.

use super::EgoEstimate;

/// The bounds an estimate must keep to be trusted.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// The largest σ (m/s) still trusted.
    pub max_sigma: f32,
    /// The largest change of speed (m/s) from one frame to the next, beyond 2σ of the new
    /// estimate: 1 m/s per frame is 10 m/s² (emergency braking) at 10 Hz.
    pub max_step: f32,
}

/// Why an estimate is not trusted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flag {
    /// σ above the bound, or not a number.
    Sigma,
    /// A change of speed from the last trusted estimate that no vehicle makes.
    Jump,
}

impl Flag {
    pub fn name(self) -> &'static str {
        match self {
            Flag::Sigma => "sigma",
            Flag::Jump => "jump",
        }
    }
}

/// The checks over a recording's frames, in order.
#[derive(Debug, Clone)]
pub struct Trust {
    limits: Limits,
    /// The last trusted estimate: its frame number and speed.
    last: Option<(u32, f32)>,
}

impl Trust {
    pub fn new(limits: Limits) -> Self {
        Trust { limits, last: None }
    }

    /// Checks the estimate of frame `number`; a trusted one becomes the new reference.
    /// Frames come in increasing numbers; a gap of g frames allows g steps.
    pub fn check(&mut self, number: u32, e: &EgoEstimate) -> Option<Flag> {
        if e.sigma.is_some_and(|s| s > self.limits.max_sigma || s.is_nan()) || e.speed.is_nan() {
            return Some(Flag::Sigma);
        }
        if let Some((n, s)) = self.last {
            let frames = number.saturating_sub(n).max(1) as f32;
            let allowed = self.limits.max_step * frames + 2.0 * e.sigma.unwrap_or(0.0);
            if (e.speed - s).abs() > allowed {
                return Some(Flag::Jump);
            }
        }
        self.last = Some((number, e.speed));
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn e(speed: f32, sigma: f32) -> EgoEstimate {
        EgoEstimate { speed, sigma: Some(sigma), lateral: None, lateral_sigma: None }
    }

    #[test]
    fn a_jump_is_flagged_against_the_last_trusted_speed_and_gaps_allow_more() {
        let mut t = Trust::new(Limits { max_sigma: 1.0, max_step: 1.0 });
        assert_eq!(t.check(0, &e(10.0, 0.05)), None);
        assert_eq!(t.check(1, &e(10.5, 0.05)), None, "a plausible change");
        // Every point moving with the sensor: zero speed, confidently.
        assert_eq!(t.check(2, &e(0.0, 0.01)), Some(Flag::Jump));
        assert_eq!(t.check(3, &e(0.0, 0.01)), Some(Flag::Jump), "still against frame 1's 10.5 m/s");
        assert_eq!(t.check(4, &e(8.0, 0.05)), None, "3 frames after the last trusted one, 2.5 m/s is plausible");
        // σ widens what is plausible: 2.5 m/s in one frame is a jump at σ = 0.05, not at 0.9.
        assert_eq!(t.clone().check(5, &e(10.5, 0.05)), Some(Flag::Jump));
        assert_eq!(t.check(5, &e(10.5, 0.9)), None);
        assert_eq!(t.check(6, &e(10.5, 2.0)), Some(Flag::Sigma));
        assert_eq!(t.check(7, &e(f32::NAN, 0.1)), Some(Flag::Sigma));
    }

    #[test]
    fn the_paper_head_has_no_sigma_and_only_the_jump_check() {
        let mut t = Trust::new(Limits { max_sigma: 1e-6, max_step: 0.5 });
        let paper = |speed| EgoEstimate { speed, sigma: None, lateral: None, lateral_sigma: None };
        assert_eq!(t.check(10, &paper(5.0)), None);
        assert_eq!(t.check(11, &paper(5.4)), None);
        assert_eq!(t.check(12, &paper(7.0)), Some(Flag::Jump));
    }
}
