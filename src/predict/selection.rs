//! The learned selection among a frame's consistent sets (`egomotion::select`) as the
//! stage after EVE (`model.eve_estimate: selection`). The velocity pass fits it once the
//! EVE network is trained: on the train split's frames, whose right candidate (the one
//! nearest the true speed) is known, with the scorer's L2 weight and σ's scale chosen on
//! the validation split. It is kept in the run as `velocity_pred/selector.json` beside
//! the estimates it made, and everything after the pass (`infer`, the stream, the export)
//! gives its estimate in place of the network's. A stage, not a head: it needs a trained
//! network's estimates to learn when to trust them, and its training is a convex fit of a
//! few dozen numbers, not a gradient through the network.

use super::SpeedRow;
use crate::config::Config;
use crate::egomotion::select::{
    largest_forward, nearest, Candidates, Chosen, Ready, Scorer, Selector, Sets, CHOSEN, DISTANCE_SCALE, FEATURES,
    SPARSE_POINTS,
};
use crate::egomotion::Doppler;
use crate::metrics::{Calibration, EveMetrics, GAUSSIAN_1_SIGMA, GAUSSIAN_2_SIGMA};
use crate::model::{EgoEstimate, EveOutput};
use crate::points::points_to_tensor;
use crate::progress::Progress;
use crate::run::Session;
use anyhow::{bail, Result};
use tch::Tensor;

/// At most 4 sets a frame, of at least 5 points each, within the full-frame RANSAC's band.
const MAX_SETS: usize = 4;
const MIN_POINTS: usize = 5;
/// The scorer's L2 weights tried; the one with the lowest validation MAE is kept.
const L2: [f64; 3] = [1e-3, 1e-2, 1e-1];

pub fn sets(cfg: &Config) -> Sets {
    Sets { band: cfg.baselines.ransac_full_threshold, max_sets: MAX_SETS, min_points: MIN_POINTS }
}

/// A frame's raw points as the selection takes them: `M×4`, v in the XY plane.
pub fn frame_points(raw: &[[f32; 4]], doppler: Doppler) -> Tensor {
    doppler.to_xy_plane(&points_to_tensor(raw))
}

/// The selection's estimate of a frame (`points` `M×4`, v in the XY plane) from the first
/// row of the network's: `1×1` columns, σ and the lateral speed with its σ always given.
/// A frame without points keeps the network's estimate.
pub fn estimate(selector: &Ready, points: &Tensor, network: &EveOutput) -> EveOutput {
    if points.size()[0] == 0 {
        return network.rows(0);
    }
    let (v, sigma) = candidate_of(network);
    let device = points.device();
    let c = selector.choose(points, &v.to_device(device), sigma.map(|s| s.to_device(device)).as_ref());
    let column = |t: &Tensor, k: i64| t.get(k).view([1, 1]);
    EveOutput {
        forward: column(&c.velocity, 1),
        lateral: Some(column(&c.velocity, 0)),
        sigma: Some(column(&c.sigma, 1)),
        lateral_sigma: Some(column(&c.sigma, 0)),
        // The head's weights stay MOS's input: the selection weighs no point.
        static_weight: network.rows(0).static_weight,
    }
}

/// The first row of the network's estimate as a candidate: its velocity `2` (lateral,
/// forward) and σ `2`, the lateral σ the forward one's where the head gives only that;
/// no σ where the head gives none.
fn candidate_of(network: &EveOutput) -> (Tensor, Option<Tensor>) {
    let sigma = network.sigma.as_ref().map(|s| {
        let forward = s.get(0).reshape([1]);
        let lateral = network.lateral_sigma.as_ref().map_or_else(|| forward.shallow_clone(), |l| l.get(0).reshape([1]));
        Tensor::cat(&[lateral, forward], 0)
    });
    (network.velocity().get(0), sigma)
}

/// A row of the network's predictions as the selection takes it.
fn network_of(r: &SpeedRow) -> EveOutput {
    let given = |v: f32| (!v.is_nan()).then_some(v);
    EveOutput::of_estimate(EgoEstimate {
        speed: r.speed,
        sigma: given(r.sigma),
        lateral: given(r.lateral),
        lateral_sigma: given(r.lateral_sigma),
    })
}

/// The rows with the selection's estimates in place of the network's.
pub fn apply(selector: &Selector, s: &Session, rows: &[SpeedRow]) -> Vec<SpeedRow> {
    let selector = selector.on(tch::Device::Cpu);
    let bar = Progress::new("selection: choosing", rows.len(), "frames", s.cluster().is_writer());
    rows.iter()
        .inspect(|_| bar.advance())
        .map(|r| {
            let e = estimate(
                &selector,
                &frame_points(&s.data().frames[&r.frames.0].points, s.cfg().data.doppler),
                &network_of(r),
            )
            .row(0);
            let known = |v: Option<f32>| v.unwrap_or(f32::NAN);
            SpeedRow {
                speed: e.speed,
                sigma: known(e.sigma),
                lateral: known(e.lateral),
                lateral_sigma: known(e.lateral_sigma),
                ..*r
            }
        })
        .collect()
}

/// Every frame of `rows` with a true speed, its candidates and that speed.
fn labelled(selector: &Ready, s: &Session, rows: &[SpeedRow], split: &str) -> Vec<(Candidates, f32)> {
    let rows: Vec<&SpeedRow> = rows.iter().filter(|r| r.truth.is_finite()).collect();
    let bar = Progress::new(format!("selection: {split} candidates"), rows.len(), "frames", s.cluster().is_writer());
    rows.iter()
        .inspect(|_| bar.advance())
        .map(|r| {
            let (v, sigma) = candidate_of(&network_of(r));
            let points = frame_points(&s.data().frames[&r.frames.0].points, s.cfg().data.doppler);
            (selector.candidates(&points, &v, sigma.as_ref()), r.truth)
        })
        .collect()
}

/// What the scorer gives a labelled frame: the forward speed, its σ, the kind of choice,
/// and whether the frame is out of the scorer's domain.
struct Picked {
    speed: f32,
    sigma: f32,
    kind: usize,
    unknown: bool,
    sparse: bool,
}

fn choices(scorer: &Scorer, frames: &[(Candidates, f32)]) -> Vec<Picked> {
    let scorer = scorer.on(tch::Device::Cpu);
    frames
        .iter()
        .map(|(c, _)| {
            let choice = scorer.choose(c);
            Picked {
                speed: choice.velocity.double_value(&[1]) as f32,
                sigma: choice.sigma.double_value(&[1]) as f32,
                kind: choice.kind.int64_value(&[]) as usize,
                unknown: choice.unknown.int64_value(&[]) != 0,
                sparse: choice.sparse.int64_value(&[]) != 0,
            }
        })
        .collect()
}

/// How many frames a group's parent (a kind of choice's, or all frames') scale counts as
/// when a group (a kind of choice, dense or sparse) sets its own: the group's scale is
/// the mean of the logs of its own quantile, weighted by its frames, and its parent's,
/// weighted by this. A 68 % quantile of ten frames is noisy enough to miss the 60–76 %
/// band by itself, and a hard cut at some size would jump from one scale to the other.
const PRIOR_FRAMES: f64 = 10.0;

/// σ calibrated on the validation split's frames in the scorer's domain (out of it, σ
/// covers the candidates rather than measures an error), each at the quantile whose expected
/// coverage of a new frame is its level (`Calibration::quantile`): one σ for 1σ and
/// one for 2σ, since the errors are heavy-tailed (most frames right to centimetres, a few
/// that take a convoy off by metres) and one Gaussian σ cannot hold both a Gaussian's
/// 68.27 % within 1σ and 95.45 % within 2σ.
struct Calibrated {
    /// By kind of choice, for frames that are not sparse: each puts 68.27 % of its kind's
    /// frames within 1σ, drawn towards the kind's scale, and that towards all frames',
    /// as far as `PRIOR_FRAMES` says.
    scales: [f64; CHOSEN],
    /// The same for the sparse frames (`SPARSE_POINTS`), whose fit's σ errs otherwise.
    sparse: [f64; CHOSEN],
    /// σ₂ / σ: puts 95.45 % of all the frames within 2σ₂ once σ is scaled.
    tail: f64,
    /// What was chosen, with the coverage before and after.
    note: String,
}

fn sigma_scales(chosen: &[Picked], truths: &[f32]) -> Calibrated {
    let known: Vec<(&Picked, f32)> = chosen.iter().zip(truths.iter().copied()).filter(|(c, _)| !c.unknown).collect();
    let columns = |keep: &dyn Fn(&Picked) -> bool| {
        let kept: Vec<&(&Picked, f32)> = known.iter().filter(|(c, _)| keep(c)).collect();
        let p: Vec<f32> = kept.iter().map(|(c, _)| c.speed).collect();
        let t: Vec<f32> = kept.iter().map(|(_, t)| *t).collect();
        let s: Vec<f32> = kept.iter().map(|(c, _)| c.sigma).collect();
        (p, t, s)
    };
    // The scale of the frames `keep` takes, drawn towards `parent` (`PRIOR_FRAMES`), and
    // their number.
    let scale = |keep: &dyn Fn(&Picked) -> bool, parent: f64| {
        let (p, t, s) = columns(keep);
        let n = p.len() as f64;
        let value = match Calibration::quantile(&p, &t, &s, GAUSSIAN_1_SIGMA) {
            Some(own) => ((n * own.ln() + PRIOR_FRAMES * parent.ln()) / (n + PRIOR_FRAMES)).exp(),
            None => parent,
        };
        (value, p.len())
    };
    let (p, t, s) = columns(&|_| true);
    let all = Calibration::quantile(&p, &t, &s, GAUSSIAN_1_SIGMA).unwrap_or(1.0);
    let (mut scales, mut sparse) = ([all; CHOSEN], [all; CHOSEN]);
    let mut said = Vec::new();
    for kind in Chosen::ALL {
        let k = kind as usize;
        let (of_kind, _) = scale(&|c| c.kind == k, all);
        let mut part = |frames: bool, what: &str| {
            let (value, n) = scale(&|c| c.kind == k && c.sparse == frames, of_kind);
            said.push(format!("{} ({what}) {value:.3} ({n} val frames)", kind.name()));
            value
        };
        scales[k] = part(false, "dense");
        sparse[k] = part(true, "sparse");
    }
    let scaled: Vec<f32> = s
        .iter()
        .zip(&known)
        .map(|(s, (c, _))| s * if c.sparse { sparse[c.kind] } else { scales[c.kind] } as f32)
        .collect();
    let tail = Calibration::quantile(&p, &t, &scaled, GAUSSIAN_2_SIGMA).map_or(1.0, |q| q / 2.0);
    let coverage = |sigma: &[f32], tail: f64| {
        Calibration::compute_with_tail(&p, &t, sigma, tail as f32)
            .map_or("-".into(), |c| format!("{:.2} within 1σ, {:.2} within 2σ", c.within_1_sigma, c.within_2_sigma))
    };
    let unknown = chosen.len() - known.len();
    let note = format!(
        "{}; σ₂ = {tail:.2} σ for 2σ and 3σ; on the validation frames in the domain, {} before and {} after ({unknown} of {} val frames out of the domain)",
        said.join(", "),
        coverage(&s, 1.0),
        coverage(&scaled, tail),
        chosen.len()
    );
    Calibrated { scales, sparse, tail, note }
}

/// The floor of the sets' σ (`Scorer::floor`), fitted on these frames' largest sets whose
/// error is below `DISTANCE_SCALE` (the rest took something other than the world), and
/// how many those were. The sets and their refits are geometry alone, so the train
/// split's frames tell it as truly as the validation split's, and with more frames.
fn set_floor<'a>(frames: impl Iterator<Item = &'a (Candidates, f32)>) -> (f64, usize) {
    let (mut p, mut t, mut s) = (Vec::new(), Vec::new(), Vec::new());
    for (c, truth) in frames {
        if let Some((speed, sigma)) = largest_forward(c) {
            p.push(speed as f32);
            t.push(*truth);
            s.push(sigma as f32);
        }
    }
    Calibration::floor(&p, &t, &s, DISTANCE_SCALE)
}

/// The temperatures tried for the hesitation's probabilities (`Scorer::temperature`).
const TEMPERATURES: [f64; 7] = [1.0, 0.5, 0.2, 0.1, 0.05, 0.02, 0.01];

/// The selection fitted on the network's predictions of the train split, chosen on those
/// of the validation split, with a note that says how.
pub fn fit(s: &Session, train: &[SpeedRow], val: &[SpeedRow]) -> Result<(Selector, String)> {
    let column = |rows: &[SpeedRow], f: fn(&SpeedRow) -> f32| rows.iter().map(f).collect::<Vec<f32>>();
    let own_sigma = train.iter().chain(val).any(|r| !r.sigma.is_nan());
    let reference = if val.is_empty() { train } else { val };
    let mae = EveMetrics::compute(&column(reference, |r| r.speed), &column(reference, |r| r.truth)).mae;
    // A Gaussian error's σ from its mean absolute value, for a head without σ.
    let network_sigma = mae * std::f64::consts::FRAC_PI_2.sqrt();
    let mut selector = Selector::untrained(sets(s.cfg()), network_sigma);
    let ready = selector.on(tch::Device::Cpu);
    let train_frames = labelled(&ready, s, train, "train");
    if train_frames.is_empty() {
        bail!("model.eve_estimate = selection learns from the train split's true speeds, and this dataset has none");
    }
    let val_frames = labelled(&ready, s, val, "validation");
    let targets: Vec<(&Candidates, i64)> = train_frames.iter().map(|(c, t)| (c, nearest(c, *t as f64))).collect();
    let truths: Vec<f32> = val_frames.iter().map(|(_, t)| *t).collect();
    let mut tried = Vec::new();
    let mut best: Option<(f64, f64, Scorer)> = None;
    for l2 in L2 {
        let scorer = Scorer::fit(&targets, l2);
        let speeds: Vec<f32> = choices(&scorer, &val_frames).iter().map(|c| c.speed).collect();
        let val_mae = if val_frames.is_empty() { 0.0 } else { EveMetrics::compute(&speeds, &truths).mae };
        tried.push(format!("{l2}: {val_mae:.3}"));
        if best.as_ref().is_none_or(|b| val_mae < b.0) {
            best = Some((val_mae, l2, scorer));
        }
    }
    let (_, l2, mut scorer) = best.expect("at least one L2 weight");
    let (floor, floor_frames) = set_floor(train_frames.iter().chain(&val_frames));
    scorer.floor = floor;
    let (frames, gain) = scorer.set_limits(&val_frames.iter().map(|(c, t)| (c, *t as f64)).collect::<Vec<_>>());
    let (margin, disagreement) = scorer.domain.as_ref().map_or((f64::NAN, f64::NAN), |d| (d.margin, d.disagreement));
    // An unsupported set: neither the largest nor near the network's estimate.
    let what = format!("a set that is neither the largest nor within {DISTANCE_SCALE} m/s of the network's estimate");
    let unsupported = match (scorer.domain.as_ref().is_some_and(|d| d.unsupported_trusted), frames) {
        (true, n) => format!("The scorer may choose {what}: on the {n} validation frames where it did, the largest set would have added {gain:.2} m/s to their summed error"),
        (false, 0) => format!("A choice of {what} falls back alike: no validation frame shows one"),
        (false, n) => format!("A choice of {what} falls back alike: on the {n} validation frames where the scorer made one, it was no better than the largest set (which would have changed their summed error by {gain:+.2} m/s)"),
    };
    // The disagreement limit as a speed: the feature is log(1 + |Δ| / DISTANCE_SCALE).
    let apart = if disagreement.is_finite() {
        format!("more than {:.2} m/s from every consistent set (the limit past which falling back most lowers the validation MAE)", disagreement.exp_m1() * DISTANCE_SCALE)
    } else {
        "far from every consistent set (no limit here: falling back never lowered the validation MAE)".to_string()
    };
    // The temperature whose σ, once scaled for 1σ, has the tail nearest a Gaussian's on
    // validation (σ₂ nearest σ): the one that needs the second σ least.
    let mut best: Option<(f64, f64, Calibrated)> = None;
    for temperature in TEMPERATURES {
        scorer.temperature = temperature;
        let c = sigma_scales(&choices(&scorer, &val_frames), &truths);
        let distance = c.tail.ln().abs();
        if best.as_ref().is_none_or(|b| distance < b.0 - 1e-9) {
            best = Some((distance, temperature, c));
        }
    }
    let (_, temperature, calibrated) = best.expect("at least one temperature");
    (scorer.temperature, scorer.sigma_scale, scorer.tail) = (temperature, calibrated.scales, calibrated.tail);
    scorer.sparse_scale = Some(calibrated.sparse);
    let calibrated = calibrated.note;
    selector.scorer = scorer;
    let note = format!(
        "the full frame's consistent sets (sequential RANSAC with {} fixed two-point hypotheses a set: the best-supported set, refitted, removed, and again; at most {MAX_SETS} sets of at least {MIN_POINTS} points, inliers within {} m/s) and the network's estimate{} are the candidates; a conditional logit over {FEATURES} features of each picks one, and the estimate is its own fit. Trained on the train split's {} frames (the target the candidate nearest the true speed), L2 {l2} chosen on the validation split ({} frames; val MAE by L2 {}); σ is the chosen fit's (a set's least-squares σ with a floor of {floor:.4} m/s in quadrature, the likeliest on the largest sets of the {floor_frames} train and validation frames whose error is below {DISTANCE_SCALE} m/s: the error that does not shrink with that σ) widened by the scorer's hesitation (σ² + Σ p_k Δ_k², p at temperature {temperature} of {TEMPERATURES:?}, the one whose tail is nearest a Gaussian's on the validation split), scaled by what was chosen and whether the frame is sparse (its largest set under {SPARSE_POINTS} points) so that a new frame like the validation frames of each lies within 1σ with probability 68.27 % (each group's scale drawn towards its kind's, and the kind's towards all frames', as if the parent were {PRIOR_FRAMES} frames), and a second σ₂ for 2σ and 3σ so that one lies within 2σ₂ with probability 95.45 %: {calibrated}. A frame whose candidates' features reach more than {margin:.2} standard deviations past the train split's range of their kind (the consistent sets', and the network estimate's own; the margin that calls {:.0} % of the validation frames unknown), or whose network estimate is {apart}, is out of the domain: it falls back to the largest set, and its σ widens to cover every candidate. {unsupported}",
        crate::egomotion::select::HYPOTHESES,
        selector.sets.band,
        if own_sigma { String::new() } else { format!(" (σ {network_sigma:.3} m/s: the head's MAE × sqrt(π/2))") },
        train_frames.len(),
        val_frames.len(),
        tried.join(", "),
        crate::egomotion::select::DOMAIN_FALSE_ALARMS * 100.0,
    );
    Ok((selector, note))
}
