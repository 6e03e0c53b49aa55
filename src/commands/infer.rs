//! `radarmoseve infer`: ego speed and a moving probability per point for every frame of a
//! recorded sequence. `stream` (the default) runs the frames in order through the
//! streaming `Stream`, as a robot would: one sample of `num_point` points per frame, each
//! input point labelled by its nearest sampled point. `frames` covers every point of a frame
//! through the whole-frame `Predictor`, several predictions per point.

use crate::data::source::{self, SourceFormat};
use crate::data::{vod, Frame};
use crate::predict::{Deployable, EgoEstimate, Estimates, Flag, Limits, Predictor, Stream, Trust};
use crate::run::RunDir;
use anyhow::Result;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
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
            InferMode::Frames { votes: votes.unwrap_or(3) }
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
}

/// One frame's result: its ego estimate and (point, moving probability) rows, or why there
/// is none.
type FrameResult = std::result::Result<(EgoEstimate, Vec<([f32; 4], f32)>), String>;

/// Runs over `src` and writes `frames/%06d.txt` and `summary.csv` into the new folder `out`.
/// A frame whose estimate breaks the `limits` (σ, or a jump from the last trusted speed)
/// is flagged in both, with the reason.
pub fn infer(
    run_dir: &Path,
    src: &Path,
    format: SourceFormat,
    out: &Path,
    mode: InferMode,
    limits: Limits,
) -> Result<InferSummary> {
    crate::fsutil::ensure_outside(out, src, "infer")?;
    // Said before the models and frames load; write_dir_atomic checks again at the end.
    crate::fsutil::ensure_new(out)?;
    let (run, cfg) = RunDir::open(run_dir, &[])?;
    let device = crate::device::init_runtime(&cfg.runtime(), 0)?;
    let net = Deployable::from_run(&cfg, &run, cfg.model.neighbours, device)?;
    let frames = source::read(format, src, &vod::VodOptions::default())?.frames;
    let by_number: BTreeMap<u32, &Frame> = frames.iter().map(|f| (f.number, f)).collect();
    let a = cfg.data.frame_interval;
    let seed = cfg.seed as u64;
    let (mut predicted, mut without_history, mut flagged) = (0, 0, 0);
    let mut secs = 0.0;
    crate::fsutil::write_dir_atomic(out, false, |tmp| {
        std::fs::create_dir_all(tmp.join("frames"))?;
        let mut csv = String::from("frame,points,status,predicted_speed,sigma,flagged,flag,moving_points,true_speed\n");
        let mut trust = Trust::new(limits);
        let mut known = Estimates::new();
        let mut stream = Stream::new(&net, cfg.num_point as usize, a as usize, seed, device);
        let mut last: Option<u32> = None;
        let t0 = Instant::now();
        for f in &frames {
            let result = match mode {
                InferMode::Frames { votes } => {
                    let p = Predictor::new(&net, &cfg, device, votes);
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
            let truth = f.ego_speed.map_or(String::new(), |s| format!("{s:.4}"));
            let (estimate, rows) = match result {
                Ok(r) => r,
                Err(why) => {
                    without_history += 1;
                    let _ = writeln!(csv, "{},{},{why},,,,,,{truth}", f.number, f.points.len());
                    continue;
                }
            };
            let flag = trust.check(f.number, &estimate);
            let moving = write_frame(&tmp.join("frames"), f.number, &estimate, flag, &limits, &rows)?;
            let sigma = estimate.sigma.map_or(String::new(), |s| format!("{s:.4}"));
            let _ = writeln!(
                csv,
                "{},{},ok,{:.4},{sigma},{},{},{moving},{truth}",
                f.number,
                rows.len(),
                estimate.speed,
                flag.is_some() as u8,
                flag.map_or("", Flag::name)
            );
            flagged += flag.is_some() as usize;
            predicted += 1;
        }
        secs = t0.elapsed().as_secs_f64();
        std::fs::write(tmp.join("summary.csv"), csv)?;
        Ok(())
    })?;
    Ok(InferSummary {
        frames: frames.len(),
        predicted,
        without_history,
        flagged,
        frames_per_s: predicted as f64 / secs.max(1e-9),
    })
}

/// `frames/%06d.txt` of one frame: its estimate in the header, then every point with its
/// moving probability and label; returns the number of moving points.
fn write_frame(
    dir: &Path,
    number: u32,
    estimate: &EgoEstimate,
    flag: Option<Flag>,
    limits: &Limits,
    rows: &[([f32; 4], f32)],
) -> Result<usize> {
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
    let mut moving = 0;
    for (pt, pr) in rows {
        let label = (*pr > 0.5) as u8;
        moving += label as usize;
        let _ = writeln!(text, "{:.4} {:.4} {:.4} {:.4} {pr:.4} {label}", pt[0], pt[1], pt[2], pt[3]);
    }
    std::fs::write(dir.join(format!("{number:06}.txt")), text)?;
    Ok(moving)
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
    let history =
        f.number.checked_sub(a).and_then(|p1| Some((by_number.get(&p1)?, by_number.get(&p1.checked_sub(a)?)?)));
    // Every frame involved must have points to resample.
    let usable = |(p, o): &(&&Frame, &&Frame)| !f.points.is_empty() && !p.points.is_empty() && !o.points.is_empty();
    let Some((prev, older)) = history.filter(usable) else {
        return Err(format!("no history (needs frames t-{a} and t-{} with points)", 2 * a));
    };
    let (estimate, prob) = p.frame((f, prev, older), seed, known);
    Ok((estimate, f.points.iter().copied().zip(prob).collect()))
}

/// Every point of `f` from the stream, once it has 2a frames of history: the networks see
/// the frame's one sample, and each input point takes the moving probability of the
/// nearest sampled point (its own where it was sampled).
fn streamed(stream: &mut Stream, f: &Frame, a: u32) -> FrameResult {
    let out = stream.push(f);
    let (Some(speed), Some(moving)) = (out.speed, out.moving) else {
        return Err(format!("no history (the stream needs the {} consecutive frames before it, with points)", 2 * a));
    };
    let xyz = |t: &tch::Tensor| t.narrow(1, 0, 3).unsqueeze(0);
    let points = crate::points::points_to_tensor(&f.points);
    let nearest = crate::neighbours::square_distance(&xyz(&points), &xyz(&out.sample)).argmin(-1, false);
    let nearest = Vec::<i64>::try_from(nearest.flatten(0, -1)).expect("int64 indices");
    let estimate = EgoEstimate { speed, sigma: out.sigma };
    Ok((estimate, f.points.iter().zip(nearest).map(|(p, j)| (*p, moving[j as usize])).collect()))
}

/// `radarmoseve infer`: runs `infer` and says what it did.
pub fn command(
    run: &std::path::Path,
    data: &std::path::Path,
    format: crate::data::source::SourceFormat,
    out: &std::path::Path,
    mode: InferMode,
    limits: Limits,
) -> Result<()> {
    let s = infer(run, data, format, out, mode, limits)?;
    println!(
        "infer: {} frames, {} predicted, {} without enough history (the first frames), {} flagged (σ above {} m/s, or a speed change above {} m/s per frame), {:.2} frames/s; wrote {}",
        s.frames,
        s.predicted,
        s.without_history,
        s.flagged,
        limits.max_sigma,
        limits.max_step,
        s.frames_per_s,
        out.display()
    );
    Ok(())
}
