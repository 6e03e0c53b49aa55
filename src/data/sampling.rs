//! Drawing one training or evaluation sample from a frame pair: resampling with
//! replacement, the XY-plane velocity, augmentation and (for MOS) compensation.

use super::Dataset;
use super::{Speeds, StaticWeights};
use crate::egomotion::{compensate_planar, static_weight_input, static_weights_at, Doppler, Velocity};
use crate::rng::Rng;
use std::sync::Arc;
use tch::{Kind, Tensor};

/// Training augmentation (docs/reference.md, Data pipeline); `None` in evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Augment {
    /// EVE: one xyz scale factor U(lo, hi) for both frames.
    pub scale: Option<(f64, f64)>,
    /// MOS: one xyz offset U(−s, s)^3 for both frames.
    pub shift: Option<f64>,
    /// MOS: uniform noise U(−n, n) on each frame's compensation speed.
    pub speed_noise: f64,
}

/// How samples are drawn for one stage and split.
#[derive(Debug, Clone)]
pub struct SampleSpec {
    pub num_point: usize,
    pub augment: Option<Augment>,
    /// MOS: the EVE-predicted speed of every frame; frames are compensated with it.
    pub compensation: Option<Arc<Speeds>>,
    /// MOS with `model.mos_evidence`: the ego-motion's per-point evidence
    /// (`egomotion::Evidence`), appended to each point after v'.
    pub evidence: Option<crate::egomotion::Evidence>,
    /// MOS with `model.mos_static_weight`: the points the Doppler-fit head weighed in the
    /// velocity pass; each sampled point takes the weight of those nearest to it, appended
    /// after the evidence.
    pub static_weights: Option<Arc<StaticWeights>>,
    /// How the frames' v is moved into the XY plane (`data.doppler`).
    pub doppler: Doppler,
}

/// One drawn pair, before collation.
#[derive(Debug, Clone)]
pub struct Sample {
    pub frames: (u32, u32),
    raw: [Vec<f32>; 2],
    seg: [Vec<i64>; 2],
    speed: f32,
    scale: f32,
    shift: [f32; 3],
    comp_speed: Option<[Velocity; 2]>,
    static_weight: Option<[Vec<f32>; 2]>,
    /// Every point of both frames, flat `x y z v` as measured, where the evidence takes
    /// the points' support (`egomotion::Support`), which comes from the whole frame.
    whole: Option<[Vec<f32>; 2]>,
}

/// A label as the losses and metrics read it: an unknown point is the cross entropy's
/// ignored index, and neither static nor moving for the metrics and EVE's Doppler loss.
pub(crate) fn label_index(label: u8) -> i64 {
    if label == super::UNKNOWN {
        crate::loss::IGNORED
    } else {
        label as i64
    }
}

/// Uniform resampling with replacement to `n` points, as flat `x y z v` and labels.
pub(crate) fn resample(points: &[[f32; 4]], labels: Option<&Vec<u8>>, n: usize, rng: &mut Rng) -> (Vec<f32>, Vec<i64>) {
    let mut xs = Vec::with_capacity(n * 4);
    let mut seg = Vec::with_capacity(n);
    for _ in 0..n {
        let j = rng.below(points.len());
        xs.extend_from_slice(&points[j]);
        seg.push(labels.map_or(0, |l| label_index(l[j])));
    }
    (xs, seg)
}

/// The deployment's resampling to `n` points, flat `x y z v`: point ⌊i·N/n⌋ for slot i.
/// Evenly spread over the frame, without repeats where N ≥ n and each point ⌊n/N⌋ or
/// ⌈n/N⌉ times where N < n. It needs no random numbers, so the exported `stream.pt`
/// does exactly the same in a few tensor ops on a robot that numbers no frames.
pub fn strided(points: &[[f32; 4]], n: usize) -> Vec<f32> {
    (0..n).flat_map(|i| points[i * points.len() / n]).collect()
}

pub fn draw(ds: &Dataset, (t, prev): (u32, u32), spec: &SampleSpec, rng: &mut Rng) -> Sample {
    let (cur, old) = (&ds.frames[&t], &ds.frames[&prev]);
    let (raw1, seg1) = resample(&cur.points, cur.labels.as_ref(), spec.num_point, rng);
    let (raw2, seg2) = resample(&old.points, old.labels.as_ref(), spec.num_point, rng);
    let aug = spec.augment;
    let scale = aug.and_then(|a| a.scale).map_or(1.0, |(lo, hi)| rng.uniform(lo, hi)) as f32;
    let shift = match aug.and_then(|a| a.shift) {
        Some(s) => [rng.uniform(-s, s) as f32, rng.uniform(-s, s) as f32, rng.uniform(-s, s) as f32],
        None => [0.0; 3],
    };
    let comp_speed = spec.compensation.as_ref().map(|speeds| {
        let noise = aug.map_or(0.0, |a| a.speed_noise);
        // The reference's noise is on the forward speed.
        let mut noisy = |f: u32| {
            let v = speeds[&f];
            Velocity { forward: v.forward + if noise > 0.0 { rng.uniform(-noise, noise) as f32 } else { 0.0 }, ..v }
        };
        [noisy(t), noisy(prev)]
    });
    let static_weight = spec.static_weights.as_ref().map(|weighed| {
        let at = |raw: &[f32], f: u32| {
            let weighed = weighed.get(&f).unwrap_or_else(|| panic!("frame {f}: no static weights were loaded"));
            static_weights_at(&raw.chunks(4).collect::<Vec<_>>(), weighed)
        };
        [at(&raw1, t), at(&raw2, prev)]
    });
    let whole = spec.evidence.and_then(|e| e.support).map(|_| [cur, old].map(|f| f.points.concat()));
    Sample {
        frames: (t, prev),
        raw: [raw1, raw2],
        seg: [seg1, seg2],
        speed: cur.ego_speed.unwrap_or(f32::NAN),
        scale,
        shift,
        comp_speed,
        static_weight,
        whole,
    }
}

/// Network-ready tensors of a batch (CPU).
#[derive(Debug)]
pub struct Batch {
    /// Current frame `B×N×4`, v in the XY plane (and compensated for MOS; with the
    /// evidence, then the static weight, after v' where MOS takes them).
    pub x1: Tensor,
    /// Previous frame.
    pub x2: Tensor,
    /// Labels of the current frame `B×N` (int64).
    pub seg1: Tensor,
    /// Ground-truth forward speed of the current frame `B×1` (NaN where unknown).
    pub speed: Tensor,
    pub frames: Vec<(u32, u32)>,
}

/// Points `B×N×4` (v in the XY plane) of frame `i` of each sample, compensated with its
/// speed where MOS is; as they are where it is not.
fn compensated(x: &Tensor, samples: &[Sample], i: usize) -> Tensor {
    if samples[0].comp_speed.is_none() {
        return x.shallow_clone();
    }
    // Exactly the forward compensation where the lateral speeds are 0.
    let v: Vec<f32> = samples.iter().flat_map(|s| s.comp_speed.unwrap()[i].planar()).collect();
    compensate_planar(x, &Tensor::from_slice(&v))
}

/// Every point of frame `i` of each sample, v in the XY plane, `B×M×4` with M the largest
/// frame's size and the smaller frames padded with rows of NaN (which support nothing).
fn whole_frames(samples: &[Sample], i: usize, doppler: Doppler) -> Tensor {
    let frames: Vec<&[f32]> =
        samples.iter().map(|s| s.whole.as_ref().expect("every frame in every sample")[i].as_slice()).collect();
    let m = frames.iter().map(|f| f.len() / 4).max().unwrap_or(0).max(1);
    let mut flat = vec![f32::NAN; samples.len() * m * 4];
    for (row, f) in flat.chunks_mut(m * 4).zip(&frames) {
        row[..f.len()].copy_from_slice(f);
    }
    doppler.to_xy_plane(&Tensor::from_slice(&flat).view([samples.len() as i64, m as i64, 4]))
}

pub fn collate(samples: &[Sample], spec: &SampleSpec) -> Batch {
    let num_point = spec.num_point;
    let b = samples.len() as i64;
    let n = num_point as i64;
    let stack = |f: &dyn Fn(&Sample) -> &[f32], cols: i64| {
        let flat: Vec<f32> = samples.iter().flat_map(|s| f(s).iter().copied()).collect();
        Tensor::from_slice(&flat).view([b, -1, cols])
    };
    let scale = stack(&|s| std::slice::from_ref(&s.scale), 1);
    let shift = stack(&|s| &s.shift, 3);
    let frame = |i: usize| {
        let x = compensated(&spec.doppler.to_xy_plane(&stack(&|s| &s.raw[i], 4)), samples, i);
        // The evidence of the points as measured, before the augmentation moves them.
        let evidence = spec.evidence.map(|evidence| {
            let sigma: Vec<f32> =
                samples.iter().flat_map(|s| s.comp_speed.unwrap()[i].sigma.unwrap_or([f32::NAN; 2])).collect();
            let frame = match &samples[0].whole {
                Some(_) => compensated(&whole_frames(samples, i, spec.doppler), samples, i),
                None => x.shallow_clone(),
            };
            evidence.of(&x, &Tensor::from_slice(&sigma), &frame)
        });
        let weights = samples[0].static_weight.is_some().then(|| {
            let w = stack(&|s| &s.static_weight.as_ref().expect("static weights in every sample")[i], 1);
            static_weight_input(&w.squeeze_dim(-1))
        });
        let xyz = x.narrow(-1, 0, 3) * &scale + &shift;
        let mut columns = vec![xyz, x.narrow(-1, 3, 1)];
        columns.extend(evidence);
        columns.extend(weights);
        Tensor::cat(&columns, -1)
    };
    let seg: Vec<i64> = samples.iter().flat_map(|s| s.seg[0].iter().copied()).collect();
    let speed: Vec<f32> = samples.iter().map(|s| s.speed).collect();
    Batch {
        x1: frame(0),
        x2: frame(1),
        seg1: Tensor::from_slice(&seg).view([b, n]).to_kind(Kind::Int64),
        speed: Tensor::from_slice(&speed).view([b, 1]),
        frames: samples.iter().map(|s| s.frames).collect(),
    }
}
