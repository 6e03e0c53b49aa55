//! `radarmoseve render`: bird's-eye views of frames in the paper's colours, the ego speed
//! over a sequence (prediction, ground truth, RANSAC), and training curves.

pub mod plot;
pub mod video;

use crate::data::categories::Category;
use crate::data::{Frame, Split};
use crate::egomotion::ransac_ego_velocity;
use crate::metrics::Metric;
use crate::predict::{history, Deployable, Predictor};
use crate::run::{EpochRecord, Session};
use crate::task::Task;
use anyhow::{bail, Context, Result};
use plot::{
    drawn, font, legend, range, tick, whole, xy_chart, Key, Picture, FAINT, FALSE_MOVING, FALSE_STATIC, LEGEND_WIDTH,
    MOVING, ORANGE, STATIC,
};
use plotters::prelude::*;
use std::path::{Path, PathBuf};

pub const BEV_SIZE: (u32, u32) = (1050, 800);
pub const PLOT_SIZE: (u32, u32) = (1250, 520);
pub const CURVES_SIZE: (u32, u32) = (1200, 820);

/// One frame for a bird's-eye view: its points, each point's moving probability and
/// compensated Doppler, and the predicted and (where known) true ego speed.
pub struct BevFrame<'a> {
    pub frame: &'a Frame,
    pub moving_prob: &'a [f32],
    pub compensated_v: &'a [f32],
    pub predicted: f32,
    pub truth: Option<f32>,
}

/// How far a frame reaches: the half-width of a view that holds it (at most 80 m).
pub fn reach(frame: &Frame) -> f64 {
    frame.points.iter().map(|p| p[0].abs().max(p[1] / 2.0)).fold(10f32, f32::max).min(80.0) as f64
}

/// The outcome of each point: true and false moving and static (by labels), or the
/// prediction alone for an unlabelled frame.
fn outcome(b: &BevFrame, i: usize) -> RGBColor {
    let pred = b.moving_prob[i] > 0.5;
    match b.frame.labels.as_ref().map(|l| l[i] == 1) {
        Some(true) if pred => MOVING,
        Some(true) => FALSE_STATIC,
        Some(false) if pred => FALSE_MOVING,
        Some(false) | None if !pred => STATIC,
        _ => MOVING,
    }
}

/// The moving class's IoU in the frame, where it has labels and moving points or calls.
fn frame_iou(b: &BevFrame) -> Option<f64> {
    let labels = b.frame.labels.as_ref()?;
    let (mut tp, mut wrong) = (0usize, 0usize);
    for (l, p) in labels.iter().zip(b.moving_prob) {
        match (*l == 1, *p > 0.5) {
            (true, true) => tp += 1,
            (true, false) | (false, true) => wrong += 1,
            _ => {}
        }
    }
    (tp + wrong > 0).then(|| tp as f64 / (tp + wrong) as f64)
}

/// Bird's-eye view of one frame: x right, y forward, the sensor at the bottom centre, in a
/// view of half-width `reach` (the same for every frame of one render, so that frames
/// compare). Points coloured by outcome against the labels; unlabelled frames by
/// prediction, with an arrow for each point's compensated radial velocity.
pub fn bev(b: &BevFrame, reach: f64) -> Result<Picture> {
    let f = b.frame;
    let truth = b.truth.map_or(String::new(), |t| format!(", true {t:.2} m/s"));
    let iou = frame_iou(b).map_or(String::new(), |v| format!(" · moving IoU {v:.2}"));
    let title = format!("frame {:06} · ego speed predicted {:.2} m/s{truth}{iou}", f.number, b.predicted);
    Picture::draw(BEV_SIZE.0, BEV_SIZE.1, |root| {
        let (plot, side) = root.split_horizontally(BEV_SIZE.0 - LEGEND_WIDTH);
        let view = ((-reach, reach), (-0.05 * reach, 1.95 * reach));
        let mut chart = xy_chart(&plot, &title, view, ("x (m, right)", "y (m, forward)"), &tick)?;
        if f.labels.is_none() {
            drawn(chart.draw_series(f.points.iter().zip(b.compensated_v).map(|(p, v)| arrow(p, *v as f64))))?;
        }
        drawn(
            chart.draw_series(
                f.points
                    .iter()
                    .enumerate()
                    .map(|(i, p)| Circle::new((p[0] as f64, p[1] as f64), 3, outcome(b, i).filled())),
            ),
        )?;
        drawn(chart.draw_series([TriangleMarker::new((0.0, 0.0), 8, BLACK.filled())]))?;
        let notes = vec![format!("{} points", f.points.len()), "▲ the sensor".to_string()];
        if f.labels.is_some() {
            let entries = [
                ("moving, found (TP)", Key::Dot(MOVING)),
                ("static, found (TN)", Key::Dot(STATIC)),
                ("static, called moving (FP)", Key::Dot(FALSE_MOVING)),
                ("moving, missed (FN)", Key::Dot(FALSE_STATIC)),
            ];
            legend(&side, "points against the labels", &entries, &notes)
        } else {
            let entries = [
                ("predicted moving", Key::Dot(MOVING)),
                ("predicted static", Key::Dot(STATIC)),
                ("compensated Doppler", Key::Line(ORANGE)),
            ];
            let mut notes = notes;
            notes.insert(0, "arrow scale: 1 m/s draws 1 m".into());
            legend(&side, "no labels: predictions", &entries, &notes)
        }
    })
}

/// A point's compensated radial velocity as an arrow along its line of sight (1 m/s draws
/// 1 m), with a head at its tip.
fn arrow(p: &[f32; 4], v: f64) -> PathElement<(f64, f64)> {
    let (x, y) = (p[0] as f64, p[1] as f64);
    let n = x.hypot(y).max(1e-6);
    let (ux, uy) = (x / n * v, y / n * v);
    let tip = (x + ux, y + uy);
    let len = v.abs().max(1e-6);
    let head = 0.3f64.min(0.4 * len);
    let (bx, by) = (-ux / len * head, -uy / len * head);
    // The two barbs: the shaft's reverse turned by ±0.5 rad.
    let (c, s) = (0.5f64.cos(), 0.5f64.sin());
    let left = (tip.0 + c * bx - s * by, tip.1 + s * bx + c * by);
    let right = (tip.0 + c * bx + s * by, tip.1 - s * bx + c * by);
    PathElement::new(vec![(x, y), tip, left, tip, right], ORANGE.stroke_width(1))
}

/// A frame of the speed plot: its number, the predicted speed and its σ (NaN where the
/// head gives none), the true speed (NaN where unknown), RANSAC's, and its category.
#[derive(Debug, Clone, Copy)]
pub struct SpeedPoint {
    pub frame: u32,
    pub predicted: f64,
    pub sigma: f64,
    pub truth: f64,
    pub ransac: f64,
    pub category: Option<Category>,
}

/// The ego speed over a split: prediction with its ±σ band, ground truth and RANSAC, over
/// the frames shaded by category.
pub fn speed_plot(rows: &[SpeedPoint], title: &str) -> Result<Picture> {
    let x = range(rows.iter().map(|r| r.frame as f64), 0.01);
    let y = range(rows.iter().flat_map(|r| [r.predicted, r.truth, r.ransac]), 0.08);
    Picture::draw(PLOT_SIZE.0, PLOT_SIZE.1, |root| {
        let (plot, side) = root.split_horizontally(PLOT_SIZE.0 - LEGEND_WIDTH);
        let mut chart = xy_chart(&plot, title, (x, y), ("frame", "forward speed (m/s)"), &whole)?;
        let shade = |c: Category| match c {
            Category::MovingDominated => Some(MOVING.mix(0.12)),
            Category::Sparse => Some(FALSE_STATIC.mix(0.12)),
            Category::Normal => None,
        };
        drawn(chart.draw_series(rows.iter().filter_map(|r| {
            let c = shade(r.category?)?;
            let f = r.frame as f64;
            Some(Rectangle::new([(f - 0.5, y.0), (f + 0.5, y.1)], c.filled()))
        })))?;
        drawn(chart.draw_series(rows.iter().filter(|r| r.sigma.is_finite()).map(|r| {
            let f = r.frame as f64;
            Rectangle::new(
                [(f - 0.5, r.predicted - r.sigma), (f + 0.5, r.predicted + r.sigma)],
                MOVING.mix(0.25).filled(),
            )
        })))?;
        // One line per run of consecutive frames: no line across the frames of other splits.
        let mut runs: Vec<&[SpeedPoint]> = Vec::new();
        let mut start = 0;
        for i in 1..=rows.len() {
            if i == rows.len() || rows[i].frame != rows[i - 1].frame + 1 {
                runs.push(&rows[start..i]);
                start = i;
            }
        }
        for (get, style) in [
            (&(|r: &SpeedPoint| r.truth) as &dyn Fn(&SpeedPoint) -> f64, STATIC.stroke_width(3)),
            (&|r: &SpeedPoint| r.ransac, FALSE_STATIC.stroke_width(1)),
            (&|r: &SpeedPoint| r.predicted, MOVING.stroke_width(2)),
        ] {
            for run in &runs {
                let pts: Vec<(f64, f64)> =
                    run.iter().map(|r| (r.frame as f64, get(r))).filter(|p| p.1.is_finite()).collect();
                drawn(chart.draw_series(LineSeries::new(pts, style)))?;
            }
        }
        let mut entries = vec![
            ("predicted", Key::Line(MOVING)),
            ("ground truth", Key::Line(STATIC)),
            ("RANSAC (paper protocol)", Key::Line(FALSE_STATIC)),
        ];
        if rows.iter().any(|r| r.sigma.is_finite()) {
            entries.push(("predicted ± σ", Key::Band(MOVING.mix(0.25))));
        }
        if rows.iter().any(|r| r.category.is_some()) {
            entries.push(("moving-dominated frames", Key::Band(MOVING.mix(0.12))));
            entries.push(("sparse frames", Key::Band(FALSE_STATIC.mix(0.12))));
        }
        legend(&side, "", &entries, &[format!("{} frames", rows.len())])
    })
}

/// One panel of the curves: a metric of a stage over its epochs, and which epoch was best.
struct Panel {
    task: Task,
    key: Metric,
    title: &'static str,
}

const PANELS: [Panel; 4] = [
    Panel { task: Task::Eve, key: Metric::TrainLoss, title: "EVE training loss" },
    Panel { task: Task::Eve, key: Metric::ValMae, title: "EVE validation MAE (m/s)" },
    Panel { task: Task::Mos, key: Metric::TrainLoss, title: "MOS training loss" },
    Panel { task: Task::Mos, key: Metric::ValMiou, title: "MOS validation mIoU" },
];

/// Four panels from the stages' epoch records (EVE loss and validation MAE, MOS loss and
/// validation mIoU), epochs counted from 1 on integer ticks, each point marked, and ringed
/// the epoch each stage kept (`kept`: EVE's and MOS's, counted from 1).
pub fn curves(records: &[EpochRecord], kept: [Option<i64>; 2]) -> Result<Picture> {
    Picture::draw(CURVES_SIZE.0, CURVES_SIZE.1, |root| {
        let (plots, side) = root.split_horizontally(CURVES_SIZE.0 - LEGEND_WIDTH);
        for (panel, area) in PANELS.iter().zip(plots.split_evenly((2, 2))) {
            let pts: Vec<(i64, f64)> = records
                .iter()
                .filter(|r| r.stage == panel.task)
                .filter_map(|r| r.values.get(&panel.key).filter(|v| v.is_finite()).map(|v| (r.epoch + 1, *v)))
                .collect();
            let last = pts.iter().map(|p| p.0).max().unwrap_or(1);
            let y = range(pts.iter().map(|p| p.1), 0.12);
            let mut chart = drawn(
                ChartBuilder::on(&area)
                    .caption(panel.title, font(16))
                    .margin(12)
                    .x_label_area_size(40)
                    .y_label_area_size(60)
                    .build_cartesian_2d(0..last + 1, y.0..y.1),
            )?;
            drawn(
                chart
                    .configure_mesh()
                    .x_desc("epoch")
                    .axis_desc_style(font(14))
                    .label_style(font(12))
                    .x_labels((last as usize + 2).min(12))
                    .x_label_formatter(&|e| if (1..=last).contains(e) { e.to_string() } else { String::new() })
                    .y_label_formatter(&tick)
                    .light_line_style(FAINT)
                    .draw(),
            )?;
            let colour = if panel.task == Task::Eve { FALSE_STATIC } else { MOVING };
            drawn(chart.draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2))))?;
            drawn(chart.draw_series(pts.iter().map(|p| Circle::new(*p, 4, colour.filled()))))?;
            let kept = kept[(panel.task == Task::Mos) as usize];
            if let Some(best) = kept.and_then(|e| pts.iter().find(|p| p.0 == e)) {
                drawn(chart.draw_series([Circle::new(*best, 9, BLACK.stroke_width(2))]))?;
            }
        }
        let entries =
            [("EVE", Key::Line(FALSE_STATIC)), ("MOS", Key::Line(MOVING)), ("best epoch (kept)", Key::Ring(BLACK))];
        legend(&side, "training curves", &entries, &["epochs count from 1".into()])
    })
}

/// Every frame of the test split that has the history MOS needs, in order.
pub fn test_frames(s: &Session) -> Vec<u32> {
    let test = s.data().split(Split::Test);
    let in_test = |k: u32| test.contains(&k).then(|| &s.data().frames[&k]);
    test.iter()
        .copied()
        .filter(|t| history(&s.data().frames[t], s.cfg().data.frame_interval, in_test).is_ok())
        .collect()
}

/// Frames of the test split that have the history MOS needs, a few spread over it.
fn default_frames(s: &Session) -> Vec<u32> {
    let ok = test_frames(s);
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
    let out = out.map_or_else(|| s.run().root.join("pictures"), Path::to_path_buf);
    crate::fsutil::ensure_outside(&out, &s.data().root, "render")?;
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
        bail!("nothing to render in {}", s.run().root.display());
    }
    Ok(written.into_iter().map(|(p, _)| p).collect())
}

/// A frame with what the networks say of it, for a bird's-eye view.
pub struct View<'a> {
    pub frame: &'a Frame,
    pub moving_prob: Vec<f32>,
    pub compensated_v: Vec<f32>,
    pub speed: f32,
}

impl View<'_> {
    pub fn as_bev(&self) -> BevFrame<'_> {
        BevFrame {
            frame: self.frame,
            moving_prob: &self.moving_prob,
            compensated_v: &self.compensated_v,
            predicted: self.speed,
            truth: self.frame.ego_speed,
        }
    }
}

/// Frame `n` through the networks, from frames t − a and t − 2a of the dataset.
pub fn predict_view<'a>(s: &'a Session, predictor: &Predictor, n: u32) -> Result<View<'a>> {
    let cur = s.data().frames.get(&n).with_context(|| format!("frame {n} is not in the dataset"))?;
    let (prev, older) =
        history(cur, s.cfg().data.frame_interval, |k| s.data().frames.get(&k)).map_err(anyhow::Error::msg)?;
    let (estimate, moving_prob) = predictor.frame((cur, prev, older), s.cfg().seed as u64, &mut Default::default());
    let compensated_v = s.cfg().data.doppler.compensated(&cur.points, estimate.speed);
    Ok(View { frame: cur, moving_prob, compensated_v, speed: estimate.speed })
}

/// Renders every picture into `out`, recording each path written and whether it is new.
fn render_into(s: &Session, frames: &[u32], out: &Path, written: &mut Vec<(PathBuf, bool)>) -> Result<()> {
    // Each picture also goes to the run's TensorBoard, under `pictures/<name>`, where the
    // run folder can be written (pictures may go elsewhere with --out).
    let mut board = crate::run::board::Board::open(s.run()).ok();
    let mut save = |c: Picture, name: &str| -> Result<()> {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let path = out.join(name);
        let added = !path.exists();
        c.save(&path)?;
        written.push((path.clone(), added));
        let png = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
        if let Some(b) = board.as_mut() {
            b.image(&format!("pictures/{}", name.trim_end_matches(".png")), png, (c.width, c.height), 0);
        }
        Ok(())
    };
    let net = Deployable::from_run(s.cfg(), s.run(), s.cfg().model.neighbours, s.device())?;
    let predictor = Predictor::new(&net, s.cfg(), s.device(), 2);
    let get = |k: u32| s.data().frames.get(&k).with_context(|| format!("frame {k} is not in the dataset"));
    let views = frames.iter().map(|&n| predict_view(s, &predictor, n)).collect::<Result<Vec<_>>>()?;
    // One view size for all the frames, so that they compare.
    let view = views.iter().map(|v| reach(v.frame)).fold(10.0, f64::max);
    for v in &views {
        save(bev(&v.as_bev(), view)?, &format!("bev_{:06}.png", v.frame.number))?;
    }

    // The velocity pass's predictions of this data (other data than the run's has its own
    // folder, which `compensate` makes).
    let pred = s.checked_velocity_dir()?.join("predictions.csv");
    if pred.exists() {
        let text = std::fs::read_to_string(&pred)?;
        let b = &s.cfg().baselines;
        let mut rows = Vec::new();
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            if f.len() < 5 || f[1] != "test" {
                continue;
            }
            let n: u32 = f[0].parse()?;
            let frame = get(n)?;
            let pts = s.cfg().data.doppler.xy_plane_points(&frame.points);
            let ransac = ransac_ego_velocity(&pts, b.ransac_threshold, b.ransac_iterations, n as u64)
                .map_or(f64::NAN, |r| r.forward_speed());
            rows.push(SpeedPoint {
                frame: n,
                predicted: f[3].parse()?,
                sigma: f.get(5).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN),
                truth: f[4].parse().unwrap_or(f64::NAN),
                ransac,
                category: s.data().categories.get(&n).copied(),
            });
        }
        if !rows.is_empty() {
            save(speed_plot(&rows, "ego speed over the test split")?, "speed.png")?;
        }
    }

    // The stages' own histories, which metrics.jsonl is written from.
    let states = [Task::Eve, Task::Mos].map(|t| s.run().state(t)).into_iter().collect::<Result<Vec<_>>>()?;
    let records: Vec<EpochRecord> = states.iter().flatten().flat_map(|st| st.history.iter().cloned()).collect();
    if !records.is_empty() {
        // The trainer's own choice, not a second rule that could disagree with it on ties.
        let kept = [0, 1].map(|i| states[i].as_ref().and_then(|st| st.best_epoch).map(|e| e + 1));
        save(curves(&records, kept)?, "curves.png")?;
    }
    Ok(())
}

/// `radarmoseve render`: a run's pictures (bird's-eye views, ego speed over the test
/// split, training curves), and with `--video` an animation.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[arg(long)]
    run: PathBuf,
    /// Frame numbers to draw (default: three test frames).
    #[arg(long, value_delimiter = ',')]
    frames: Option<Vec<u32>>,
    /// Where to write the PNGs (default: <run>/pictures).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace existing pictures.
    #[arg(long)]
    force: bool,
    /// Also write `sequence.gif`: the bird's-eye view of every frame of `--frames`, or
    /// of every test frame with its history, at 10 frames a second.
    #[arg(long)]
    video: bool,
    /// Overrides of the run's config, such as `data_path=...`.
    overrides: Vec<String>,
}

impl Args {
    pub fn run(self) -> Result<()> {
        let s = Session::existing(&self.run, &self.overrides)?;
        if self.video {
            let path = self.out.clone().unwrap_or_else(|| s.run().root.join("pictures")).join("sequence.gif");
            let range = self.frames.clone().unwrap_or_else(|| test_frames(&s));
            let n = video::video(&s, &range, &path, self.force)?;
            println!("wrote {} ({n} frames)", path.display());
        }
        render_run(&s, self.frames, self.out.as_deref(), self.force)?
            .iter()
            .for_each(|p| println!("wrote {}", p.display()));
        Ok(())
    }
}
