//! `radarmoseve render`: bird's-eye views of frames in the paper's colours, the ego speed
//! over a sequence (prediction, ground truth, RANSAC), and training curves.

pub mod canvas;

use crate::data::{Frame, Split};
use crate::egomotion::ransac_ego_velocity;
use crate::egomotion::xy_plane_points;
use crate::metrics::Metric;
use crate::predict::{Deployable, Predictor};
use crate::run::{EpochRecord, Session};
use crate::task::Task;
use anyhow::{bail, Context, Result};
use canvas::{range, Axes, Canvas, Colour, BLACK};
use std::path::{Path, PathBuf};

/// The paper's colours: moving true, static true, false moving, false static.
pub const MOVING: Colour = [220, 30, 30];
pub const STATIC: Colour = [150, 150, 150];
pub const FALSE_MOVING: Colour = [30, 170, 50];
pub const FALSE_STATIC: Colour = [40, 80, 230];
const ORANGE: Colour = [240, 140, 20];

pub const BEV_SIZE: u32 = 800;
pub const PLOT_SIZE: (u32, u32) = (1000, 500);
pub const CURVES_SIZE: (u32, u32) = (1200, 800);

/// Bird's-eye view of one frame: x right, y forward, the sensor at the bottom centre.
/// With labels, points are coloured by outcome; without, by prediction, with an arrow for
/// each point's compensated radial velocity.
pub fn bev(frame: &Frame, moving_prob: &[f32], compensated_v: &[f32], speed: f32, title: &str) -> Canvas {
    let mut c = Canvas::new(BEV_SIZE, BEV_SIZE);
    let reach = frame.points.iter().map(|p| p[0].abs().max(p[1] / 2.0)).fold(10f32, f32::max).min(80.0) as f64;
    let ax = Axes {
        left: 60.0,
        top: 50.0,
        width: 700.0,
        height: 700.0,
        x: (-reach, reach),
        y: (-0.05 * reach, 1.95 * reach),
    };
    ax.draw(&mut c, title, "x (m, right)", "y (m)");
    c.dot(ax.px(0.0), ax.py(0.0), 5.0, BLACK);
    let labelled = frame.labels.as_ref();
    for (i, p) in frame.points.iter().enumerate() {
        let pred = moving_prob[i] > 0.5;
        let colour = match labelled.map(|l| l[i] == 1) {
            Some(true) if pred => MOVING,
            Some(true) => FALSE_STATIC,
            Some(false) if pred => FALSE_MOVING,
            Some(false) => STATIC,
            None if pred => MOVING,
            None => STATIC,
        };
        let (x, y) = (ax.px(p[0] as f64), ax.py(p[1] as f64));
        if labelled.is_none() {
            // Radial arrow: 1 m/s of compensated Doppler draws 1 m.
            let n = (p[0] as f64).hypot(p[1] as f64).max(1e-6);
            let v = compensated_v[i] as f64;
            let (ex, ey) = (ax.px(p[0] as f64 + v * p[0] as f64 / n), ax.py(p[1] as f64 + v * p[1] as f64 / n));
            c.line(x, y, ex, ey, 1.0, ORANGE);
        }
        c.dot(x, y, 3.0, colour);
    }
    let legend: Vec<(&str, Colour)> = if labelled.is_some() {
        vec![
            ("moving (true)", MOVING),
            ("static (true)", STATIC),
            ("false moving", FALSE_MOVING),
            ("false static", FALSE_STATIC),
        ]
    } else {
        vec![("moving (predicted)", MOVING), ("static (predicted)", STATIC), ("compensated Doppler", ORANGE)]
    };
    ax.legend(&mut c, &legend);
    let s = format!("ego speed {speed:.2} m/s, {} points", frame.points.len());
    c.text(60, BEV_SIZE as i64 - 22, &s, 1, BLACK);
    c
}

/// A row of the speed plot: frame, predicted, true (NaN where unknown), RANSAC.
pub type SpeedRow = (u32, f64, f64, f64);

pub fn speed_plot(rows: &[SpeedRow], title: &str) -> Canvas {
    let mut c = Canvas::new(PLOT_SIZE.0, PLOT_SIZE.1);
    let x = range(rows.iter().map(|r| r.0 as f64), 0.02);
    let y = range(rows.iter().flat_map(|r| [r.1, r.2, r.3]), 0.1);
    let ax =
        Axes { left: 70.0, top: 50.0, width: PLOT_SIZE.0 as f64 - 110.0, height: PLOT_SIZE.1 as f64 - 110.0, x, y };
    ax.draw(&mut c, title, "frame", "m/s");
    let series = |f: &dyn Fn(&SpeedRow) -> f64| rows.iter().map(|r| (r.0 as f64, f(r))).collect::<Vec<_>>();
    ax.series(&mut c, &series(&|r| r.2), 3.0, STATIC);
    ax.series(&mut c, &series(&|r| r.3), 2.0, FALSE_STATIC);
    ax.series(&mut c, &series(&|r| r.1), 2.0, MOVING);
    ax.legend(&mut c, &[("predicted (EVE)", MOVING), ("ground truth", STATIC), ("RANSAC", FALSE_STATIC)]);
    c
}

/// Four panels from metrics.jsonl: EVE loss and validation MAE, MOS loss and validation mIoU.
pub fn curves(records: &[EpochRecord]) -> Canvas {
    let mut c = Canvas::new(CURVES_SIZE.0, CURVES_SIZE.1);
    let panels = [
        (Task::Eve, Metric::TrainLoss, "EVE training loss"),
        (Task::Eve, Metric::ValMae, "EVE val MAE (m/s)"),
        (Task::Mos, Metric::TrainLoss, "MOS training loss"),
        (Task::Mos, Metric::ValMiou, "MOS val mIoU"),
    ];
    for (i, (task, key, title)) in panels.iter().enumerate() {
        let pts: Vec<(f64, f64)> = records
            .iter()
            .filter(|r| r.stage == *task)
            .filter_map(|r| r.values.get(key).map(|v| (r.epoch as f64 + 1.0, *v)))
            .collect();
        let (col, row) = ((i % 2) as f64, (i / 2) as f64);
        let ax = Axes {
            left: 80.0 + col * 600.0,
            top: 50.0 + row * 400.0,
            width: 480.0,
            height: 300.0,
            x: range(pts.iter().map(|p| p.0), 0.05),
            y: range(pts.iter().map(|p| p.1), 0.1),
        };
        ax.draw(&mut c, title, "epoch", "");
        ax.series(&mut c, &pts, 2.0, if *task == Task::Eve { FALSE_STATIC } else { MOVING });
    }
    c
}

/// Frames of the test split that have the history MOS needs, a few spread over it.
fn default_frames(s: &Session) -> Vec<u32> {
    let a = s.cfg.data.frame_interval;
    let test = s.data.split(Split::Test);
    let ok: Vec<u32> = test
        .iter()
        .copied()
        .filter(|&t| t >= 2 * a && test.contains(&(t - a)) && test.contains(&(t - 2 * a)))
        .collect();
    [ok.len() / 4, ok.len() / 2, 3 * ok.len() / 4]
        .iter()
        .filter_map(|&i| ok.get(i).copied())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect()
}

/// Renders a run's pictures into `out` (default `<run>/pictures`); returns their paths.
/// Existing pictures are replaced only with `force`.
pub fn render_run(s: &Session, frames: Option<Vec<u32>>, out: Option<&Path>, force: bool) -> Result<Vec<PathBuf>> {
    let out = out.map_or_else(|| s.run.root.join("pictures"), Path::to_path_buf);
    crate::fsutil::ensure_outside(&out, &s.data.root, "render")?;
    let frames = frames.unwrap_or_else(|| default_frames(s));
    let names = frames.iter().map(|n| format!("bev_{n:06}.png")).chain(["speed.png".into(), "curves.png".into()]);
    if let Some(p) = names.map(|n| out.join(n)).find(|p| p.exists() && !force) {
        bail!("{} exists; pass --force to replace the pictures in {}", p.display(), out.display());
    }
    // A failure part of the way (a full disk) removes the pictures this call added, so
    // that a rerun needs no --force; pictures it replaced under --force are gone already.
    let mut written = Vec::new();
    let result = render_into(s, &frames, &out, &mut written);
    if result.is_err() {
        for (path, added) in &written {
            if *added {
                let _ = std::fs::remove_file(path);
            }
        }
    }
    result?;
    if written.is_empty() {
        bail!("nothing to render in {}", s.run.root.display());
    }
    Ok(written.into_iter().map(|(p, _)| p).collect())
}

/// Renders every picture into `out`, recording each path written and whether it is new.
fn render_into(s: &Session, frames: &[u32], out: &Path, written: &mut Vec<(PathBuf, bool)>) -> Result<()> {
    let mut save = |c: Canvas, name: &str| -> Result<()> {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let path = out.join(name);
        let added = !path.exists();
        c.save(&path)?;
        written.push((path, added));
        Ok(())
    };
    let net = Deployable::from_run(&s.cfg, &s.run, s.cfg.model.neighbours, s.device)?;
    let predictor = Predictor::new(&net, &s.cfg, s.device, 2);
    let a = s.cfg.data.frame_interval;
    for &n in frames {
        let get = |k: u32| s.data.frames.get(&k).with_context(|| format!("frame {k} is not in the dataset"));
        let history = |back: u32| {
            let k = n.checked_sub(back).with_context(|| {
                format!("frame {n} has no history: the networks need frames t-{a} and t-{}, before frame 0", 2 * a)
            })?;
            get(k).with_context(|| format!("frame {n} needs frame {k} (t-{back}) as its history"))
        };
        let (cur, prev, older) = (get(n)?, history(a)?, history(2 * a)?);
        if let Some(empty) = [cur, prev, older].iter().find(|f| f.points.is_empty()) {
            bail!("frame {} has no points; frame {n} needs points in frames t, t-{a} and t-{}", empty.number, 2 * a);
        }
        let (estimate, prob) = predictor.frame((cur, prev, older), s.cfg.seed as u64, &mut Default::default());
        let speed = estimate.speed;
        let v = crate::egomotion::compensated_doppler(&cur.points, speed);
        let title = format!("frame {n:06}");
        save(bev(cur, &prob, &v, speed, &title), &format!("bev_{n:06}.png"))?;
    }

    let pred = s.run.velocity_pred().join("predictions.csv");
    if pred.exists() {
        let text = std::fs::read_to_string(&pred)?;
        let b = &s.cfg.baselines;
        let mut rows = Vec::new();
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            if f.len() < 5 || f[1] != "test" {
                continue;
            }
            let n: u32 = f[0].parse()?;
            let pts = xy_plane_points(&s.data.frames[&n].points);
            let ransac = ransac_ego_velocity(&pts, b.ransac_threshold, b.ransac_iterations, n as u64)
                .map_or(f64::NAN, |r| r.forward_speed());
            rows.push((n, f[3].parse()?, f[4].parse().unwrap_or(f64::NAN), ransac));
        }
        if !rows.is_empty() {
            save(speed_plot(&rows, "ego speed, test split"), "speed.png")?;
        }
    }

    let metrics = s.run.root.join("metrics.jsonl");
    if metrics.exists() {
        let records: Vec<EpochRecord> = std::fs::read_to_string(&metrics)?
            .lines()
            .map(serde_json::from_str)
            .collect::<std::result::Result<_, _>>()
            .with_context(|| format!("{}: damaged", metrics.display()))?;
        save(curves(&records), "curves.png")?;
    }
    Ok(())
}
