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
//!   of at least `min_cluster` such points, over this frame and the one before) and the
//!   teacher does not rule it out;
//! - static where it is beyond the threshold but alone in both frames and the teacher
//!   calls it static: clutter and spurious detections, which a LiDAR-based labelling
//!   calls static;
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
    /// The frames a cluster spans: 1, the frame's own points beyond the moving threshold;
    /// 2, with those of the frame before, moved by the ego motion since, so that a lone
    /// return that persists is a mover and one that does not is clutter.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u8).range(1..=2))]
    // A record written before this setting existed was made from one frame.
    #[serde(default = "one_frame")]
    pub cluster_frames: u8,
}

fn one_frame() -> u8 {
    1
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

/// A frame's Doppler fit as the labels use it: the fit's velocity, each point's residual
/// around it, the static band, and the points beyond the moving threshold.
pub struct FrameFit {
    /// The sensor's (lateral, forward) velocity (m/s).
    velocity: [f64; 2],
    residual: Vec<f64>,
    static_band: f64,
    off: Vec<usize>,
}

/// The frame before the one labelled, `dt` seconds earlier, and its fit: its points
/// beyond the moving threshold extend this frame's clusters.
pub struct Before<'a> {
    pub frame: &'a Frame,
    pub fit: &'a FrameFit,
    pub dt: f64,
}

impl Labeller {
    /// The full-frame RANSAC fit of a frame's Doppler, none where it has too few points.
    pub fn fit(&self, f: &Frame, seed: u64) -> Option<FrameFit> {
        let pts = self.doppler.xy_plane_points(&f.points);
        let fit = ransac_adaptive(&pts, &self.ransac, seed)?;
        // A point on the vertical axis has no planar Doppler: it counts as off the fit.
        let residual: Vec<f64> = pts.iter().map(|p| fit.residual(p).unwrap_or(f64::INFINITY)).collect();
        let finite: Vec<f64> = residual.iter().copied().filter(|r| r.is_finite()).collect();
        let sigma = robust_residual_sigma(&finite);
        let (static_band, moving_above) = (self.static_floor.max(3.0 * sigma), self.moving_floor.max(6.0 * sigma));
        let off = (0..pts.len()).filter(|&i| residual[i].abs() > moving_above).collect();
        Some(FrameFit { velocity: fit.velocity, residual, static_band, off })
    }

    /// The pseudo-labels of one frame, from its fit, the teacher's prediction and, where
    /// clusters span two frames, the frame before.
    pub fn label(
        &self,
        f: &Frame,
        fit: Option<&FrameFit>,
        teacher: Option<Teaching>,
        before: Option<Before>,
    ) -> Labelled {
        let unknown = |verdict| Labelled { labels: vec![UNKNOWN; f.points.len()], speed: None, verdict };
        let Some(t) = teacher else { return unknown(Verdict::NoTeacher) };
        let Some(fit) = fit else { return unknown(Verdict::NoFit) };
        if (fit.velocity[1] - t.speed as f64).abs() > self.settings.agree {
            return unknown(Verdict::Disagree);
        }
        let size = self.cluster_sizes(f, fit, before.filter(|_| self.settings.cluster_frames == 2));
        let mut labels = vec![UNKNOWN; f.points.len()];
        for (i, label) in labels.iter_mut().enumerate() {
            if fit.residual[i].abs() <= fit.static_band && (t.moving[i] as f64) < self.settings.veto {
                *label = 0;
            }
        }
        for (k, &i) in fit.off.iter().enumerate() {
            let p = t.moving[i] as f64;
            labels[i] = if size[k] >= self.settings.min_cluster {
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
        Labelled { labels, speed: Some(fit.velocity[1] as f32), verdict: Verdict::Trusted }
    }

    /// The size of each off-fit point's cluster (in the order of `fit.off`): the off-fit
    /// points within `radius` of each other, this frame's and, with `before`, the frame
    /// before's, moved by this frame's velocity over `dt` (a static point then lies where
    /// it lies now; the rotation over one frame is left out).
    fn cluster_sizes(&self, f: &Frame, fit: &FrameFit, before: Option<Before>) -> Vec<usize> {
        let mut points: Vec<[f32; 4]> = fit.off.iter().map(|&i| f.points[i]).collect();
        if let Some(b) = before {
            let shift = fit.velocity.map(|v| (v * b.dt) as f32);
            points.extend(b.fit.off.iter().map(|&i| {
                let p = b.frame.points[i];
                [p[0] - shift[0], p[1] - shift[1], p[2], p[3]]
            }));
        }
        let roots = clusters(&points, self.settings.radius);
        let mut size = vec![0usize; points.len()];
        for &r in &roots {
            size[r] += 1;
        }
        roots[..fit.off.len()].iter().map(|&r| size[r]).collect()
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
        let settings = Settings { agree: 0.3, veto: 0.9, radius: 1.0, min_cluster: 2, cluster_frames: 2 };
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

    /// A frame labelled with its own fit (seed 1) and, where given, the frame before and its
    /// fit, 0.1 s earlier.
    fn label(l: &Labeller, f: &Frame, t: Option<Teaching>, before: Option<&Frame>) -> Labelled {
        let fit = l.fit(f, 1);
        let earlier = before.map(|b| (b, l.fit(b, 1).expect("a fit of the frame before")));
        let before = earlier.as_ref().map(|(frame, fit)| Before { frame, fit, dt: 0.1 });
        l.label(f, fit.as_ref(), t, before)
    }

    #[test]
    fn static_world_mover_and_clutter_get_their_labels() {
        let f = frame();
        let moving = vec![0.1f32; f.points.len()];
        let l = label(&labeller(), &f, Some(Teaching { speed: 5.1, moving: &moving }), None);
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
        let l = label(&labeller(), &f, Some(Teaching { speed: 5.0, moving: &moving }), None);
        assert_eq!([l.labels[0], l.labels[41], l.labels[43]], [UNKNOWN; 3]);
        assert_eq!(l.labels[40], 1);
        let far = label(&labeller(), &f, Some(Teaching { speed: 6.0, moving: &moving }), None);
        assert_eq!(far.verdict, Verdict::Disagree);
        assert!(far.speed.is_none() && far.labels.iter().all(|&x| x == UNKNOWN));
        let none = label(&labeller(), &f, None, None);
        assert_eq!(none.verdict, Verdict::NoTeacher);
        let mut counts = Counts::default();
        for x in [&l, &far, &none] {
            counts.add(x);
        }
        assert_eq!((counts.trusted, counts.disagree, counts.no_teacher), (1, 1, 1));
        assert_eq!(counts.static_points + counts.moving_points + counts.unknown_points, 3 * f.points.len());
    }

    /// The frame before `frame()`, 0.1 s earlier at 5 m/s: its static points 0.5 m
    /// farther ahead, the lone return at `at` (this frame's coordinates) with a Doppler far
    /// off the fit.
    fn earlier(at: [f32; 2]) -> Frame {
        let mut f = frame();
        f.points.truncate(40);
        for p in &mut f.points {
            p[1] += 0.5;
        }
        f.points.push([at[0], at[1] + 0.5, 0.0, 2.4]);
        f
    }

    #[test]
    fn a_lone_return_that_persists_over_two_frames_moves_and_one_that_does_not_is_clutter() {
        let f = frame();
        let moving = vec![0.3f32; f.points.len()];
        let teach = || Some(Teaching { speed: 5.0, moving: &moving });
        // Where the lone return was a frame ago, moved by the ego motion, it is a cluster of
        // two over the two frames: moving. The car, a cluster in its own frame, stays moving.
        let persists = label(&labeller(), &f, teach(), Some(&earlier([-10.3, 15.2])));
        assert_eq!(persists.labels[43], 1, "{:?}", &persists.labels[40..]);
        assert_eq!(&persists.labels[40..43], &[1, 1, 1]);
        // Where it was not (3 m away), or with one frame's clusters, or without the frame
        // before, it is alone: clutter, static as the teacher says.
        let elsewhere = label(&labeller(), &f, teach(), Some(&earlier([-13.0, 15.0])));
        let mut one = labeller();
        one.settings.cluster_frames = 1;
        let single = label(&one, &f, teach(), Some(&earlier([-10.3, 15.2])));
        let first = label(&labeller(), &f, teach(), None);
        for l in [&elsewhere, &single, &first] {
            assert_eq!(l.labels[43], 0, "{:?}", &l.labels[40..]);
            assert_eq!(&l.labels[..43], &persists.labels[..43]);
        }
        // The frame before is moved by the ego motion: a return 0.8 m from this one in that
        // frame's coordinates lies 1.3 m from it in this frame's, and is not matched.
        let off = label(&labeller(), &f, teach(), Some(&earlier([-10.0, 13.7])));
        assert_eq!(off.labels[43], 0);
    }

    #[test]
    fn settings_recorded_before_two_frame_clusters_read_as_one_frames() {
        let old: Settings = serde_yaml::from_str("agree: 0.3\nveto: 0.9\nradius: 1.0\nmin_cluster: 2\n").unwrap();
        assert_eq!(old.cluster_frames, 1);
        assert_ne!(old, labeller().settings, "a resume with the default settings must not reuse them");
    }
}
