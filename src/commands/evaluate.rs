//! `radarmoseve evaluate`: the paper's tables for a run, the learned models next to the
//! classical baselines, written to `results.json` and `results.md`.

use crate::baselines::{icp, propagate_over_clusters, threshold_moving, IcpFit};
use crate::config::EveHead;
use crate::data::categories::Category;
use crate::data::motion::{Motion, TURNING_YAW_RATE};
use crate::data::pairs::{eve_pairs, mos_pairs};
use crate::data::Split;
use crate::egomotion::{
    compensate, compensate_planar, consensus_near, ransac_adaptive, ransac_ego_velocity, refine_near, xy_plane_points,
    EgoFit,
};
use crate::fsutil::write_atomic;
use crate::metrics::{Calibration, EveMetrics, MosMetrics};
use crate::points::{points_to_tensor, tensor_to_points};
use crate::predict::{evaluate_eve, mos_predictions, selection, ClassRow, SpeedRow};
use crate::run::Session;
use crate::task::Task;
use anyhow::{bail, Result};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;
use tch::Tensor;

#[derive(Debug, Serialize)]
pub struct EveRow {
    pub method: String,
    #[serde(flatten)]
    pub metrics: EveMetrics,
    /// Where the method gives a σ per frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibration: Option<Calibration>,
    /// The lateral speed's MAE (m/s), where the method solves for it and the dataset
    /// records the true motion (`motion.csv`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lateral_mae: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct MosRow {
    pub method: String,
    #[serde(flatten)]
    pub metrics: MosMetrics,
}

#[derive(Debug, Serialize)]
pub struct Results {
    pub split: Split,
    pub eve_pairs: usize,
    pub mos_pairs: usize,
    pub eve: Vec<EveRow>,
    pub mos: Vec<MosRow>,
    /// The same tables over the frames of each difficulty category, where the dataset
    /// has categories (`frames.csv`).
    pub categories: Vec<CategoryResults>,
    /// The same tables over the turning frames, where the dataset records the true
    /// motion (`motion.csv`) and some evaluated frames turn.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub turning: Option<TurningResults>,
    pub notes: Vec<String>,
}

/// The tables over some of the evaluated frames.
#[derive(Debug, Serialize)]
pub struct Subset {
    pub eve_pairs: usize,
    pub mos_pairs: usize,
    pub eve: Vec<EveRow>,
    pub mos: Vec<MosRow>,
}

#[derive(Debug, Serialize)]
pub struct CategoryResults {
    pub category: Category,
    #[serde(flatten)]
    pub tables: Subset,
}

/// The frames whose |yaw rate| is above `yaw_rate_above` (rad/s).
#[derive(Debug, Serialize)]
pub struct TurningResults {
    pub yaw_rate_above: f64,
    #[serde(flatten)]
    pub tables: Subset,
}

/// One frame's estimate.
#[derive(Debug, Clone, Copy)]
struct EveEstimate {
    frame: u32,
    speed: f32,
    truth: f32,
    /// NaN where the method gives no σ.
    sigma: f32,
    /// The lateral speed (m/s, to the right); NaN where the method solves for none.
    lateral: f32,
}

impl EveEstimate {
    fn of(r: &SpeedRow) -> EveEstimate {
        EveEstimate { frame: r.frames.0, speed: r.speed, truth: r.truth, sigma: r.sigma, lateral: r.lateral }
    }
}

/// A method's prediction for every evaluated frame, from which the tables of any subset
/// of frames (all, or one category) are computed.
struct EveMethod {
    name: String,
    rows: Vec<EveEstimate>,
}

struct MosMethod {
    name: String,
    rows: Vec<ClassRow>,
}

fn eve_rows(methods: &[EveMethod], motion: &BTreeMap<u32, Motion>, keep: &dyn Fn(u32) -> bool) -> Vec<EveRow> {
    methods
        .iter()
        .map(|m| {
            let kept: Vec<&EveEstimate> = m.rows.iter().filter(|r| keep(r.frame)).collect();
            let column = |f: fn(&EveEstimate) -> f32| kept.iter().map(|r| f(r)).collect::<Vec<f32>>();
            let (p, t, sigma) = (column(|r| r.speed), column(|r| r.truth), column(|r| r.sigma));
            EveRow {
                method: m.name.clone(),
                metrics: EveMetrics::compute(&p, &t),
                calibration: Calibration::compute(&p, &t, &sigma),
                lateral_mae: lateral_mae(&kept, motion),
            }
        })
        .collect()
}

/// The mean lateral error over the frames with a lateral estimate and a true motion; none
/// where the method gives no lateral speed or no frame has a true motion.
fn lateral_mae(rows: &[&EveEstimate], motion: &BTreeMap<u32, Motion>) -> Option<f64> {
    let errors: Vec<f64> = rows
        .iter()
        .filter(|r| !r.lateral.is_nan())
        .filter_map(|r| Some((r.lateral as f64 - motion.get(&r.frame)?.lateral).abs()))
        .collect();
    (!errors.is_empty()).then(|| errors.iter().sum::<f64>() / errors.len() as f64)
}

fn mos_rows(methods: &[MosMethod], keep: &dyn Fn(u32) -> bool) -> Vec<MosRow> {
    methods
        .iter()
        .map(|m| MosRow {
            method: m.name.clone(),
            metrics: MosMetrics::of_frames(
                m.rows.iter().filter(|r| keep(r.0)).map(|(_, p, t)| (p.as_slice(), t.as_slice())),
            ),
        })
        .collect()
}

/// One evaluation sample as plain points: the current and previous frame (v in the XY
/// plane, uncompensated), the true speed and the current frame's labels.
struct RawSample {
    frame: u32,
    /// Every point of the current frame, v in the XY plane.
    full: Vec<[f32; 4]>,
    cur: Vec<[f32; 4]>,
    prev: Vec<[f32; 4]>,
    speed: f32,
    seg: Vec<i64>,
}

/// The same samples the learned EVE model is evaluated on.
fn raw_samples(s: &Session, pairs: Vec<(u32, u32)>) -> Vec<RawSample> {
    let mut out = Vec::new();
    for b in s.eval_batches(Task::Eve, pairs, None) {
        let speeds = Vec::<f32>::try_from(b.speed.flatten(0, -1)).unwrap();
        for (i, &(frame, _)) in b.frames.iter().enumerate() {
            let row = i as i64;
            out.push(RawSample {
                frame,
                full: xy_plane_points(&s.data.frames[&frame].points),
                cur: tensor_to_points(&b.x1.get(row)),
                prev: tensor_to_points(&b.x2.get(row)),
                speed: speeds[i],
                seg: Vec::<i64>::try_from(b.seg1.get(row)).unwrap(),
            });
        }
    }
    out
}

fn frame_seed(s: &Session, x: &RawSample) -> u64 {
    x.frame as u64 ^ s.cfg.seed as u64
}

/// The paper's protocol: the N resampled points, a fixed number of hypotheses.
fn ransac_paper(s: &Session, x: &RawSample) -> Option<EgoFit> {
    let b = &s.cfg.baselines;
    ransac_ego_velocity(&x.cur, b.ransac_threshold, b.ransac_iterations, frame_seed(s, x))
}

/// Every point of the frame, adaptive hypotheses.
fn ransac_full(s: &Session, x: &RawSample) -> Option<EgoFit> {
    ransac_adaptive(&x.full, &s.cfg.baselines.full_frame_ransac(), frame_seed(s, x))
}

/// A fit as an estimate row, and the learned estimate where there was none.
fn fit_or_learned(x: &RawSample, fit: Option<EgoFit>, learned: Learned) -> EveEstimate {
    match fit {
        Some(f) => fit_estimate(x, Some(f)),
        None => EveEstimate {
            frame: x.frame,
            speed: learned.speed,
            truth: x.speed,
            sigma: learned.sigma,
            lateral: learned.lateral,
        },
    }
}

/// A fit as an estimate row: speed 0 and σ infinite where there was no fit.
fn fit_estimate(x: &RawSample, fit: Option<EgoFit>) -> EveEstimate {
    let (speed, sigma, lateral) =
        fit.map_or((0.0, f32::INFINITY, 0.0), |f| (f.forward_speed() as f32, f.sigma as f32, f.velocity[0] as f32));
    EveEstimate { frame: x.frame, speed, truth: x.speed, sigma, lateral }
}

/// A Gaussian error's σ from its mean absolute value: MAE · sqrt(π/2).
fn sigma_of_mae(mae: f64) -> f32 {
    (mae * std::f64::consts::FRAC_PI_2.sqrt()) as f32
}

/// The learned-prior consensus of each frame: the best-supported hypothesis within
/// `k` σ of the learned speed, refitted; the learned speed (and σ) where none has
/// enough inliers. `learned` holds the learned estimate of every sample's frame.
fn consensus(s: &Session, samples: &[RawSample], learned: &HashMap<u32, Learned>, k: f64) -> Vec<EveEstimate> {
    let a = s.cfg.baselines.full_frame_ransac();
    samples
        .iter()
        .map(|x| {
            let prior = learned[&x.frame];
            let window = k * prior.sigma as f64;
            let fit = consensus_near(
                &x.full,
                prior.speed as f64,
                window,
                s.cfg.baselines.consensus_min_inliers,
                &a,
                frame_seed(s, x),
            );
            fit_or_learned(x, fit, prior)
        })
        .collect()
}

/// The row of the Doppler-fit head refitted on the whole frame.
const REFINED: &str = "Doppler-fit head, refitted on the full frame";
const REFINE_ROUNDS: usize = 3;

/// The Doppler-fit head's estimate of each frame refitted on all of the frame's points
/// (`refine_near`); its own estimate where too few points are near it.
fn refined(s: &Session, samples: &[RawSample], learned: &HashMap<u32, Learned>) -> Vec<EveEstimate> {
    let b = &s.cfg.baselines;
    samples
        .iter()
        .map(|x| {
            let estimate = learned[&x.frame];
            let window = (2.0 * estimate.sigma as f64).max(b.ransac_full_threshold);
            let fit = refine_near(
                &x.full,
                estimate.speed as f64,
                window,
                b.consensus_min_inliers,
                b.ransac_full_threshold,
                REFINE_ROUNDS,
            );
            fit_or_learned(x, fit, estimate)
        })
        .collect()
}

/// A learned estimate as the consensus and the refit take it.
#[derive(Debug, Clone, Copy)]
struct Learned {
    speed: f32,
    sigma: f32,
    lateral: f32,
}

/// The learned estimates of `pairs` by frame, with a σ for each: the head's own, or
/// (for the paper's head) `sigma_of_mae` of its validation MAE.
fn learned_estimates(rows: &[SpeedRow], fallback_sigma: f32) -> HashMap<u32, Learned> {
    rows.iter()
        .map(|r| {
            let sigma = if r.sigma.is_nan() { fallback_sigma } else { r.sigma };
            (r.frames.0, Learned { speed: r.speed, sigma, lateral: r.lateral })
        })
        .collect()
}

/// The consensus window's k, chosen on the validation split: the one of
/// `baselines.consensus_windows` with the lowest MAE there (the smallest on a tie).
/// The validation split as the consensus window and the selection choose on it: its
/// samples, the learned estimate of each, and the σ the paper's head is given (its
/// validation MAE · √(π/2); NaN without validation pairs). Predicted once for both.
struct Validation {
    samples: Vec<RawSample>,
    /// The learned model's predictions.
    rows: Vec<SpeedRow>,
    learned: HashMap<u32, Learned>,
    fallback_sigma: f32,
    /// Whether the head gives its own σ.
    own_sigma: bool,
}

fn validation(s: &Session, model: &crate::model::Model) -> Result<Validation> {
    let d = &s.cfg.data;
    let pairs = eve_pairs(&s.data, Split::Val, d.frame_interval, d.min_static_points, true).pairs;
    if pairs.is_empty() {
        return Ok(Validation {
            samples: Vec::new(),
            rows: Vec::new(),
            learned: HashMap::new(),
            fallback_sigma: f32::NAN,
            own_sigma: false,
        });
    }
    let (metrics, rows) = evaluate_eve(s, model, pairs.clone())?;
    let fallback_sigma = sigma_of_mae(metrics.mae);
    let own_sigma = !rows.iter().all(|r| r.sigma.is_nan());
    Ok(Validation {
        samples: raw_samples(s, pairs),
        learned: learned_estimates(&rows, fallback_sigma),
        rows,
        fallback_sigma,
        own_sigma,
    })
}

fn choose_window(s: &Session, val: &Validation) -> (f64, String) {
    let windows = &s.cfg.baselines.consensus_windows;
    if val.samples.is_empty() {
        return (windows[0], format!("the validation split has no pairs: consensus window k = {}", windows[0]));
    }
    let (samples, fallback_sigma) = (&val.samples, val.fallback_sigma);
    let mut best = (f64::INFINITY, windows[0]);
    let mut tried = Vec::new();
    for &k in windows {
        let rows = consensus(s, samples, &val.learned, k);
        let mae = rows.iter().map(|r| (r.speed - r.truth).abs() as f64).sum::<f64>() / rows.len() as f64;
        tried.push(format!("{k}: {mae:.3}"));
        if mae < best.0 {
            best = (mae, k);
        }
    }
    let note = format!(
        "learned-prior consensus: window k·σ, k = {} chosen on the validation split ({} pairs; val MAE by k {}); σ is the head's own{}",
        best.1,
        samples.len(),
        tried.join(", "),
        if val.own_sigma {
            String::new()
        } else {
            format!(", here the paper head's validation MAE × sqrt(π/2) = {fallback_sigma:.3} m/s")
        }
    );
    (best.1, note)
}

/// The row of the learned selection among a frame's consistent sets.
const SELECTION: &str = "learned selection among consistent sets";

/// The learned selection (`predict::selection`) over the learned model's `rows`: the
/// run's own where the velocity pass fitted it (`model.eve_estimate: selection`), else
/// fitted here as the pass would, on the learned model's train and validation rows.
fn selection(
    s: &Session,
    model: &crate::model::Model,
    rows: &[SpeedRow],
    validation: &Validation,
) -> Result<(EveMethod, String)> {
    let t0 = Instant::now();
    let (selector, note) = match s.run.selector()? {
        Some(selector) => (selector, "the run's own, fitted by its velocity pass".to_string()),
        None => {
            let d = &s.cfg.data;
            let pairs = eve_pairs(&s.data, Split::Train, d.frame_interval, d.min_static_points, true).pairs;
            let (_, train) = evaluate_eve(s, model, pairs)?;
            selection::fit(s, &train, &validation.rows)?
        }
    };
    let rows: Vec<EveEstimate> = selection::apply(&selector, s, rows).iter().map(EveEstimate::of).collect();
    progress(SELECTION, rows.len(), t0);
    Ok((EveMethod { name: SELECTION.into(), rows }, format!("{SELECTION}: {note}")))
}

fn icp_fit(s: &Session, x: &RawSample) -> Option<IcpFit> {
    icp(&x.cur, &x.prev, s.cfg.baselines.icp_iterations, s.cfg.baselines.icp_max_distance)
}

/// Seconds between frame t and frame t − a.
fn pair_dt(s: &Session) -> f64 {
    s.cfg.data.frame_interval as f64 / s.cfg.data.frame_rate_hz
}

fn eve_method(name: &str, samples: &[RawSample], estimate: impl Fn(&RawSample) -> EveEstimate) -> EveMethod {
    let t0 = Instant::now();
    let rows = samples.iter().map(estimate).collect();
    progress(name, samples.len(), t0);
    EveMethod { name: name.into(), rows }
}

fn mos_method(name: String, samples: &[RawSample], moving: impl Fn(&RawSample) -> Vec<i64>) -> MosMethod {
    let t0 = Instant::now();
    let rows = samples.iter().map(|x| (x.frame, moving(x), x.seg.clone())).collect();
    progress(&name, samples.len(), t0);
    MosMethod { name, rows }
}

/// One row done, on stderr: an evaluation of a long split takes minutes, row by row.
fn progress(name: &str, pairs: usize, since: Instant) {
    eprintln!("evaluate: {name}: {pairs} pairs in {:.1} s", since.elapsed().as_secs_f64());
}

/// |v'| > threshold after compensating the current frame with `speed`.
fn compensated_threshold(x: &RawSample, speed: f32, threshold: f64) -> Vec<i64> {
    let t = points_to_tensor(&x.cur).unsqueeze(0);
    moving_above(&compensate(&t, &Tensor::from_slice(&[speed])), threshold)
}

/// The threshold propagated over objects (`baselines::propagate_over_clusters`).
const PROPAGATED: &str = "propagated over clusters";

fn propagated(x: &RawSample, speed: f32, threshold: f64, radius: f64) -> Vec<i64> {
    propagate_over_clusters(&x.cur, &compensated_threshold(x, speed, threshold), radius)
}

/// The cluster radius of the propagated threshold, chosen on the validation split: the one
/// of `baselines.cluster_radii` with the highest per-frame mIoU there (the smallest on a
/// tie), the threshold on the velocity pass's speeds as the row's; with the note that says so.
fn choose_radius(s: &Session, speeds: &crate::data::Speeds, threshold: f64) -> (f64, String) {
    let (d, radii) = (&s.cfg.data, &s.cfg.baselines.cluster_radii);
    let val = mos_pairs(&s.data, Split::Val, d.frame_interval, d.min_static_points, &|f| speeds.contains_key(&f));
    if val.pairs.is_empty() {
        return (radii[0], format!("{PROPAGATED}: the validation split has no MOS pairs: radius {} m", radii[0]));
    }
    let samples = raw_samples(s, val.pairs);
    let mut best = (f64::NEG_INFINITY, radii[0]);
    let mut tried = Vec::new();
    for &r in radii {
        let rows: Vec<(Vec<i64>, &[i64])> =
            samples.iter().map(|x| (propagated(x, speeds[&x.frame].forward, threshold, r), &x.seg[..])).collect();
        let miou = MosMetrics::of_frames(rows.iter().map(|(p, t)| (p.as_slice(), *t))).iou_per_frame.mean;
        tried.push(format!("{r}: {miou:.3}"));
        if miou > best.0 {
            best = (miou, r);
        }
    }
    let note = format!(
        "{PROPAGATED}: the threshold's labels, then every point of a cluster (single linkage within r m) labelled as most of its points; r = {} m chosen on the validation split ({} pairs; val mIoU by r {})",
        best.1,
        samples.len(),
        tried.join(", ")
    );
    (best.1, note)
}

/// |v'| > threshold after compensating the current frame with the planar `velocity`
/// (lateral, forward).
fn planar_threshold(x: &RawSample, velocity: [f64; 2], threshold: f64) -> Vec<i64> {
    let t = points_to_tensor(&x.cur).unsqueeze(0);
    let v = Tensor::from_slice(&velocity.map(|c| c as f32));
    moving_above(&compensate_planar(&t, &v), threshold)
}

fn moving_above(compensated: &Tensor, threshold: f64) -> Vec<i64> {
    threshold_moving(&Vec::<f32>::try_from(compensated.select(-1, 3).flatten(0, -1)).unwrap(), threshold)
}

pub fn evaluate(s: &Session, split: Split) -> Result<Results> {
    let d = &s.cfg.data;
    let eve_p = eve_pairs(&s.data, split, d.frame_interval, d.min_static_points, true);
    if eve_p.pairs.is_empty() {
        bail!("split {split} has no usable pairs (dropped {})", eve_p.dropped_summary());
    }
    let mut notes = vec![
        format!(
            "{} samples of {} points per frame pair, drawn as in training (seed {})",
            split, s.cfg.num_point, s.cfg.seed
        ),
        "MOS IoU (frame): the reference's per-frame IoU averaged over frames; IoU (confusion): over the whole split"
            .into(),
        "accuracy per class is the class recall over all points, as the reference computes it; acc (all points) is correct points over all points, the reference's \"test Accuracy\"".into(),
        "F1 is computed from the confusion matrix of the whole split, not per frame".into(),
    ];
    let eve = eve_methods(s, &eve_p.pairs, &mut notes)?;
    let (mos, mos_pairs_used) = mos_methods(s, split, &mut notes)?;
    let categories = per_category(s, &eve, &mos, &mut notes);
    let motion = &s.data.motion;
    let turning = subset(motion, &eve, &mos, &|f| motion.get(&f).is_some_and(Motion::turning))
        .map(|tables| TurningResults { yaw_rate_above: TURNING_YAW_RATE, tables });
    if !motion.is_empty() {
        notes.push(format!(
            "lateral MAE: against the sensor's true lateral speed (motion.csv); turning frames: |yaw rate| > {TURNING_YAW_RATE} rad/s, {} of the evaluated ones",
            turning.as_ref().map_or(0, |t| t.tables.eve_pairs)
        ));
    }
    Ok(Results {
        split,
        eve_pairs: eve_p.pairs.len(),
        mos_pairs: mos_pairs_used,
        eve: eve_rows(&eve, motion, &|_| true),
        mos: mos_rows(&mos, &|_| true),
        categories,
        turning,
        notes,
    })
}

/// The EVE rows: the learned head, RANSAC (paper protocol and full frame), the
/// learned-prior consensus and ICP, each over `pairs`.
fn eve_methods(s: &Session, pairs: &[(u32, u32)], notes: &mut Vec<String>) -> Result<Vec<EveMethod>> {
    let eve_model = s.model(Task::Eve);
    s.load_best(Task::Eve, &eve_model)?;
    let t0 = Instant::now();
    let (_, learned) = evaluate_eve(s, &eve_model, pairs.to_vec())?;
    progress("the learned EVE model", pairs.len(), t0);
    let head = match s.cfg.model.eve_head {
        EveHead::Regress => "RadarMOSEVE (learned)",
        EveHead::DopplerFit => "RadarMOSEVE, Doppler-fit head (learned)",
    };
    let mut eve = vec![EveMethod { name: head.into(), rows: learned.iter().map(EveEstimate::of).collect() }];
    let samples = raw_samples(s, pairs.to_vec());
    eve.push(eve_method("RANSAC, paper protocol (Kellner 2013)", &samples, |x| fit_estimate(x, ransac_paper(s, x))));
    eve.push(eve_method("RANSAC, full frame", &samples, |x| fit_estimate(x, ransac_full(s, x))));
    let t0 = Instant::now();
    let val = validation(s, &eve_model)?;
    let (k, note) = choose_window(s, &val);
    eprintln!("evaluate: the consensus window, chosen on the validation split, in {:.1} s", t0.elapsed().as_secs_f64());
    notes.push(note);
    let learned_by_frame = learned_estimates(&learned, val.fallback_sigma);
    let t0 = Instant::now();
    let consensus_rows = consensus(s, &samples, &learned_by_frame, k);
    progress("learned-prior consensus", samples.len(), t0);
    eve.push(EveMethod { name: format!("learned-prior consensus (k = {k})"), rows: consensus_rows });
    let (row, note) = selection(s, &eve_model, &learned, &val)?;
    eve.push(row);
    notes.push(note);
    let dt = pair_dt(s);
    eve.push(eve_method("ICP (point-to-point)", &samples, |x| {
        let speed = icp_fit(s, x).map_or(0.0, |f| f.forward_speed(dt) as f32);
        EveEstimate { frame: x.frame, speed, truth: x.speed, sigma: f32::NAN, lateral: f32::NAN }
    }));
    if s.cfg.model.eve_head == EveHead::DopplerFit {
        eve.push(EveMethod { name: REFINED.into(), rows: refined(s, &samples, &learned_by_frame) });
        notes.push(format!(
            "{REFINED}: the points within 2σ (at least {} m/s) of the head's speed, their least squares, then {REFINE_ROUNDS} refits on the inliers within {} m/s; the head's estimate where fewer than {} points are near it",
            s.cfg.baselines.ransac_full_threshold, s.cfg.baselines.ransac_full_threshold, s.cfg.baselines.consensus_min_inliers
        ));
    }
    let b = &s.cfg.baselines;
    notes.push(format!(
        "RANSAC, paper protocol: the {} resampled points the network sees, {} hypotheses, inliers within {} m/s; \
         full frame: every point, inliers within {} m/s, hypotheses until a clean sample is found with probability {} \
         (at most {}), both refitted by least squares on their inliers; σ from the refit",
        s.cfg.num_point,
        b.ransac_iterations,
        b.ransac_threshold,
        b.ransac_full_threshold,
        b.ransac_confidence,
        b.ransac_max_iterations
    ));
    notes.push(format!("ICP aligns frame t onto t-{} over {dt} s (data.frame_rate_hz)", s.cfg.data.frame_interval));

    Ok(eve)
}

/// The MOS rows where the run has velocity predictions: the learned model (where there is
/// one), the compensated-velocity threshold with each speed, and ICP's residual; with the
/// number of pairs they cover.
fn mos_methods(s: &Session, split: Split, notes: &mut Vec<String>) -> Result<(Vec<MosMethod>, usize)> {
    let d = &s.cfg.data;
    let mut mos = Vec::new();
    // A run of the EVE stage alone has no velocity predictions and no MOS rows; with
    // predictions and no MOS model, the threshold rows compare the speed sources.
    let foreign = s.foreign_predictions()?;
    if let Some(why) = &foreign {
        notes.push(format!("no MOS rows: {why}"));
    }
    let exists = s.run.velocity_pred().exists() && foreign.is_none();
    let has_speeds = s.cluster.agree(&[exists as i64])?[0] == 1;
    let speeds = if has_speeds { s.predicted_speeds()? } else { Default::default() };
    let mos_p = mos_pairs(&s.data, split, d.frame_interval, d.min_static_points, &|f| speeds.contains_key(&f));
    if !mos_p.pairs.is_empty() {
        if s.has_best(Task::Mos)? {
            let mos_model = s.model(Task::Mos);
            s.load_best(Task::Mos, &mos_model)?;
            let t0 = Instant::now();
            let rows = mos_predictions(s, &mos_model, mos_p.pairs.clone(), &speeds)?;
            progress("the learned MOS model", mos_p.pairs.len(), t0);
            mos.push(MosMethod { name: "RadarMOSEVE (learned)".into(), rows });
        } else {
            notes.push("no learned MOS row: the run has no MOS model".into());
        }
        let th = s.cfg.baselines.mos_threshold;
        let samples = raw_samples(s, mos_p.pairs.clone());
        let speed = |fit: Option<EgoFit>| fit.map_or(0.0, |f| f.forward_speed() as f32);
        let method = format!("abs(v') > {th} m/s, RANSAC speed (paper protocol)");
        mos.push(mos_method(method, &samples, |x| compensated_threshold(x, speed(ransac_paper(s, x)), th)));
        // One full-frame fit a frame for both of its rows: its forward speed, then its planar
        // velocity (what compensating forward motion only costs).
        let full: HashMap<u32, Option<EgoFit>> = samples.iter().map(|x| (x.frame, ransac_full(s, x))).collect();
        let method = format!("abs(v') > {th} m/s, RANSAC speed (full frame)");
        mos.push(mos_method(method, &samples, |x| compensated_threshold(x, speed(full[&x.frame]), th)));
        let method = format!("abs(v') > {th} m/s, RANSAC velocity (full frame, planar)");
        mos.push(mos_method(method, &samples, |x| {
            planar_threshold(x, full[&x.frame].map_or([0.0; 2], |f| f.velocity), th)
        }));
        let r = s.cfg.baselines.icp_moving_residual;
        mos.push(mos_method(format!("ICP residual > {r} m"), &samples, |x| match icp_fit(s, x) {
            Some(f) => f.residuals.iter().map(|d| (*d > r) as i64).collect(),
            None => vec![0; x.seg.len()],
        }));
        // The velocity pass's estimates: the network's, or the selection's in its place.
        let source = match s.cfg.model.eve_estimate {
            crate::config::EveEstimate::Network => "EVE",
            crate::config::EveEstimate::Selection => "selected",
        };
        let method = format!("abs(v') > {th} m/s, {source} speed");
        mos.push(mos_method(method, &samples, |x| compensated_threshold(x, speeds[&x.frame].forward, th)));
        let (radius, note) = choose_radius(s, &speeds, th);
        notes.push(note);
        let method = format!("abs(v') > {th} m/s, {source} speed, {PROPAGATED}");
        mos.push(mos_method(method, &samples, |x| propagated(x, speeds[&x.frame].forward, th, radius)));
        let laterals = s.run.predicted_laterals()?;
        if samples.iter().all(|x| laterals.contains_key(&x.frame)) {
            let method = format!("abs(v') > {th} m/s, {source} velocity (planar)");
            mos.push(mos_method(method, &samples, |x| {
                planar_threshold(x, [laterals[&x.frame] as f64, speeds[&x.frame].forward as f64], th)
            }));
        }
    } else {
        notes.push("no MOS rows: the run has no velocity predictions or the split no MOS pairs".into());
    }
    Ok((mos, mos_p.pairs.len()))
}

/// The tables per difficulty category of the current frame (categories with no
/// evaluated frame are left out, and said so).
fn per_category(s: &Session, eve: &[EveMethod], mos: &[MosMethod], notes: &mut Vec<String>) -> Vec<CategoryResults> {
    let cats = &s.data.categories;
    if cats.is_empty() {
        return Vec::new();
    }
    let mut out = Vec::new();
    for c in Category::ALL {
        match subset(&s.data.motion, eve, mos, &|f| cats.get(&f) == Some(&c)) {
            Some(tables) => out.push(CategoryResults { category: c, tables }),
            None => notes.push(format!("no {c} frames among the evaluated ones")),
        }
    }
    let uncategorised = eve.first().map_or(0, |m| m.rows.iter().filter(|r| !cats.contains_key(&r.frame)).count());
    if uncategorised > 0 {
        notes.push(format!("{uncategorised} evaluated frames have no category in frames.csv"));
    }
    notes.push("categories (frames.csv): moving-dominated, moving points form a larger consistent Doppler set than the static world; sparse, few static points; normal, the rest".into());
    out
}

/// The tables over the evaluated frames `keep` selects; none when it selects none.
fn subset(
    motion: &BTreeMap<u32, Motion>,
    eve: &[EveMethod],
    mos: &[MosMethod],
    keep: &dyn Fn(u32) -> bool,
) -> Option<Subset> {
    let eve_pairs = eve.first().map_or(0, |m| m.rows.iter().filter(|r| keep(r.frame)).count());
    let mos_pairs = mos.first().map_or(0, |m| m.rows.iter().filter(|r| keep(r.0)).count());
    let mos = if mos_pairs > 0 { mos_rows(mos, keep) } else { Vec::new() };
    (eve_pairs > 0).then(|| Subset { eve_pairs, mos_pairs, eve: eve_rows(eve, motion, keep), mos })
}

pub fn markdown(r: &Results) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "## Ego-velocity estimation ({} split, {} frame pairs)\n", r.split, r.eve_pairs);
    eve_table(&mut out, &r.eve);
    if !r.mos.is_empty() {
        let _ = writeln!(out, "\n## Moving object segmentation ({} split, {} frame pairs)\n", r.split, r.mos_pairs);
        mos_table(&mut out, &r.mos);
    }
    let subsets = r.categories.iter().map(|c| (format!("{} frames", c.category), &c.tables));
    let turning =
        r.turning.iter().map(|t| (format!("Turning frames (|yaw rate| > {} rad/s)", t.yaw_rate_above), &t.tables));
    for (heading, t) in subsets.chain(turning) {
        let _ = writeln!(out, "\n## {heading}\n");
        let _ = writeln!(out, "Ego-velocity estimation, {} frame pairs:\n", t.eve_pairs);
        eve_table(&mut out, &t.eve);
        if !t.mos.is_empty() {
            let _ = writeln!(out, "\nMoving object segmentation, {} frame pairs:\n", t.mos_pairs);
            mos_table(&mut out, &t.mos);
        }
    }
    let _ = writeln!(out);
    for n in &r.notes {
        let _ = writeln!(out, "- {n}");
    }
    out
}

/// A column of the EVE or MOS tables: its key in `results.json` (dotted into nested
/// objects), its heading and its decimals. One list for the Markdown tables and the report.
pub struct Column {
    pub key: &'static str,
    pub head: &'static str,
    pub decimals: usize,
}

const fn column(key: &'static str, head: &'static str, decimals: usize) -> Column {
    Column { key, head, decimals }
}

/// The EVE table's columns, the lateral MAE's only where some row has one.
pub fn eve_columns(lateral: bool) -> &'static [Column] {
    &EVE_COLUMNS[..EVE_COLUMNS.len() - !lateral as usize]
}

/// Every column of the EVE table, the lateral MAE last.
const EVE_COLUMNS: [Column; 8] = [
    column("mae", "MAE (m/s)", 3),
    column("mse", "MSE", 3),
    column("precision_0_1", "prec@0.1", 3),
    column("precision_0_3", "prec@0.3", 3),
    column("precision_0_5", "prec@0.5", 3),
    column("calibration.within_1_sigma", "within 1σ", 2),
    column("calibration.within_2_sigma", "within 2σ", 2),
    column("lateral_mae", "lateral MAE", 3),
];

pub const MOS_COLUMNS: [Column; 9] = [
    column("iou_per_frame.static_", "IoU static", 3),
    column("iou_per_frame.moving", "IoU moving", 3),
    column("iou_per_frame.mean", "mIoU (frame)", 3),
    column("iou_confusion.mean", "mIoU (confusion)", 3),
    column("f1.static_", "F1 static", 3),
    column("f1.moving", "F1 moving", 3),
    column("accuracy.static_", "acc static", 3),
    column("accuracy.moving", "acc moving", 3),
    column("overall_accuracy", "acc (all points)", 3),
];

/// A Markdown table's heading and rule lines over `columns`.
fn heading(out: &mut String, columns: &[Column]) {
    let heads: Vec<&str> = columns.iter().map(|c| c.head).collect();
    let _ = writeln!(out, "| method | {} |", heads.join(" | "));
    let _ = writeln!(out, "|---|{}", "---|".repeat(columns.len()));
}

/// The EVE table; the lateral MAE's column only where some row has one.
fn eve_table(out: &mut String, rows: &[EveRow]) {
    let lateral = rows.iter().any(|r| r.lateral_mae.is_some());
    heading(out, eve_columns(lateral));
    for row in rows {
        let m = &row.metrics;
        let (c1, c2) = row.calibration.map_or(("-".into(), "-".into()), |c| {
            (format!("{:.2}", c.within_1_sigma), format!("{:.2}", c.within_2_sigma))
        });
        let l = match (lateral, row.lateral_mae) {
            (false, _) => String::new(),
            (true, Some(x)) => format!(" {x:.3} |"),
            (true, None) => " - |".into(),
        };
        let _ = writeln!(
            out,
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {c1} | {c2} |{l}",
            row.method, m.mae, m.mse, m.precision_0_1, m.precision_0_3, m.precision_0_5
        );
    }
}

fn mos_table(out: &mut String, rows: &[MosRow]) {
    heading(out, &MOS_COLUMNS);
    for row in rows {
        let m = &row.metrics;
        let _ = writeln!(
            out,
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            row.method,
            m.iou_per_frame.static_,
            m.iou_per_frame.moving,
            m.iou_per_frame.mean,
            m.iou_confusion.mean,
            m.f1.static_,
            m.f1.moving,
            m.accuracy.static_,
            m.accuracy.moving,
            m.overall_accuracy
        );
    }
}

/// Prints the tables and writes `results.json` and `results.md` into the run.
/// Writes `results.json` and `results.md` for the test split of the run's own data, which
/// the pipeline, studies and reports read; `results-<split>` for another split and
/// `results-<data folder>[-<split>]` for other data (a `data_path` override), so that
/// neither ever replaces the run's own tables.
pub fn write(s: &Session, r: &Results) -> Result<()> {
    let md = markdown(r);
    print!("{md}");
    let mut stem = "results".to_string();
    if s.foreign_predictions()?.is_some() {
        let name = Path::new(&s.cfg.data_path).file_name().map_or("data".into(), |n| n.to_string_lossy().into_owned());
        stem.push('-');
        stem.extend(name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '-' }));
    }
    if r.split != Split::Test {
        stem = format!("{stem}-{}", r.split);
    }
    let (json, md_file) = (s.run.root.join(format!("{stem}.json")), s.run.root.join(format!("{stem}.md")));
    write_atomic(&json, serde_json::to_string_pretty(r)?.as_bytes())?;
    write_atomic(&md_file, md.as_bytes())?;
    println!("wrote {} and {}", json.display(), md_file.display());
    if stem == "results" {
        board_tables(s, r)?;
    }
    Ok(())
}

/// The test tables as TensorBoard scalars, `test/<table>/<method>/<metric>`, overall and
/// (`test/<category>/…`) per category.
fn board_tables(s: &Session, r: &Results) -> Result<()> {
    let mut board = crate::run::board::Board::open(&s.run)?;
    let mut put = |prefix: &str, table: &str, rows: serde_json::Value| {
        for row in rows.as_array().into_iter().flatten() {
            let method = row["method"].as_str().unwrap_or("?");
            for (k, v) in row.as_object().into_iter().flatten() {
                if let Some(v) = v.as_f64().filter(|_| k != "frames") {
                    board.scalar(&format!("{prefix}/{table}/{method}/{k}"), v, 0);
                }
            }
        }
    };
    put("test", "eve", serde_json::to_value(&r.eve)?);
    put("test", "mos", serde_json::to_value(&r.mos)?);
    let subsets = r.categories.iter().map(|c| (c.category.name(), &c.tables));
    for (name, t) in subsets.chain(r.turning.iter().map(|t| ("turning", &t.tables))) {
        let prefix = format!("test/{name}");
        put(&prefix, "eve", serde_json::to_value(&t.eve)?);
        put(&prefix, "mos", serde_json::to_value(&t.mos)?);
    }
    board.flush();
    Ok(())
}
