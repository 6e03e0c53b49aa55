//! `radarmoseve infer`: ego speed and a moving probability per point for every frame of a
//! recorded sequence. `stream` (the default) runs the frames in order through the
//! streaming `Stream`, as a robot would: one sample of `num_point` points per frame, each
//! input point labelled by its nearest sampled point. `frames` covers every point of a frame
//! through the whole-frame `Predictor`, several predictions per point.

use crate::data::bag::{self, msgs::Header, output::OutBag, output::Points};
use crate::data::source::{self, ReadOptions, SourceFormat};
use crate::data::Frame;
use crate::egomotion::ransac_adaptive;
use crate::predict::{
    history, Deployable, EgoEstimate, Estimates, Flag, Limits, Predictor, Stream, Trust, DEFAULT_VOTES,
};
use crate::run::RunDir;
use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How `infer` predicts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InferMode {
    /// Every point of every frame, each predicted `votes` times or more.
    Frames { votes: usize },
    /// One frame at a time, each frame sampled and encoded once; every point takes the
    /// prediction of its nearest sampled point.
    Stream,
}

impl InferMode {
    /// The stream, unless `--frames` asks for whole frames (`--votes`, default 3).
    pub fn from_flags(frames: bool, votes: Option<usize>) -> InferMode {
        if frames {
            InferMode::Frames { votes: votes.unwrap_or(DEFAULT_VOTES) }
        } else {
            InferMode::Stream
        }
    }
}

/// What `infer` did, for the caller and the tests.
#[derive(Debug, Clone)]
pub struct InferSummary {
    pub frames: usize,
    pub predicted: usize,
    pub without_history: usize,
    /// Predicted frames whose ego speed's σ exceeds the bound.
    pub flagged: usize,
    pub frames_per_s: f64,
    /// The frame interval a used, and where it came from.
    pub frame_interval: u32,
    pub interval_from: String,
}

/// The recording `infer` reads.
pub struct Input<'a> {
    pub path: &'a Path,
    pub format: SourceFormat,
    pub read: &'a ReadOptions,
}

/// One frame's result: its ego estimate and (point, moving probability) rows, or why there
/// is none.
type FrameResult = std::result::Result<(EgoEstimate, Vec<([f32; 4], f32)>), String>;

/// The columns of `summary.csv`.
const COLUMNS: [&str; 12] = [
    "frame",
    "points",
    "status",
    "predicted_speed",
    "sigma",
    "flagged",
    "flag",
    "moving_points",
    "ransac_speed",
    "true_speed",
    "predicted_lateral",
    "lateral_sigma",
];

/// Whether `out` names a bag rather than a folder.
pub fn writes_bag(out: &Path) -> bool {
    out.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

/// The frame interval: an override of `data.frame_interval` wins; a bag's rate gives the
/// frames in about 1 s (a = 10 at 10 Hz, as the paper's data); else the run's config.
fn frame_interval(cfg_value: u32, overrides: &[String], rate_hz: Option<f64>) -> (u32, String) {
    let set = overrides.iter().any(|o| o.trim_start().starts_with("data.frame_interval="));
    match rate_hz {
        Some(r) if !set => {
            ((r.round() as u32).max(1), format!("the recording rate of {r:.2} Hz (about 1 s of frames)"))
        }
        _ if set => (cfg_value, "the override data.frame_interval".into()),
        _ => (cfg_value, "the run's config".into()),
    }
}

/// Runs over the input and writes, into the new `out`, `frames/%06d.txt`, `summary.csv`
/// and `infer.yaml` (a folder), or the same results as a ROS 2 bag (`out` ending in
/// `.mcap`). A frame whose estimate breaks the `limits` (σ, or a jump from the last
/// trusted speed) is flagged in both, with the reason.
pub fn infer(
    run_dir: &Path,
    input: &Input,
    out: &Path,
    mode: InferMode,
    limits: Limits,
    overrides: &[String],
) -> Result<InferSummary> {
    crate::fsutil::ensure_outside(out, input.path, "infer")?;
    // Said before the models and frames load; the atomic write checks again at the end.
    crate::fsutil::ensure_new(out)?;
    let p = Prepared::open(run_dir, input, overrides)?;
    let (cfg, rec) = (&p.cfg, &p.rec);
    let choices = Choices { input, rec, a: cfg.data.frame_interval, interval_from: &p.interval_from, overrides };
    let mut job = p.job(mode, limits);
    if writes_bag(out) {
        let doppler = rec.meta.extra.get("doppler_field").and_then(|v| v.as_str()).unwrap_or(bag::DOPPLER_NAMES[0]);
        crate::fsutil::ensure_new(out)?;
        crate::fsutil::replace_atomic(out, |tmp| {
            let mut b = OutBag::create(tmp)?;
            let table = job.run(|f, outcome| {
                let Outcome::Predicted { estimate, rows, .. } = outcome else { return Ok(()) };
                let header = p.header(f);
                let points = rec.raw.get(&f.number).map_or(Points::Plain { doppler }, Points::Bag);
                b.frame(&header, points, rows, rec.mount.as_ref(), estimate)
            })?;
            b.finish(&[("summary.csv", "text/csv", table), ("infer.yaml", "application/yaml", choices.yaml(&job)?)])
        })?;
    } else {
        crate::fsutil::write_dir_atomic(out, false, |tmp| {
            let frames = tmp.join("frames");
            std::fs::create_dir_all(&frames)?;
            let table = job.run(|f, outcome| match outcome {
                Outcome::Predicted { estimate, flag, rows } => {
                    write_frame(&frames, f.number, estimate, flag, limits, rows)
                }
                Outcome::NoHistory(_) => Ok(()),
            })?;
            let write = |name: &str, bytes: &[u8]| {
                let path = tmp.join(name);
                std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))
            };
            write("summary.csv", &table)?;
            write("infer.yaml", &choices.yaml(&job)?)
        })?;
    }
    Ok(InferSummary {
        frames: rec.frames.len(),
        predicted: job.done.predicted,
        without_history: job.done.without_history,
        flagged: job.done.flagged,
        frames_per_s: job.done.predicted as f64 / job.done.secs.max(1e-9),
        frame_interval: cfg.data.frame_interval,
        interval_from: p.interval_from.clone(),
    })
}

/// A run's deployable networks and a recording, ready to predict: what `infer` and the
/// live view share.
pub(crate) struct Prepared {
    pub cfg: crate::config::Config,
    pub device: tch::Device,
    pub net: Deployable,
    pub rec: source::Recording,
    /// Where the frame interval (`cfg.data.frame_interval`) came from.
    pub interval_from: String,
}

impl Prepared {
    pub fn open(run_dir: &Path, input: &Input, overrides: &[String]) -> Result<Prepared> {
        let (run, mut cfg) = RunDir::open(run_dir, overrides)?;
        let device = crate::device::init_runtime(&cfg.runtime(), 0)?;
        let net = Deployable::from_run(&cfg, &run, cfg.model.neighbours, device)?;
        let rec = source::read(input.format, input.path, input.read)?;
        let (a, interval_from) = frame_interval(cfg.data.frame_interval, overrides, rec.rate_hz);
        cfg.data.frame_interval = a;
        Ok(Prepared { cfg, device, net, rec, interval_from })
    }

    pub fn job(&self, mode: InferMode, limits: Limits) -> Job<'_> {
        let (net, cfg, device, frames) = (&self.net, &self.cfg, self.device, &self.rec.frames[..]);
        Job { net, cfg, device, mode, limits, frames, done: Counts::default() }
    }

    /// A frame's stamp and frame id: the recording's own, else its number at the config's
    /// frame rate, in the frame "radar".
    pub fn header(&self, f: &Frame) -> Header {
        self.rec.headers.get(&f.number).cloned().unwrap_or_else(|| Header {
            stamp_ns: (f.number as f64 / self.cfg.data.frame_rate_hz * 1e9).round() as i64,
            frame_id: "radar".into(),
        })
    }
}

/// What became of one frame: its prediction, or why there is none.
pub(crate) enum Outcome<'a> {
    Predicted { estimate: &'a EgoEstimate, flag: Option<Flag>, rows: &'a [([f32; 4], f32)] },
    NoHistory(&'a str),
}

/// What `infer.yaml` records: the input, every choice made for it, and what was counted.
struct Choices<'a> {
    input: &'a Input<'a>,
    rec: &'a source::Recording,
    a: u32,
    interval_from: &'a str,
    overrides: &'a [String],
}

impl Choices<'_> {
    fn yaml(&self, job: &Job) -> Result<Vec<u8>> {
        let doc = serde_yaml::to_value(BTreeMap::from([
            ("data", serde_yaml::to_value(self.input.path.display().to_string())?),
            ("format", serde_yaml::to_value(self.input.format.name())?),
            ("frame_interval", serde_yaml::to_value(self.a)?),
            ("frame_interval_from", serde_yaml::to_value(self.interval_from)?),
            ("overrides", serde_yaml::to_value(self.overrides)?),
            ("source", serde_yaml::to_value(&self.rec.meta)?),
            ("frames", serde_yaml::to_value(self.rec.frames.len())?),
            ("predicted", serde_yaml::to_value(job.done.predicted)?),
            ("without_history", serde_yaml::to_value(job.done.without_history)?),
            ("flagged", serde_yaml::to_value(job.done.flagged)?),
            // σ in the tables and the bag's covariance is the 1σ; this times it is the σ
            // for 2σ and 3σ (the errors are heavy-tailed).
            ("sigma_tail", serde_yaml::to_value(job.net.sigma_tail())?),
        ]))?;
        Ok(serde_yaml::to_string(&doc)?.into_bytes())
    }
}

/// The frames, predicted one by one, with the counts and the per-frame table.
pub(crate) struct Job<'a> {
    net: &'a Deployable,
    cfg: &'a crate::config::Config,
    device: tch::Device,
    mode: InferMode,
    limits: Limits,
    frames: &'a [Frame],
    pub done: Counts,
}

/// What a job has done.
#[derive(Debug, Default)]
pub(crate) struct Counts {
    pub predicted: usize,
    pub without_history: usize,
    pub flagged: usize,
    pub secs: f64,
}

impl Job<'_> {
    /// Predicts every frame, hands each to `emit` as it is done, and returns
    /// `summary.csv`. Progress with an ETA goes to stderr every 10 s. An error of `emit`
    /// stops the job.
    pub fn run(&mut self, mut emit: impl FnMut(&Frame, Outcome) -> Result<()>) -> Result<Vec<u8>> {
        let (a, seed) = (self.cfg.data.frame_interval, self.cfg.seed as u64);
        let by_number: BTreeMap<u32, &Frame> = self.frames.iter().map(|f| (f.number, f)).collect();
        let ransac = self.cfg.baselines.full_frame_ransac();
        let mut csv = csv::Writer::from_writer(Vec::new());
        csv.write_record(COLUMNS)?;
        let mut trust = Trust::new(self.limits);
        let mut known = Estimates::new();
        let mut stream = Stream::new(self.net, self.cfg.num_point as usize, a as usize, self.device);
        let mut last: Option<u32> = None;
        let t0 = Instant::now();
        let bar = crate::progress::Progress::new("infer", self.frames.len(), "frames", true);
        for f in self.frames.iter() {
            let result = match self.mode {
                InferMode::Frames { votes } => {
                    let p = Predictor::new(self.net, self.cfg, self.device, votes);
                    whole_frame(&p, f, &by_number, a, seed, &mut known)
                }
                InferMode::Stream => {
                    // The stream pairs a frame with the one pushed a frames before it: a gap
                    // in the numbering starts it over.
                    if last.is_some_and(|n| n + 1 != f.number) {
                        stream.reset();
                    }
                    last = Some(f.number);
                    streamed(&mut stream, f, a)
                }
            };
            let ransac_speed =
                ransac_adaptive(&self.cfg.data.doppler.xy_plane_points(&f.points), &ransac, seed ^ f.number as u64)
                    .map_or(String::new(), |fit| format!("{:.4}", fit.forward_speed()));
            let truth = f.ego_speed.map_or(String::new(), |s| format!("{s:.4}"));
            let (count, number) = (f.points.len().to_string(), f.number.to_string());
            match result {
                Err(why) => {
                    emit(f, Outcome::NoHistory(&why))?;
                    self.done.without_history += 1;
                    csv.write_record([&number, &count, &why, "", "", "", "", "", &ransac_speed, &truth, "", ""])?;
                }
                Ok((estimate, rows)) => {
                    let flag = trust.check(f.number, &estimate);
                    emit(f, Outcome::Predicted { estimate: &estimate, flag, rows: &rows })?;
                    let moving = rows.iter().filter(|(_, p)| *p > 0.5).count();
                    let sigma = estimate.sigma.map_or(String::new(), |s| format!("{s:.4}"));
                    let flagged = (flag.is_some() as u8).to_string();
                    let speed = format!("{:.4}", estimate.speed);
                    let lateral = estimate.lateral.map_or(String::new(), |l| format!("{l:.4}"));
                    let lateral_sigma = estimate.lateral_sigma.map_or(String::new(), |s| format!("{s:.4}"));
                    let flag = flag.map_or("", Flag::name);
                    csv.write_record([
                        &number,
                        &count,
                        "ok",
                        &speed,
                        &sigma,
                        &flagged,
                        flag,
                        &moving.to_string(),
                        &ransac_speed,
                        &truth,
                        &lateral,
                        &lateral_sigma,
                    ])?;
                    self.done.flagged += !flag.is_empty() as usize;
                    self.done.predicted += 1;
                }
            }
            bar.advance();
        }
        self.done.secs = t0.elapsed().as_secs_f64();
        csv.into_inner().map_err(|e| anyhow::anyhow!("summary.csv: {}", e.error()))
    }
}

/// `frames/%06d.txt` of one frame: its estimate in the header, then every point with its
/// moving probability and label.
fn write_frame(
    dir: &Path,
    number: u32,
    estimate: &EgoEstimate,
    flag: Option<Flag>,
    limits: Limits,
    rows: &[([f32; 4], f32)],
) -> Result<()> {
    let sigma = estimate.sigma.map_or(String::new(), |s| format!(" ± {s:.4}"));
    let uncertainty = match flag {
        Some(Flag::Sigma) => format!("{sigma} (σ above {} m/s: flagged)", limits.max_sigma),
        Some(Flag::Jump) => {
            format!("{sigma} (more than {} m/s per frame from the last trusted speed: flagged)", limits.max_step)
        }
        None => sigma,
    };
    let mut text = format!(
        "# frame {number:06}: predicted ego speed {:.4}{uncertainty} m/s; columns x y z v p_moving label\n",
        estimate.speed
    );
    for (pt, pr) in rows {
        let label = (*pr > 0.5) as u8;
        let _ = writeln!(text, "{:.4} {:.4} {:.4} {:.4} {pr:.4} {label}", pt[0], pt[1], pt[2], pt[3]);
    }
    let path = dir.join(format!("{number:06}.txt"));
    std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
}

/// Every point of `f`, from frames t − a and t − 2a of the recording.
fn whole_frame(
    p: &Predictor,
    f: &Frame,
    by_number: &BTreeMap<u32, &Frame>,
    a: u32,
    seed: u64,
    known: &mut Estimates,
) -> FrameResult {
    let (prev, older) = history(f, a, |k| by_number.get(&k).copied())?;
    let (estimate, prob) = p.frame((f, prev, older), seed, known);
    Ok((estimate, f.points.iter().copied().zip(prob).collect()))
}

/// Every point of `f` from the stream, once it has 2a frames of history: the networks see
/// the frame's one sample, and each point takes its probability from it (`StreamOutput::frame_moving`).
fn streamed(stream: &mut Stream, f: &Frame, a: u32) -> FrameResult {
    let out = stream.push(f);
    let (Some(speed), Some(moving)) = (out.speed, out.frame_moving) else {
        return Err(format!("no history (the stream needs the {} consecutive frames before it, with points)", 2 * a));
    };
    let estimate = EgoEstimate { speed, sigma: out.sigma, lateral: out.lateral, lateral_sigma: out.lateral_sigma };
    Ok((estimate, f.points.iter().copied().zip(moving).collect()))
}

/// `radarmoseve infer`: ego speed and a moving probability for every point of every frame
/// of a sequence.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    from: RunAndData,
    /// A new folder for frames/*.txt and summary.csv, or a new `.mcap` bag with the
    /// clouds, moving probabilities and ego velocity (the table attached).
    #[arg(long)]
    out: PathBuf,
    /// Every point of every frame through whole-frame chunks, several predictions per
    /// point (`--votes`), instead of the stream: slower, and labels every point from
    /// its own neighbourhood.
    #[arg(long, conflicts_with = "stream")]
    frames: bool,
    /// Predictions per point with `--frames` (each a different resampling; default 3).
    #[arg(long, requires = "frames", value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    votes: Option<usize>,
    /// One frame at a time, as a robot sees them (the default): each frame sampled once
    /// (num_point points) and encoded once per network; every point takes the
    /// prediction of its nearest sampled point, with its own threshold under the residual
    /// MOS head.
    #[arg(long)]
    stream: bool,
    #[command(flatten)]
    limits: LimitArgs,
    /// Overrides of the run's config for this data, such as `data.frame_interval=13`
    /// (default for a bag: a frame interval of about 1 s at its rate) or `num_point=256`.
    overrides: Vec<String>,
}

/// The run and the recording that `infer` and `view` read.
#[derive(clap::Args, Debug)]
pub struct RunAndData {
    /// The run folder whose best models (and learned selection, where it has one) predict.
    #[arg(long)]
    pub run: PathBuf,
    /// The recording: a dataset folder, another dataset's layout (`--format`), or a ROS 2
    /// bag (`--format mcap`).
    #[arg(long)]
    pub data: PathBuf,
    /// How `--data` is laid out.
    #[arg(long, value_enum, default_value = "moseve")]
    pub format: SourceFormat,
    #[command(flatten)]
    pub read: ReadOptions,
}

impl RunAndData {
    pub fn input(&self) -> Input<'_> {
        Input { path: &self.data, format: self.format, read: &self.read }
    }
}

/// When a frame's ego estimate is flagged as not to be trusted.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct LimitArgs {
    /// Flag frames whose ego speed's σ exceeds this (m/s; the Doppler-fit head gives
    /// a σ, the paper's head none).
    #[arg(long, default_value_t = 1.0, value_parser = positive_speed)]
    max_sigma: f32,
    /// Flag frames whose speed differs from the last trusted frame's by more than this
    /// per frame (m/s; beyond 2σ): 1 is 10 m/s² at 10 Hz. It is what flags a frame
    /// whose points all move with the sensor, which looks like standing still.
    #[arg(long, default_value_t = 1.0, value_parser = positive_speed)]
    max_speed_step: f32,
}

impl LimitArgs {
    pub fn limits(self) -> Limits {
        Limits { max_sigma: self.max_sigma, max_step: self.max_speed_step }
    }
}

/// A positive, finite speed in m/s.
fn positive_speed(text: &str) -> std::result::Result<f32, String> {
    let v: f32 = text.parse().map_err(|e| format!("{text:?}: {e}"))?;
    if v > 0.0 && v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{text}: must be a positive speed in m/s"))
    }
}

impl Args {
    pub fn run(self) -> Result<()> {
        let input = self.from.input();
        let limits = self.limits.limits();
        let mode = InferMode::from_flags(self.frames, self.votes);
        let s = infer(&self.from.run, &input, &self.out, mode, limits, &self.overrides)?;
        println!(
            "infer: {} frames, {} predicted, {} without enough history (frames t-a and t-2a, a = {} from {}), {} flagged (σ above {} m/s, or a speed change above {} m/s per frame), {:.2} frames/s; wrote {}",
            s.frames,
            s.predicted,
            s.without_history,
            s.frame_interval,
            s.interval_from,
            s.flagged,
            limits.max_sigma,
            limits.max_step,
            s.frames_per_s,
            self.out.display()
        );
        Ok(())
    }
}
