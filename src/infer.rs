//! `radarmoseve infer`: ego speed and a moving probability for every point of every frame
//! of a recorded sequence.
//!
//! The networks see `num_point` points per frame. To cover every input point, frame t is
//! cut into chunks of `num_point` points from a random permutation (the last chunk filled
//! up with random points of the frame), and each chunk goes through MOS with a fresh
//! resample of frame t − a. This is repeated `votes` times with new permutations, and each
//! point's moving probability is the mean over all the chunks it appeared in: every point
//! gets at least `votes` predictions. The ego speed of a frame is the mean of `votes` EVE
//! predictions on independent resamples of (t, t − a).

use crate::cli::SourceFormat;
use crate::compensation::{compensate, to_xy_plane};
use crate::config::Config;
use crate::data::{moseve, nuscenes, points_to_tensor, tj4d, vod, Frame};
use crate::export::Deployable;
use crate::rng::Rng;
use crate::train::run::RunDir;
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;
use tch::{Device, Kind, Tensor};

/// What `infer` did, for the caller and the tests.
#[derive(Debug, Clone)]
pub struct InferSummary {
    pub frames: usize,
    pub predicted: usize,
    pub without_history: usize,
    pub frames_per_s: f64,
}

/// Reads any supported source as frames ordered by number.
pub fn read_frames(format: SourceFormat, src: &Path) -> Result<Vec<Frame>> {
    let mut frames = match format {
        SourceFormat::Moseve => moseve::read(src)?.frames.into_values().collect(),
        SourceFormat::Vod => vod::read(src, &vod::VodOptions::default())?.into_iter().map(|f| f.frame).collect(),
        SourceFormat::Tj4d => tj4d::read(src)?,
        SourceFormat::Nuscenes => nuscenes::read(src)?.into_iter().map(|s| s.frame).collect(),
    };
    frames.sort_by_key(|f: &Frame| f.number);
    Ok(frames)
}

/// `n` points of `frame` drawn uniformly with replacement.
fn resample(frame: &Frame, n: usize, rng: &mut Rng) -> Tensor {
    let rows: Vec<[f32; 4]> = (0..n).map(|_| frame.points[rng.below(frame.points.len())]).collect();
    points_to_tensor(&rows)
}

/// Whole-frame predictions from a run's networks.
pub struct Predictor<'a> {
    net: &'a Deployable,
    n: usize,
    votes: usize,
    batch: usize,
    device: Device,
}

impl<'a> Predictor<'a> {
    pub fn new(net: &'a Deployable, cfg: &Config, device: Device, votes: usize) -> Self {
        Predictor { net, n: cfg.num_point as usize, votes: votes.max(1), batch: cfg.batch_size.max(1) as usize, device }
    }

    /// The ego speed of `cur` and the moving probability of each of its points, from the
    /// frames t − a (`prev`) and t − 2a (`older`). Repeatable for a given `seed`. Speeds
    /// already predicted go in `speeds` and come out of it, so that each frame's speed is
    /// computed once and compensates it identically as current and as previous frame.
    pub fn frame(
        &self,
        (cur, prev, older): (&Frame, &Frame, &Frame),
        seed: u64,
        speeds: &mut BTreeMap<u32, f32>,
    ) -> (f32, Vec<f32>) {
        tch::no_grad(|| {
            let mut speed_of =
                |f: &Frame, before: &Frame| *speeds.entry(f.number).or_insert_with(|| self.speed(f, before, seed));
            let (s0, s1) = (speed_of(cur, prev), speed_of(prev, older));
            let mut rng = Rng::derive(seed, &[cur.number as u64, 2]);
            (s0, self.moving(cur, prev, (s0, s1), &mut rng))
        })
    }

    /// Mean EVE speed of `votes` resamples of (current, previous): a function of the frame
    /// and the seed alone.
    fn speed(&self, cur: &Frame, prev: &Frame, seed: u64) -> f32 {
        let mut rng = Rng::derive(seed, &[cur.number as u64, 1]);
        let x1 = Tensor::stack(&(0..self.votes).map(|_| resample(cur, self.n, &mut rng)).collect::<Vec<_>>(), 0);
        let x2 = Tensor::stack(&(0..self.votes).map(|_| resample(prev, self.n, &mut rng)).collect::<Vec<_>>(), 0);
        let s = self.net.eve(&to_xy_plane(&x1.to_device(self.device)), &to_xy_plane(&x2.to_device(self.device)));
        s.mean(Kind::Float).double_value(&[]) as f32
    }

    /// Moving probability of every point of `cur`.
    fn moving(&self, cur: &Frame, prev: &Frame, speeds: (f32, f32), rng: &mut Rng) -> Vec<f32> {
        let m = cur.points.len();
        let mut chunks: Vec<Vec<usize>> = Vec::new();
        for _ in 0..self.votes {
            let mut order: Vec<usize> = (0..m).collect();
            rng.shuffle(&mut order);
            for c in order.chunks(self.n) {
                let mut idx = c.to_vec();
                while idx.len() < self.n {
                    idx.push(rng.below(m));
                }
                chunks.push(idx);
            }
        }
        let (mut sum, mut count) = (vec![0f64; m], vec![0u32; m]);
        for group in chunks.chunks(self.batch) {
            let x1 = Tensor::stack(
                &group
                    .iter()
                    .map(|idx| points_to_tensor(&idx.iter().map(|&i| cur.points[i]).collect::<Vec<_>>()))
                    .collect::<Vec<_>>(),
                0,
            );
            let x2 = Tensor::stack(&group.iter().map(|_| resample(prev, self.n, rng)).collect::<Vec<_>>(), 0);
            let b = group.len() as i64;
            let s1 = Tensor::full([b, 1], speeds.0 as f64, (Kind::Float, self.device));
            let s2 = Tensor::full([b, 1], speeds.1 as f64, (Kind::Float, self.device));
            let c1 = compensate(&to_xy_plane(&x1.to_device(self.device)), &s1);
            let c2 = compensate(&to_xy_plane(&x2.to_device(self.device)), &s2);
            let prob = self.net.mos(&c1, &c2).softmax(-1, Kind::Float).select(-1, 1).to_device(Device::Cpu);
            let prob = Vec::<f32>::try_from(prob.flatten(0, -1)).unwrap();
            for (j, &i) in group.iter().flatten().enumerate() {
                sum[i] += prob[j] as f64;
                count[i] += 1;
            }
        }
        sum.iter().zip(&count).map(|(s, c)| (s / *c as f64) as f32).collect()
    }
}

/// Runs over `src` and writes `frames/%06d.txt` and `summary.csv` into the new folder `out`.
pub fn infer(run_dir: &Path, src: &Path, format: SourceFormat, out: &Path, votes: usize) -> Result<InferSummary> {
    let (src_abs, out_abs) = (std::path::absolute(src)?, std::path::absolute(out)?);
    if out_abs.starts_with(&src_abs) {
        bail!("{} is inside the source {}: infer never writes into the source", out.display(), src.display());
    }
    if out.exists() {
        bail!("{} already exists; choose a new folder", out.display());
    }
    let run = RunDir { root: run_dir.to_path_buf() };
    let cfg = Config::load(Some(&run.config_path()), &[])
        .with_context(|| format!("{}: not a run folder", run_dir.display()))?;
    let device = crate::device::init_runtime(&cfg)?;
    let net = Deployable::from_run(&cfg, &run, cfg.model.neighbours, device)?;
    let frames = read_frames(format, src)?;
    let by_number: BTreeMap<u32, &Frame> = frames.iter().map(|f| (f.number, f)).collect();
    let a = cfg.data.frame_interval;
    let p = Predictor::new(&net, &cfg, device, votes);

    let tmp = crate::fsutil::temp_path(out);
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(tmp.join("frames"))?;
    let mut csv = String::from("frame,points,status,predicted_speed,moving_points,true_speed\n");
    let (mut predicted, mut without_history) = (0, 0);
    let mut speeds = BTreeMap::new();
    let t0 = Instant::now();
    for f in &frames {
        let truth = f.ego_speed.map_or(String::new(), |s| format!("{s:.4}"));
        let history =
            f.number.checked_sub(a).and_then(|p1| Some((by_number.get(&p1)?, by_number.get(&p1.checked_sub(a)?)?)));
        let Some((prev, older)) = history.filter(|_| !f.points.is_empty()) else {
            without_history += 1;
            let _ = writeln!(
                csv,
                "{},{},no history (needs frames t-{a} and t-{}),,,{truth}",
                f.number,
                f.points.len(),
                2 * a
            );
            continue;
        };
        let (speed, prob) = p.frame((f, prev, older), cfg.seed as u64, &mut speeds);
        let mut text =
            format!("# frame {:06}: predicted ego speed {speed:.4} m/s; columns x y z v p_moving label\n", f.number);
        let mut moving = 0;
        for (pt, pr) in f.points.iter().zip(&prob) {
            let label = (*pr > 0.5) as u8;
            moving += label as usize;
            let _ = writeln!(text, "{:.4} {:.4} {:.4} {:.4} {pr:.4} {label}", pt[0], pt[1], pt[2], pt[3]);
        }
        std::fs::write(tmp.join("frames").join(format!("{:06}.txt", f.number)), text)?;
        let _ = writeln!(csv, "{},{},ok,{speed:.4},{moving},{truth}", f.number, f.points.len());
        predicted += 1;
    }
    let secs = t0.elapsed().as_secs_f64();
    std::fs::write(tmp.join("summary.csv"), csv)?;
    std::fs::rename(&tmp, out).with_context(|| format!("cannot move {} to {}", tmp.display(), out.display()))?;
    Ok(InferSummary {
        frames: frames.len(),
        predicted,
        without_history,
        frames_per_s: predicted as f64 / secs.max(1e-9),
    })
}
