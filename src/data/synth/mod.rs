//! A synthetic 4D-radar sequence generator: the built-in dataset that needs no download.
//!
//! A sensor drives along a curving path with a speed profile that stops and accelerates.
//! The world holds static structure (facades, guard rails, poles, parked cars; or
//! shorelines, piers and buoys on water) and moving agents (cars, cyclists and pedestrians;
//! or boats). Every detection's Doppler is (v_object − v_sensor) · û plus noise; position
//! noise is applied in range and angle; detection probability falls with range and scales
//! with the object's reflectivity; clutter and multipath ghosts are added and labelled as a
//! LiDAR-based labelling would label them: static unless on a moving object.
//!
//! The `hard` difficulty adds what makes radar hard (each effect one parameter, recorded in
//! `meta.yaml`): convoys and jams whose shared velocity outvotes the static world, sparse
//! stretches with little static structure, occlusion by solid bodies, resolution cells and
//! Doppler quantisation (and optionally ambiguity), a sensor mounted ahead of the rotation
//! centre, and odometry noise on the ground-truth speed. Every frame is classified
//! (`frames.csv`: normal, moving-dominated, sparse) from the counts that decide it.

mod sensor;
mod world;

use super::categories::{self, Category, FrameNote};
use super::motion::{self, Motion};
use super::origins::{self, Origin};
use super::{Frame, LabelKind, LayoutMeta, Split};
use crate::rng::Rng;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    Road,
    Water,
}

/// The starting values of the parameters: `standard` is the original built-in data, in
/// which the static world is always the largest consistent Doppler set; `hard` turns on the
/// failure modes the paper names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Difficulty {
    Standard,
    Hard,
}

/// The radar whose statistics the parameters start from: `automotive` is a corner or front
/// radar of the kind the paper used (about 100–300 points a frame out to 80 m); `tj4d` is a
/// dense long-range 4D imaging radar, calibrated on TJ4DRadSet (docs/calibration.md): some
/// 2,500 points a frame out to 400 m, at highway speeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Sensor {
    #[default]
    Automotive,
    Tj4d,
}

impl Sensor {
    fn is_automotive(&self) -> bool {
        *self == Sensor::Automotive
    }
}

/// Static structure beyond the roadside or the shore (buildings, tree lines, hills), which a
/// long-range radar sees and a short-range one does not: facades 10 m long on both sides of
/// every 10 m of path.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FarStructure {
    /// Facades per side per 10 m of path.
    pub per_segment: f64,
    /// Their distance from the path (m), nearest and farthest.
    pub lateral: (f64, f64),
    /// Their height (m), lowest and highest.
    pub height: (f64, f64),
    /// Their radar cross-section, as the objects' reflectivity.
    pub reflectivity: f64,
}

/// Every parameter of a generated dataset; written to its `meta.yaml`. The fields added
/// after the first datasets (`sensor`, `far_structure`) are left out of it at their
/// defaults, so that the existing settings write the same bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthParams {
    pub preset: Preset,
    pub difficulty: Difficulty,
    pub frames: u32,
    pub seed: u64,
    /// Frame rate of the radar (Hz).
    pub rate_hz: f64,
    pub max_sensor_speed: f64,
    /// Peak yaw rate of the path (rad/s).
    pub max_yaw_rate: f64,
    /// Sensor position ahead of the rotation centre (m): turning at ω adds a lateral
    /// velocity ω × offset that the forward-only compensation does not remove.
    pub mount_offset: f64,
    pub fov_azimuth_deg: f64,
    pub fov_elevation_deg: f64,
    pub max_range: f64,
    /// Standard deviation of the Doppler noise (m/s).
    pub doppler_noise: f64,
    pub range_noise: f64,
    pub azimuth_noise_deg: f64,
    pub elevation_noise_deg: f64,
    /// Resolution cells: scatterers in one range–azimuth–elevation–Doppler cell give one
    /// detection (0: no merging).
    pub range_resolution: f64,
    pub azimuth_resolution_deg: f64,
    pub elevation_resolution_deg: f64,
    /// Doppler quantisation step (m/s; 0: continuous).
    pub doppler_resolution: f64,
    /// Unambiguous Doppler velocity (m/s): readings wrap into [−v, v) (0: no ambiguity).
    pub doppler_unambiguous: f64,
    /// Detection probability at zero range, falling as exp(−r / detection_range), times
    /// the object's reflectivity (its radar cross-section).
    pub detection_probability: f64,
    pub detection_range: f64,
    pub min_points: usize,
    pub max_points: usize,
    /// Share of a moving object's detections that also appear as a multipath ghost.
    pub ghost_rate: f64,
    /// Horizontal speed (m/s, up to) of the water surface under wave returns, in a random
    /// direction: sea clutter's Doppler spread (0: the surface only bobs).
    pub wave_speed: f64,
    /// Spurious detections per frame with random Doppler.
    pub spurious_per_frame: f64,
    /// Objects slower than this are labelled static.
    pub moving_threshold: f64,
    /// Solid bodies (vehicles, boats, facades) hide what is behind them.
    pub occlusion: bool,
    /// Chance per frame that a new agent (vehicle, cyclist, pedestrian; boat) appears
    /// outside the short dense-traffic episodes; agents stay 25 s.
    pub traffic_per_frame: f64,
    /// Convoy and jam episodes per minute: many vehicles (or boats) at one shared velocity.
    pub convoy_rate: f64,
    /// Vehicles per convoy, fewest and most.
    pub convoy_size: (usize, usize),
    /// Share of the path that is sparse: bridges and empty wide roads, or open water far
    /// from the shore.
    pub sparse_share: f64,
    /// Odometry as the ground-truth speed: Gaussian noise (m/s) and latency (s).
    pub speed_noise: f64,
    pub speed_latency: f64,
    /// Frame classification: a point is consistent with a motion when its Doppler is within
    /// this (m/s) of the motion's; a frame with fewer static-consistent points is sparse.
    pub category_tolerance: f64,
    pub sparse_static_points: usize,
    /// Frames per contiguous split block.
    pub block_frames: u32,
    /// Assign the blocks so that every split holds each frame category in about its share
    /// of the sequence (`stratified`, the hard setting's default: with the pattern, the
    /// demo's validation split held no moving-dominated frame, so nothing chosen on it
    /// could learn them), or in the fixed repeating pattern (`pattern`, the standard setting's
    /// default, with which the datasets before the change were made).
    #[serde(default)]
    pub split_assignment: SplitAssignment,
    /// The sensor profile the values were started from (see [`Sensor`]).
    #[serde(default, skip_serializing_if = "Sensor::is_automotive")]
    pub sensor: Sensor,
    /// Far static structure (none by default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub far_structure: Option<FarStructure>,
    /// Between stops the sensor cruises at a speed drawn from [this, max_sensor_speed] (m/s).
    #[serde(default = "default_min_cruise", skip_serializing_if = "is_default_min_cruise")]
    pub min_cruise_speed: f64,
}

/// The cruise speed's lower end of the settings that existed before it was a parameter.
const MIN_CRUISE: f64 = 1.5;

fn default_min_cruise() -> f64 {
    MIN_CRUISE
}

fn is_default_min_cruise(v: &f64) -> bool {
    *v == MIN_CRUISE
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SplitAssignment {
    #[default]
    Pattern,
    Stratified,
}

impl SynthParams {
    pub fn new(preset: Preset, difficulty: Difficulty, frames: u32, seed: u64) -> Self {
        let water = preset == Preset::Water;
        let hard = difficulty == Difficulty::Hard;
        SynthParams {
            preset,
            difficulty,
            frames,
            seed,
            rate_hz: 10.0,
            max_sensor_speed: if water { 8.0 } else { 15.0 },
            // Hard: city turns and harbour manoeuvres, not only gentle curves.
            max_yaw_rate: match (water, hard) {
                (false, false) => 0.04,
                (true, false) => 0.08,
                (false, true) => 0.2,
                (true, true) => 0.15,
            },
            // A front-bumper radar sits about 3.7 m ahead of a car's rear axle; a bow radar
            // some 4 m ahead of a small boat's pivot point.
            mount_offset: match (water, hard) {
                (_, false) => 0.0,
                (false, true) => 3.7,
                (true, true) => 4.0,
            },
            fov_azimuth_deg: 60.0,
            fov_elevation_deg: 15.0,
            max_range: 80.0,
            doppler_noise: if hard { HARD_DOPPLER_NOISE } else { 0.07 },
            range_noise: 0.05,
            azimuth_noise_deg: 0.5,
            elevation_noise_deg: 1.0,
            // Of the order of a 77 GHz 4D imaging radar's cells.
            range_resolution: if hard { 0.2 } else { 0.0 },
            azimuth_resolution_deg: if hard { 1.0 } else { 0.0 },
            elevation_resolution_deg: if hard { 2.0 } else { 0.0 },
            doppler_resolution: if hard { 0.1 } else { 0.0 },
            doppler_unambiguous: 0.0,
            detection_probability: 0.9,
            detection_range: if hard { HARD_DETECTION_RANGE } else { 35.0 },
            // Standard: ground returns fill every frame to 50 points. Hard: no fill, so a
            // frame over open water or a bridge has only what the radar sees.
            min_points: if hard { 0 } else { 50 },
            max_points: 500,
            ghost_rate: 0.08,
            // Orbital velocities of a slight to moderate sea.
            wave_speed: if hard { 0.6 } else { 0.0 },
            spurious_per_frame: 3.0,
            moving_threshold: 0.3,
            occlusion: hard,
            traffic_per_frame: match (water, hard) {
                (false, false) => 0.08,
                (true, false) => 0.03,
                (false, true) => HARD_TRAFFIC.0,
                (true, true) => HARD_TRAFFIC.1,
            },
            // One episode a minute, 6–15 s long: about a sixth of the time in a convoy.
            convoy_rate: if hard { 1.0 } else { 0.0 },
            convoy_size: if water { (3, 6) } else { (4, 10) },
            sparse_share: match (water, hard) {
                (_, false) => 0.0,
                (false, true) => 0.15,
                (true, true) => 0.3,
            },
            speed_noise: if hard { 0.02 } else { 0.0 },
            speed_latency: 0.0,
            category_tolerance: 0.25,
            sparse_static_points: 30,
            // About eight blocks, so that short sequences give every split some frames, and
            // at least 50 frames each, so that MOS pairs (t, t-a, t-2a at a = 10) fit.
            block_frames: (frames / 8).clamp(50, 100),
            split_assignment: if hard { SplitAssignment::Stratified } else { SplitAssignment::Pattern },
            sensor: Sensor::Automotive,
            far_structure: None,
            min_cruise_speed: MIN_CRUISE,
        }
    }

    /// The parameters of `sensor`, on top of the preset's and the difficulty's world. The
    /// TJ4DRadSet profile's values were set with `scripts/calibrate.sh` against the real
    /// sample's points per frame, range and static Doppler σ (docs/calibration.md), and its
    /// ego speed (about 17 m/s).
    pub fn with_sensor(self, sensor: Sensor) -> Self {
        let hard = self.difficulty == Difficulty::Hard;
        match sensor {
            Sensor::Automotive => self,
            Sensor::Tj4d => SynthParams {
                sensor,
                // The sample drives at 17–18 m/s: an arterial road's cruise, with stops.
                max_sensor_speed: if self.preset == Preset::Water { self.max_sensor_speed } else { 22.0 },
                min_cruise_speed: if self.preset == Preset::Water { self.min_cruise_speed } else { 14.0 },
                max_range: 400.0,
                detection_range: 70.0,
                // On top of the angle noise, which at these speeds is most of it; the hard
                // setting adds a 0.1 m/s quantisation step.
                doppler_noise: if hard { 0.01 } else { 0.03 },
                max_points: 5000,
                // Movers and spurious points about 2 : 1 among the points off the fit, as
                // the sample's boxes hold about two thirds of what a threshold calls
                // moving (scripts/tj4d_boxes.sh), and about 4.5 % of all points off it.
                spurious_per_frame: 30.0,
                traffic_per_frame: 0.12,
                far_structure: Some(FarStructure {
                    // The hard setting's occlusion and resolution cells remove about two
                    // thirds of what the standard setting detects.
                    per_segment: if hard { 30.0 } else { 11.0 },
                    lateral: (10.0, 60.0),
                    height: (3.0, 20.0),
                    reflectivity: 0.8,
                }),
                ..self
            },
        }
    }

    /// Sets parameters from `key=value` pairs (YAML values), as `synth --set` does.
    pub fn with_overrides(self, pairs: &[String]) -> Result<Self> {
        let mut value = serde_yaml::to_value(&self)?;
        for pair in pairs {
            let Some((key, text)) = pair.split_once('=') else {
                bail!("--set `{pair}`: expected key=value, such as doppler_unambiguous=13.9");
            };
            let map = value.as_mapping_mut().expect("parameters serialise to a mapping");
            if !map.contains_key(key) {
                let known: Vec<&str> = map.keys().filter_map(|k| k.as_str()).collect();
                bail!("--set `{pair}`: no parameter `{key}` (the parameters are {})", known.join(", "));
            }
            let parsed: serde_yaml::Value =
                serde_yaml::from_str(text).with_context(|| format!("--set `{pair}`: not a YAML value"))?;
            map.insert(key.into(), parsed);
        }
        let out: SynthParams = serde_yaml::from_value(value).context("--set: a value of the wrong type")?;
        out.validate()?;
        Ok(out)
    }

    /// Every parameter within its range, and the sequence within [`MAX_SYNTH_POINTS`]:
    /// the generator holds a sequence in memory, and a parameter far outside what a radar
    /// does (an infinite range, a trillion spurious points) would take the machine's
    /// memory or time.
    pub fn validate(&self) -> Result<()> {
        if self.frames == 0 {
            bail!("--frames 0: a sequence needs at least one frame");
        }
        let ranges: [(&str, f64, f64, f64); 29] = [
            ("rate_hz", self.rate_hz, 0.1, 1000.0),
            ("max_sensor_speed", self.max_sensor_speed, 0.0, 100.0),
            ("min_cruise_speed", self.min_cruise_speed, 0.0, self.max_sensor_speed),
            ("max_yaw_rate", self.max_yaw_rate, 0.0, 3.0),
            ("mount_offset", self.mount_offset, -20.0, 20.0),
            ("fov_azimuth_deg", self.fov_azimuth_deg, 1.0, 360.0),
            ("fov_elevation_deg", self.fov_elevation_deg, 1.0, 180.0),
            ("max_range", self.max_range, 1.0, 1000.0),
            ("doppler_noise", self.doppler_noise, 0.0, 10.0),
            ("range_noise", self.range_noise, 0.0, 10.0),
            ("azimuth_noise_deg", self.azimuth_noise_deg, 0.0, 30.0),
            ("elevation_noise_deg", self.elevation_noise_deg, 0.0, 30.0),
            ("range_resolution", self.range_resolution, 0.0, 10.0),
            ("azimuth_resolution_deg", self.azimuth_resolution_deg, 0.0, 30.0),
            ("elevation_resolution_deg", self.elevation_resolution_deg, 0.0, 30.0),
            ("doppler_resolution", self.doppler_resolution, 0.0, 10.0),
            ("doppler_unambiguous", self.doppler_unambiguous, 0.0, 1000.0),
            ("detection_probability", self.detection_probability, 0.0, 1.0),
            ("detection_range", self.detection_range, 0.1, 10_000.0),
            ("ghost_rate", self.ghost_rate, 0.0, 1.0),
            ("wave_speed", self.wave_speed, 0.0, 50.0),
            ("spurious_per_frame", self.spurious_per_frame, 0.0, 10_000.0),
            ("moving_threshold", self.moving_threshold, 0.0, 50.0),
            ("traffic_per_frame", self.traffic_per_frame, 0.0, 1.0),
            ("convoy_rate", self.convoy_rate, 0.0, 60.0),
            ("sparse_share", self.sparse_share, 0.0, 1.0),
            ("speed_noise", self.speed_noise, 0.0, 10.0),
            ("speed_latency", self.speed_latency, 0.0, 10.0),
            ("category_tolerance", self.category_tolerance, 0.001, 10.0),
        ];
        for (key, v, lo, hi) in ranges {
            // NaN fails both comparisons.
            if !(v >= lo && v <= hi) {
                bail!("--set {key}={v:?}: must be in [{lo}, {hi}]");
            }
        }
        if let Some(far) = &self.far_structure {
            far.validate()?;
        }
        if self.block_frames == 0 {
            bail!("--set block_frames=0: a split block holds at least one frame");
        }
        let counts = [
            ("max_points", self.max_points, 1, MAX_POINTS_PER_FRAME),
            ("min_points", self.min_points, 0, self.max_points),
            ("convoy_size (fewest)", self.convoy_size.0, 1, self.convoy_size.1),
            ("convoy_size (most)", self.convoy_size.1, 1, 100),
            ("sparse_static_points", self.sparse_static_points, 0, MAX_POINTS_PER_FRAME),
        ];
        for (key, v, lo, hi) in counts {
            if !(lo..=hi).contains(&v) {
                bail!("--set {key}={v}: must be in [{lo}, {hi}]");
            }
        }
        let points = self.frames as u64 * self.max_points as u64;
        if points > MAX_SYNTH_POINTS {
            bail!(
                "{} frames of up to {} points: {points} points, more than the {MAX_SYNTH_POINTS} a generated \
                 sequence may hold (it is built in memory); generate fewer frames or points per frame",
                self.frames,
                self.max_points
            );
        }
        Ok(())
    }
}

impl FarStructure {
    fn validate(&self) -> Result<()> {
        let ranges = [
            ("per_segment", self.per_segment, 0.0, 50.0),
            ("lateral (nearest)", self.lateral.0, 0.0, self.lateral.1),
            ("lateral (farthest)", self.lateral.1, 0.0, 1000.0),
            ("height (lowest)", self.height.0, 0.0, self.height.1),
            ("height (highest)", self.height.1, 0.0, 200.0),
            ("reflectivity", self.reflectivity, 0.0, 1.0),
        ];
        for (key, v, lo, hi) in ranges {
            if !(v >= lo && v <= hi) {
                bail!("--set far_structure: {key} {v:?} must be in [{lo}, {hi}]");
            }
        }
        Ok(())
    }
}

/// The most detections of one generated frame.
pub const MAX_POINTS_PER_FRAME: usize = 100_000;
/// The most detections (frames × max_points) of one generated sequence: about 1 GB in
/// memory and 2 GB of text.
pub const MAX_SYNTH_POINTS: u64 = 50_000_000;

// The hard setting's sensor and traffic, calibrated on real recordings (docs/calibration.md):
// the static Doppler residual, points per frame and the share of points off the ego fit.
const HARD_DOPPLER_NOISE: f64 = 0.05;
const HARD_DETECTION_RANGE: f64 = 60.0;
/// (road, water)
const HARD_TRAFFIC: (f64, f64) = (0.01, 0.01);

/// The repeating pattern of split blocks: 5 of 7 train, 1 val, 1 test.
const PATTERN: [Split; 7] =
    [Split::Train, Split::Train, Split::Val, Split::Train, Split::Train, Split::Test, Split::Train];

/// Contiguous blocks of frames per split (about 70/15/15), so that neighbouring frames
/// never straddle train and test, assigned by `params.split_assignment`.
fn split_blocks(params: &SynthParams, notes: &[FrameNote]) -> BTreeMap<Split, Vec<u32>> {
    let size = params.block_frames.max(1);
    let blocks = params.frames.div_ceil(size) as usize;
    let assignment = match params.split_assignment {
        SplitAssignment::Pattern => (0..blocks).map(|b| PATTERN[b % PATTERN.len()]).collect(),
        SplitAssignment::Stratified => stratified(&block_categories(notes, size, blocks)),
    };
    let mut splits: BTreeMap<Split, Vec<u32>> = Split::ALL.iter().map(|s| (*s, Vec::new())).collect();
    for f in 0..params.frames {
        splits.get_mut(&assignment[(f / size) as usize]).unwrap().push(f);
    }
    splits
}

/// Frames of each category in each block.
fn block_categories(notes: &[FrameNote], size: u32, blocks: usize) -> Vec<[f64; 3]> {
    let mut counts = vec![[0.0; 3]; blocks];
    for n in notes {
        let c = Category::ALL.iter().position(|&c| c == n.category).expect("a known category");
        counts[(n.frame / size) as usize][c] += 1.0;
    }
    counts
}

/// Blocks to splits so that each split's frames of every category come near the
/// pattern's share (5/7, 1/7, 1/7) of that category. Blocks go richest in a rare category
/// first (relative to that category's total), each to the split least filled in that
/// category relative to its target, among the splits it does not push more than a block
/// past their share of all frames.
fn stratified(blocks: &[[f64; 3]]) -> Vec<Split> {
    let share = |s: Split| PATTERN.iter().filter(|&&p| p == s).count() as f64 / PATTERN.len() as f64;
    let totals: [f64; 3] = std::array::from_fn(|c| blocks.iter().map(|b| b[c]).sum::<f64>().max(1.0));
    let frames: f64 = blocks.iter().flatten().sum();
    let largest = blocks.iter().map(|b| b.iter().sum::<f64>()).fold(0.0, f64::max);
    let dominant = |b: &[f64; 3]| (0..3).max_by(|&x, &y| (b[x] / totals[x]).total_cmp(&(b[y] / totals[y]))).unwrap();
    let mut order: Vec<usize> = (0..blocks.len()).collect();
    order.sort_by(|&i, &j| {
        let (ci, cj) = (dominant(&blocks[i]), dominant(&blocks[j]));
        (blocks[j][cj] / totals[cj]).total_cmp(&(blocks[i][ci] / totals[ci])).then(i.cmp(&j))
    });
    let mut held: BTreeMap<Split, [f64; 3]> = Split::ALL.iter().map(|&s| (s, [0.0; 3])).collect();
    let mut out = vec![Split::Train; blocks.len()];
    for i in order {
        let c = dominant(&blocks[i]);
        let size: f64 = blocks[i].iter().sum();
        let fits = |s: Split| held[&s].iter().sum::<f64>() + size <= share(s) * frames + largest;
        let fill =
            |s: Split| (held[&s][c] / (share(s) * totals[c]), held[&s].iter().sum::<f64>() / (share(s) * frames));
        let open: Vec<Split> = Split::ALL.into_iter().filter(|&s| fits(s)).collect();
        let candidates = if open.is_empty() { Split::ALL.to_vec() } else { open };
        let best = candidates
            .into_iter()
            .min_by(|&a, &b| {
                let (fa, fb) = (fill(a), fill(b));
                fa.0.total_cmp(&fb.0).then(fa.1.total_cmp(&fb.1))
            })
            .expect("a split");
        for (k, n) in blocks[i].iter().enumerate() {
            held.get_mut(&best).unwrap()[k] += n;
        }
        out[i] = best;
    }
    out
}

/// A generated sequence: frames, split lists, metadata, the per-frame categories and the
/// sensor's true motion.
pub struct Synthetic {
    pub frames: Vec<Frame>,
    pub splits: BTreeMap<Split, Vec<u32>>,
    pub meta: LayoutMeta,
    pub notes: Vec<FrameNote>,
    pub motion: Vec<Motion>,
    /// Each frame's points' origins, in their order.
    pub origins: Vec<Vec<Origin>>,
}

impl Synthetic {
    /// Writes the dataset folder (never replacing one), `frames.csv`, `motion.csv` and
    /// `origins.csv` included.
    pub fn write(&self, dst: &Path) -> Result<()> {
        let csv = categories::to_csv(&self.notes);
        let motion = motion::to_csv(&self.motion);
        let origins = origins::to_csv(self.frames.iter().map(|f| f.number).zip(self.origins.iter().map(Vec::as_slice)));
        let extra =
            [(categories::FILE, csv.as_str()), (motion::FILE, motion.as_str()), (origins::FILE, origins.as_str())];
        super::moseve::write_with(dst, &self.frames, &self.splits, &self.meta, &extra)
    }

    pub fn count(&self, category: Category) -> usize {
        self.notes.iter().filter(|n| n.category == category).count()
    }

    /// The dataset in memory, as reading the written folder would give it.
    pub fn into_dataset(self) -> super::Dataset {
        let origins = self.frames.iter().map(|f| f.number).zip(self.origins).collect();
        super::Dataset {
            root: "<memory>".into(),
            meta: self.meta,
            frames: self.frames.into_iter().map(|f| (f.number, f)).collect(),
            splits: self.splits,
            categories: self.notes.iter().map(|n| (n.frame, n.category)).collect(),
            motion: (0..).zip(self.motion).collect(),
            origins,
        }
    }
}

/// Generates the frames, split lists, metadata and categories of a synthetic sequence.
pub fn generate(params: &SynthParams) -> Synthetic {
    let mut rng = Rng::new(params.seed);
    let poses = world::trajectory(params, &mut rng);
    let path = world::Path::new(&poses, params.rate_hz);
    let (mut objects, walls) = world::static_world(params, &path, &mut rng);
    objects.extend(world::spawn_agents(params, &poses, &mut rng));
    objects.extend(world::convoys(params, &path, &poses));
    let speeds = odometry(params, &poses);
    let mut frames = Vec::with_capacity(poses.len());
    let mut notes = Vec::with_capacity(poses.len());
    let mut origins: Vec<Vec<Origin>> = Vec::with_capacity(poses.len());
    let motion = poses
        .iter()
        .map(|p| {
            let [lateral, forward, vertical] = sensor::sensor_velocity(params, p);
            Motion { forward, lateral, vertical, yaw_rate: p.yaw_rate }
        })
        .collect();
    for (i, pose) in poses.iter().enumerate() {
        let scan = sensor::detect_frame(params, i, pose, &path, &objects, &walls, &mut rng);
        let points: Vec<[f32; 4]> = scan.detections.iter().map(|d| d.point).collect();
        let labels: Vec<u8> = scan.detections.iter().map(|d| (d.origin == Origin::Mover) as u8).collect();
        origins.push(scan.detections.iter().map(|d| d.origin).collect());
        notes.push(classify(params, i as u32, &points, &labels, &scan));
        frames.push(Frame { number: i as u32, labels: Some(labels), points, ego_speed: Some(speeds[i] as f32) });
    }
    let mut extra = BTreeMap::new();
    extra.insert("generator".to_string(), serde_yaml::to_value(params).expect("params serialise"));
    let share = |c: Category| notes.iter().filter(|n| n.category == c).count() as f64 / notes.len().max(1) as f64;
    let shares: BTreeMap<String, f64> =
        Category::ALL.iter().map(|&c| (c.name().to_string(), (share(c) * 1000.0).round() / 1000.0)).collect();
    extra.insert("category_shares".to_string(), serde_yaml::to_value(shares).expect("shares serialise"));
    let meta = LayoutMeta { source: "synth".into(), labels: LabelKind::Truth, speed: true, extra };
    let splits = split_blocks(params, &notes);
    Synthetic { frames, splits, meta, notes, motion, origins }
}

const ODOMETRY_STREAM: u64 = 0x0d0;

/// The speed written as ground truth: the true forward speed `speed_latency` seconds ago
/// (linearly interpolated), plus Gaussian noise, never negative, as wheel odometry reports it.
fn odometry(params: &SynthParams, poses: &[world::Pose]) -> Vec<f64> {
    let mut rng = Rng::derive(params.seed, &[ODOMETRY_STREAM]);
    let lag = params.speed_latency * params.rate_hz;
    (0..poses.len())
        .map(|i| {
            let at = (i as f64 - lag).max(0.0);
            let (k, frac) = (at.floor() as usize, at.fract());
            let next = poses[(k + 1).min(poses.len() - 1)].speed;
            let speed = poses[k].speed * (1.0 - frac) + next * frac;
            if params.speed_noise > 0.0 {
                (speed + params.speed_noise * rng.normal()).max(0.0)
            } else {
                speed
            }
        })
        .collect()
}

/// A frame's category from its measured points, as a Doppler consensus method sees them:
/// how many points are consistent with the true ego motion, and how many with the motion
/// of the best-supported moving object. The frame is moving-dominated where a moving
/// object's motion explains more points than the ego motion does and most of those points
/// are moving (a slow pedestrian's motion also explains much of the static world).
fn classify(params: &SynthParams, frame: u32, points: &[[f32; 4]], labels: &[u8], scan: &sensor::Scan) -> FrameNote {
    // (consistent points, of which moving)
    let consistent = |motion: [f64; 2]| {
        points
            .iter()
            .zip(labels)
            .filter(|(p, _)| {
                let (x, y, z, v) = (p[0] as f64, p[1] as f64, p[2] as f64, p[3] as f64);
                let xy = x.hypot(y);
                if xy < 1e-6 {
                    return false;
                }
                // The Doppler in the XY plane, as the baselines and the network read it.
                let in_plane = v * (xy * xy + z * z).sqrt() / xy;
                (in_plane - (motion[0] * x + motion[1] * y) / xy).abs() < params.category_tolerance
            })
            .fold((0, 0), |(n, m), (_, &l)| (n + 1, m + l as usize))
    };
    let (static_set, _) = consistent(scan.static_motion);
    let (largest_moving_set, moving_in_it) = scan.moving_motions.iter().map(|&m| consistent(m)).max().unwrap_or((0, 0));
    let category = if largest_moving_set > static_set && 2 * moving_in_it > largest_moving_set {
        Category::MovingDominated
    } else if static_set < params.sparse_static_points {
        Category::Sparse
    } else {
        Category::Normal
    };
    FrameNote { frame, category, points: points.len(), static_set, largest_moving_set, occluded: scan.occluded }
}

/// Uniformly random radar-like points `B×N×4` from the torch generator: x ±20 m,
/// y 1–50 m, z ±2 m, v −10–4 m/s. For timing and tracing, where no scene is needed.
pub fn uniform_frames(b: i64, n: i64) -> tch::Tensor {
    use tch::{Device, Kind, Tensor};
    let u = Tensor::rand([b, n, 4], (Kind::Float, Device::Cpu));
    u * Tensor::from_slice(&[40f32, 49.0, 4.0, 14.0]) + Tensor::from_slice(&[-20f32, 1.0, -2.0, -10.0])
}
