//! Pseudo-labels for a recording without labels or ego speeds, from geometry and from a
//! trained run (the teacher), for `radarmoseve adapt` to train on.
//!
//! A frame is trusted when two independent estimates of its ego speed agree: the teacher's
//! deployed estimate and the full-frame RANSAC fit of the Doppler. Its pseudo ego speed is
//! the fit's, the least-squares speed of the consistent set, so that EVE's losses (the MSE
//! to it and the Doppler residual of the pseudo-static points) both ask for the velocity
//! that explains the static world. Each point of a trusted frame is then
//! - static where its compensated Doppler is within the static band of the fit and the
//!   teacher is not confident that it moves;
//! - moving where it is beyond the moving threshold, has moving neighbours (a cluster
//!   of at least `min_cluster` such points) and the teacher does not rule it out;
//! - static where it is beyond the threshold but alone and the teacher calls it static:
//!   clutter and spurious detections, which a LiDAR-based labelling calls static;
//! - unknown otherwise (between the bands, or where geometry and teacher disagree).
//!
//! Unknown points and every point of an untrusted frame are neither trained on nor scored.
//! Nothing here reads a label of the target.

use crate::baselines::clusters;
use crate::config::BaselineConfig;
use crate::data::{Frame, UNKNOWN};
use crate::egomotion::{ransac_adaptive, robust_residual_sigma, Adaptive, Doppler};
use serde::Serialize;

/// How confident a pseudo-label must be.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize, clap::Args)]
pub struct Settings {
    /// A frame is trusted when the teacher's ego speed and the full-frame RANSAC fit agree
    /// within this (m/s).
    #[arg(long, default_value_t = 0.3)]
    pub agree: f64,
    /// The teacher's moving probability above which it vetoes a static label, and below
    /// 1 − this a moving one.
    #[arg(long, default_value_t = 0.9)]
    pub veto: f64,
    /// Moving points within this (m) of each other form one cluster.
    #[arg(long, default_value_t = 1.0)]
    pub radius: f64,
    /// The fewest points of a cluster that is labelled moving.
    #[arg(long, default_value_t = 2)]
    pub min_cluster: usize,
}

/// The settings with the thresholds of the source run's baselines.
#[derive(Debug, Clone, Copy)]
pub struct Labeller {
    pub settings: Settings,
    /// The static band: |compensated Doppler| within max(this, 3 σ), σ the frame's robust
    /// static residual (m/s): the full-frame RANSAC's inlier threshold.
    pub static_floor: f64,
    /// The moving threshold: max(this, 6 σ) (m/s): the threshold baseline's.
    pub moving_floor: f64,
    pub ransac: Adaptive,
    /// How the target's Doppler is read (`data.doppler`).
    pub doppler: Doppler,
}

impl Labeller {
    pub fn new(settings: Settings, baselines: &BaselineConfig, doppler: Doppler) -> Labeller {
        Labeller {
            settings,
            static_floor: baselines.ransac_full_threshold,
            moving_floor: baselines.mos_threshold,
            ransac: baselines.full_frame_ransac(),
            doppler,
        }
    }
}

/// Why a frame's points are all unknown, or that they are not.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Trusted,
    /// The teacher had no prediction (the first frames, without history).
    NoTeacher,
    /// RANSAC found no fit (too few points).
    NoFit,
    /// Teacher and geometry disagree on the ego speed.
    Disagree,
}

/// One frame's pseudo-labels and pseudo ego speed.
#[derive(Debug, Clone)]
pub struct Labelled {
    pub labels: Vec<u8>,
    pub speed: Option<f32>,
    pub verdict: Verdict,
}

/// What the teacher predicted for one frame: its ego speed and each point's moving
/// probability, in the frame's point order.
pub struct Teaching<'a> {
    pub speed: f32,
    pub moving: &'a [f32],
}

impl Labeller {
    /// The pseudo-labels of one frame.
    pub fn label(&self, f: &Frame, teacher: Option<Teaching>, seed: u64) -> Labelled {
        let unknown = |verdict| Labelled { labels: vec![UNKNOWN; f.points.len()], speed: None, verdict };
        let Some(t) = teacher else { return unknown(Verdict::NoTeacher) };
        let pts = self.doppler.xy_plane_points(&f.points);
        let Some(fit) = ransac_adaptive(&pts, &self.ransac, seed) else { return unknown(Verdict::NoFit) };
        if (fit.forward_speed() - t.speed as f64).abs() > self.settings.agree {
            return unknown(Verdict::Disagree);
        }
        // A point on the vertical axis has no planar Doppler: it counts as off the fit.
        let residual: Vec<f64> = pts.iter().map(|p| fit.residual(p).unwrap_or(f64::INFINITY)).collect();
        let finite: Vec<f64> = residual.iter().copied().filter(|r| r.is_finite()).collect();
        let sigma = robust_residual_sigma(&finite);
        let (static_band, moving_above) = (self.static_floor.max(3.0 * sigma), self.moving_floor.max(6.0 * sigma));
        let off: Vec<usize> = (0..pts.len()).filter(|&i| residual[i].abs() > moving_above).collect();
        let off_points: Vec<[f32; 4]> = off.iter().map(|&i| f.points[i]).collect();
        let roots = clusters(&off_points, self.settings.radius);
        let mut size = vec![0usize; off.len()];
        for &r in &roots {
            size[r] += 1;
        }
        let mut labels = vec![UNKNOWN; pts.len()];
        for (i, label) in labels.iter_mut().enumerate() {
            if residual[i].abs() <= static_band && (t.moving[i] as f64) < self.settings.veto {
                *label = 0;
            }
        }
        for (k, &i) in off.iter().enumerate() {
            let p = t.moving[i] as f64;
            labels[i] = if size[roots[k]] >= self.settings.min_cluster {
                if p > 1.0 - self.settings.veto {
                    1
                } else {
                    UNKNOWN
                }
            } else if p < 0.5 {
                0
            } else {
                UNKNOWN
            };
        }
        Labelled { labels, speed: Some(fit.forward_speed() as f32), verdict: Verdict::Trusted }
    }
}

/// What the pseudo-labelling kept and left out, over a recording.
#[derive(Debug, Default, Clone, Serialize)]
pub struct Counts {
    pub frames: usize,
    pub trusted: usize,
    pub no_teacher: usize,
    pub no_fit: usize,
    pub disagree: usize,
    pub static_points: usize,
    pub moving_points: usize,
    pub unknown_points: usize,
}

impl Counts {
    pub fn add(&mut self, l: &Labelled) {
        self.frames += 1;
        match l.verdict {
            Verdict::Trusted => self.trusted += 1,
            Verdict::NoTeacher => self.no_teacher += 1,
            Verdict::NoFit => self.no_fit += 1,
            Verdict::Disagree => self.disagree += 1,
        }
        for &x in &l.labels {
            match x {
                0 => self.static_points += 1,
                1 => self.moving_points += 1,
                _ => self.unknown_points += 1,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labeller() -> Labeller {
        let settings = Settings { agree: 0.3, veto: 0.9, radius: 1.0, min_cluster: 2 };
        Labeller::new(settings, &BaselineConfig::default(), Doppler::Radial)
    }

    /// A frame driving forward at 5 m/s: 40 static points around it, a car of three
    /// points approaching at 3 m/s, and one clutter point with a random Doppler.
    fn frame() -> Frame {
        let mut points = Vec::new();
        for k in 0..40 {
            let a = -0.8 + 1.6 * k as f64 / 39.0;
            let (x, y) = (20.0 * a.sin(), 20.0 * a.cos());
            points.push([x as f32, y as f32, 0.0, (-5.0 * a.cos()) as f32]);
        }
        for dx in [0.0, 0.5, 1.0] {
            points.push([dx, 30.0, 0.5, -8.0]);
        }
        points.push([-10.0, 15.0, 0.0, 2.5]);
        Frame { number: 1, points, labels: None, ego_speed: None }
    }

    #[test]
    fn static_world_mover_and_clutter_get_their_labels() {
        let f = frame();
        let moving = vec![0.1f32; f.points.len()];
        let l = labeller().label(&f, Some(Teaching { speed: 5.1, moving: &moving }), 1);
        assert_eq!(l.verdict, Verdict::Trusted);
        assert!((l.speed.unwrap() - 5.0).abs() < 1e-3, "{:?}", l.speed);
        assert!(l.labels[..40].iter().all(|&x| x == 0), "{:?}", &l.labels[..40]);
        assert_eq!(&l.labels[40..43], &[1, 1, 1], "the car, a cluster off the fit");
        assert_eq!(l.labels[43], 0, "lone clutter that the teacher calls static");
    }

    #[test]
    fn the_teacher_vetoes_and_disagreement_leaves_a_frame_unknown() {
        let f = frame();
        let mut moving = vec![0.1f32; f.points.len()];
        moving[0] = 0.95; // sure that a static-looking point moves
        moving[41] = 0.05; // sure that a point of the car is static
        moving[43] = 0.7; // unsure about the clutter
        let l = labeller().label(&f, Some(Teaching { speed: 5.0, moving: &moving }), 1);
        assert_eq!([l.labels[0], l.labels[41], l.labels[43]], [UNKNOWN; 3]);
        assert_eq!(l.labels[40], 1);
        let far = labeller().label(&f, Some(Teaching { speed: 6.0, moving: &moving }), 1);
        assert_eq!(far.verdict, Verdict::Disagree);
        assert!(far.speed.is_none() && far.labels.iter().all(|&x| x == UNKNOWN));
        let none = labeller().label(&f, None, 1);
        assert_eq!(none.verdict, Verdict::NoTeacher);
        let mut counts = Counts::default();
        for x in [&l, &far, &none] {
            counts.add(x);
        }
        assert_eq!((counts.trusted, counts.disagree, counts.no_teacher), (1, 1, 1));
        assert_eq!(counts.static_points + counts.moving_points + counts.unknown_points, 3 * f.points.len());
    }
}
