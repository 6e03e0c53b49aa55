//! A synthetic 4D-radar sequence generator: the built-in dataset that needs no download.
//!
//! A sensor drives along a gently curving path with a speed profile that stops and
//! accelerates. The world holds static structure (facades, guard rails, poles, parked cars;
//! or shorelines, piers and buoys on water) and moving agents (cars, cyclists and
//! pedestrians; or boats). Every detection's Doppler is (v_object − v_sensor) · û plus
//! noise; position noise is applied in range and angle; detection probability falls with
//! range; clutter and multipath ghosts are added and labelled as a LiDAR-based labelling
//! would label them: static unless on a moving object.

use super::{Frame, LabelKind, LayoutMeta, Split};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::f64::consts::PI;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    Road,
    Water,
}

/// Every parameter of a generated dataset; written to its `meta.yaml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthParams {
    pub preset: Preset,
    pub frames: u32,
    pub seed: u64,
    /// Frame rate of the radar (Hz).
    pub rate_hz: f64,
    pub max_sensor_speed: f64,
    /// Peak yaw rate of the path (rad/s).
    pub max_yaw_rate: f64,
    pub fov_azimuth_deg: f64,
    pub fov_elevation_deg: f64,
    pub max_range: f64,
    pub doppler_noise: f64,
    pub range_noise: f64,
    pub azimuth_noise_deg: f64,
    pub elevation_noise_deg: f64,
    /// Detection probability at zero range, falling as exp(−r / detection_range).
    pub detection_probability: f64,
    pub detection_range: f64,
    pub min_points: usize,
    pub max_points: usize,
    /// Share of a moving object's detections that also appear as a multipath ghost.
    pub ghost_rate: f64,
    /// Spurious detections per frame with random Doppler.
    pub spurious_per_frame: f64,
    /// Objects slower than this are labelled static.
    pub moving_threshold: f64,
    /// Frames per contiguous split block.
    pub block_frames: u32,
}

impl SynthParams {
    pub fn new(preset: Preset, frames: u32, seed: u64) -> Self {
        let water = preset == Preset::Water;
        SynthParams {
            preset,
            frames,
            seed,
            rate_hz: 10.0,
            max_sensor_speed: if water { 8.0 } else { 15.0 },
            max_yaw_rate: if water { 0.08 } else { 0.04 },
            fov_azimuth_deg: 60.0,
            fov_elevation_deg: 15.0,
            max_range: 80.0,
            doppler_noise: 0.07,
            range_noise: 0.05,
            azimuth_noise_deg: 0.5,
            elevation_noise_deg: 1.0,
            detection_probability: 0.9,
            detection_range: 35.0,
            min_points: 50,
            max_points: 500,
            ghost_rate: 0.08,
            spurious_per_frame: 3.0,
            moving_threshold: 0.3,
            // About eight blocks, so that short sequences give every split some frames, and
            // at least 50 frames each, so that MOS pairs (t, t-a, t-2a at a = 10) fit.
            block_frames: (frames / 8).clamp(50, 100),
        }
    }
}

/// A reflecting point of an object, in the object's frame (x right, y along its heading).
type Scatterers = Vec<[f64; 3]>;

/// An object of the world: static ones have zero velocity.
#[derive(Debug, Clone)]
struct Object {
    /// World position at time `born` and constant world velocity.
    origin: [f64; 2],
    velocity: [f64; 2],
    heading: f64,
    born: f64,
    /// Time after which the object has left the scene.
    until: f64,
    scatterers: Scatterers,
    /// Detection probability factor (radar cross-section).
    reflectivity: f64,
    /// Vertical bobbing (buoys): amplitude of the vertical speed, never labelled moving.
    bob: f64,
}

impl Object {
    fn position(&self, t: f64) -> [f64; 2] {
        let dt = t - self.born;
        [self.origin[0] + self.velocity[0] * dt, self.origin[1] + self.velocity[1] * dt]
    }

    fn speed(&self) -> f64 {
        self.velocity[0].hypot(self.velocity[1])
    }
}

/// The sensor's state per frame.
#[derive(Debug, Clone, Copy)]
struct Pose {
    xy: [f64; 2],
    /// Heading, counter-clockwise from world +y.
    heading: f64,
    speed: f64,
}

fn forward(h: f64) -> [f64; 2] {
    [-h.sin(), h.cos()]
}

fn right(h: f64) -> [f64; 2] {
    [h.cos(), h.sin()]
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// A point at `lateral` metres to the right of the path pose and `ahead` metres forward.
fn offset(p: &Pose, lateral: f64, ahead: f64) -> [f64; 2] {
    let (f, r) = (forward(p.heading), right(p.heading));
    [p.xy[0] + lateral * r[0] + ahead * f[0], p.xy[1] + lateral * r[1] + ahead * f[1]]
}

/// Smooth speed profile with stops and accelerations, and a slowly varying yaw rate.
fn trajectory(params: &SynthParams, rng: &mut Rng) -> Vec<Pose> {
    let dt = 1.0 / params.rate_hz;
    let mut poses = Vec::with_capacity(params.frames as usize);
    let mut pose = Pose { xy: [0.0, 0.0], heading: 0.0, speed: rng.uniform(0.0, params.max_sensor_speed) };
    let mut target = pose.speed;
    let mut hold = 0.0;
    let yaw_period = rng.uniform(20.0, 40.0);
    let yaw_phase = rng.uniform(0.0, 2.0 * PI);
    for i in 0..params.frames {
        let t = i as f64 * dt;
        poses.push(pose);
        hold -= dt;
        if hold <= 0.0 {
            // A stop now and then, otherwise a new cruise speed.
            target = if rng.chance(0.2) { 0.0 } else { rng.uniform(1.5, params.max_sensor_speed) };
            hold = rng.uniform(3.0, 8.0);
        }
        let accel = (target - pose.speed).clamp(-2.5 * dt, 2.0 * dt);
        pose.speed = (pose.speed + accel).clamp(0.0, params.max_sensor_speed);
        let yaw_rate = params.max_yaw_rate
            * (2.0 * PI * t / yaw_period + yaw_phase).sin()
            * (pose.speed / params.max_sensor_speed).min(1.0);
        pose.heading += yaw_rate * dt;
        let f = forward(pose.heading);
        pose.xy = [pose.xy[0] + f[0] * pose.speed * dt, pose.xy[1] + f[1] * pose.speed * dt];
    }
    poses
}

fn boxes(l: f64, w: f64, h: f64, spacing: f64, rng: &mut Rng) -> Scatterers {
    // Points on the outline of a box, at a few heights: what a radar sees of a vehicle.
    let mut out = Vec::new();
    let n_len = (l / spacing).ceil() as usize;
    let n_wid = (w / spacing).ceil() as usize;
    for z in [0.3 * h, 0.7 * h] {
        for i in 0..=n_len {
            let y = -l / 2.0 + l * i as f64 / n_len as f64;
            out.push([-w / 2.0, y, z]);
            out.push([w / 2.0, y, z]);
        }
        for i in 1..n_wid {
            let x = -w / 2.0 + w * i as f64 / n_wid as f64;
            out.push([x, -l / 2.0, z]);
            out.push([x, l / 2.0, z]);
        }
    }
    // Strong reflectors (wheel houses, plates) add jittered points.
    for _ in 0..3 {
        out.push([rng.uniform(-w / 2.0, w / 2.0), rng.uniform(-l / 2.0, l / 2.0), rng.uniform(0.2, h)]);
    }
    out
}

fn column(height: f64, spacing: f64) -> Scatterers {
    let n = (height / spacing).ceil().max(1.0) as usize;
    (0..n).map(|i| [0.0, 0.0, (i as f64 + 0.5) * height / n as f64]).collect()
}

fn wall(length: f64, height: f64, spacing: f64, rng: &mut Rng) -> Scatterers {
    let n = (length / spacing).ceil() as usize;
    (0..n)
        .flat_map(|i| {
            let y = -length / 2.0 + (i as f64 + 0.5) * length / n as f64;
            let z = rng.uniform(0.2, height);
            [[rng.uniform(-0.1, 0.1), y, z], [rng.uniform(-0.1, 0.1), y, rng.uniform(0.2, height)]]
        })
        .collect()
}

fn still(xy: [f64; 2], heading: f64, scatterers: Scatterers, reflectivity: f64) -> Object {
    Object {
        origin: xy,
        velocity: [0.0, 0.0],
        heading,
        born: 0.0,
        until: f64::INFINITY,
        scatterers,
        reflectivity,
        bob: 0.0,
    }
}

/// Static structure along the whole path.
fn static_world(params: &SynthParams, poses: &[Pose], rng: &mut Rng) -> (Vec<Object>, Vec<Wall>) {
    let mut objects = Vec::new();
    let mut walls = Vec::new();
    let mut travelled = 0.0;
    let mut next_at = 0.0;
    let step = 1.0 / params.rate_hz;
    let stations: Vec<(Pose, f64)> = poses
        .iter()
        .map(|p| {
            let s = travelled;
            travelled += p.speed * step;
            (*p, s)
        })
        .collect();
    // Structure starts behind the first pose and runs past the last one.
    let lead = params.max_range;
    let mut i = 0;
    let end = travelled + lead;
    let mut s = -lead;
    while s < end {
        while i + 1 < stations.len() && stations[i + 1].1 <= s {
            i += 1;
        }
        let base = stations[i].0;
        let ahead = s - stations[i].1;
        let p = Pose { xy: offset(&base, 0.0, ahead), ..base };
        if s >= next_at {
            match params.preset {
                Preset::Road => road_segment(&p, rng, &mut objects, &mut walls),
                Preset::Water => water_segment(&p, rng, &mut objects, &mut walls),
            }
            next_at = s + 10.0;
        }
        s += 1.0;
    }
    (objects, walls)
}

/// A reflecting plane for multipath ghosts: a line in the world through `point` along `heading`.
#[derive(Debug, Clone, Copy)]
struct Wall {
    point: [f64; 2],
    heading: f64,
}

fn road_segment(p: &Pose, rng: &mut Rng, objects: &mut Vec<Object>, walls: &mut Vec<Wall>) {
    for side in [-1.0, 1.0] {
        if rng.chance(0.7) {
            let lateral = side * rng.uniform(8.0, 14.0);
            let xy = offset(p, lateral, 0.0);
            objects.push(still(xy, p.heading, wall(10.0, rng.uniform(3.0, 10.0), 0.8, rng), 0.8));
            walls.push(Wall { point: xy, heading: p.heading });
        }
        if rng.chance(0.4) {
            let xy = offset(p, side * rng.uniform(4.0, 5.0), 0.0);
            objects.push(still(xy, p.heading, (0..10).map(|i| [0.0, i as f64 - 4.5, 0.6]).collect(), 0.6));
        }
        if rng.chance(0.5) {
            let xy = offset(p, side * rng.uniform(5.0, 7.0), rng.uniform(-5.0, 5.0));
            objects.push(still(xy, 0.0, column(rng.uniform(3.0, 6.0), 0.6), 0.9));
        }
        if rng.chance(0.35) {
            let xy = offset(p, side * rng.uniform(3.5, 4.5), rng.uniform(-4.0, 4.0));
            objects.push(still(xy, p.heading, boxes(4.5, 1.8, 1.5, 0.7, rng), 1.0));
        }
        if rng.chance(0.3) {
            // Vegetation: a loose cluster.
            let xy = offset(p, side * rng.uniform(6.0, 12.0), rng.uniform(-5.0, 5.0));
            let pts = (0..8).map(|_| [rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(0.3, 3.0)]).collect();
            objects.push(still(xy, 0.0, pts, 0.4));
        }
    }
}

fn water_segment(p: &Pose, rng: &mut Rng, objects: &mut Vec<Object>, walls: &mut Vec<Wall>) {
    let shore = rng.uniform(20.0, 40.0);
    let xy = offset(p, shore, 0.0);
    objects.push(still(xy, p.heading, wall(10.0, rng.uniform(1.0, 4.0), 0.9, rng), 0.7));
    walls.push(Wall { point: xy, heading: p.heading });
    if rng.chance(0.25) {
        // A pier from the shore towards the water.
        let len = rng.uniform(8.0, 20.0);
        let pts = (0..(len as usize)).map(|i| [-(i as f64), rng.uniform(-1.0, 1.0), rng.uniform(0.5, 1.5)]).collect();
        objects.push(still(xy, p.heading, pts, 0.8));
    }
    if rng.chance(0.3) {
        let xy = offset(p, rng.uniform(-25.0, shore - 5.0), rng.uniform(-5.0, 5.0));
        let mut buoy = still(xy, 0.0, vec![[0.0, 0.0, 0.5], [0.0, 0.0, 1.0]], 1.0);
        buoy.bob = rng.uniform(0.05, 0.2);
        objects.push(buoy);
    }
}

/// Moving agents appear near the sensor over time; some keep pace with it.
fn spawn_agents(params: &SynthParams, poses: &[Pose], rng: &mut Rng) -> Vec<Object> {
    let dt = 1.0 / params.rate_hz;
    let mut agents = Vec::new();
    // Episodes of dense traffic make some frames dominated by moving points.
    let mut crowd_until = -1.0;
    for (i, p) in poses.iter().enumerate() {
        let t = i as f64 * dt;
        if rng.chance(0.004) {
            crowd_until = t + rng.uniform(3.0, 6.0);
        }
        let rate = match (params.preset, t < crowd_until) {
            (_, true) => 0.6,
            (Preset::Road, false) => 0.08,
            (Preset::Water, false) => 0.03,
        };
        if !rng.chance(rate) {
            continue;
        }
        let agent = match params.preset {
            Preset::Road => road_agent(p, t, rng),
            Preset::Water => water_agent(p, t, rng),
        };
        agents.push(agent);
    }
    agents
}

#[allow(clippy::too_many_arguments)]
fn agent(
    p: &Pose,
    t: f64,
    lateral: f64,
    ahead: f64,
    heading: f64,
    speed: f64,
    scatterers: Scatterers,
    reflectivity: f64,
) -> Object {
    let f = forward(heading);
    Object {
        origin: offset(p, lateral, ahead),
        velocity: [f[0] * speed, f[1] * speed],
        heading,
        born: t,
        until: t + 25.0,
        scatterers,
        reflectivity,
        bob: 0.0,
    }
}

fn road_agent(p: &Pose, t: f64, rng: &mut Rng) -> Object {
    let ahead = rng.uniform(5.0, 60.0);
    let kind = rng.f64();
    if kind < 0.25 {
        // The ill-posed case: a car in the next lane at almost the sensor's own speed.
        let speed = (p.speed + rng.uniform(-0.5, 0.5)).max(0.0);
        agent(
            p,
            t,
            3.5 * if rng.chance(0.5) { 1.0 } else { -1.0 },
            ahead,
            p.heading,
            speed,
            boxes(4.5, 1.8, 1.5, 0.6, rng),
            1.0,
        )
    } else if kind < 0.5 {
        let oncoming = rng.chance(0.5);
        let heading = if oncoming { p.heading + PI } else { p.heading };
        let lateral = if oncoming { -3.5 } else { 3.5 };
        agent(p, t, lateral, ahead, heading, rng.uniform(5.0, 18.0), boxes(4.5, 1.8, 1.5, 0.6, rng), 1.0)
    } else if kind < 0.7 {
        let heading = if rng.chance(0.7) { p.heading } else { p.heading + PI };
        agent(p, t, rng.uniform(2.0, 3.0), ahead, heading, rng.uniform(3.0, 7.0), boxes(1.8, 0.5, 1.7, 0.5, rng), 0.5)
    } else {
        // Pedestrians on the sidewalk, some crossing, some waiting (static).
        let crossing = rng.chance(0.3);
        let side = if rng.chance(0.5) { 1.0 } else { -1.0 };
        let heading =
            if crossing { p.heading - side * PI / 2.0 } else { p.heading + if rng.chance(0.5) { 0.0 } else { PI } };
        let speed = if rng.chance(0.15) { 0.0 } else { rng.uniform(0.9, 1.8) };
        agent(p, t, side * rng.uniform(5.5, 7.0), ahead.min(35.0), heading, speed, column(1.7, 0.5), 0.35)
    }
}

fn water_agent(p: &Pose, t: f64, rng: &mut Rng) -> Object {
    let (l, w, h) = if rng.chance(0.6) { (5.0, 2.0, 1.5) } else { (rng.uniform(8.0, 15.0), 3.5, 3.0) };
    let heading = p.heading + rng.uniform(-0.6, 0.6) + if rng.chance(0.4) { PI } else { 0.0 };
    let speed = if rng.chance(0.2) { (p.speed + rng.uniform(-0.4, 0.4)).max(0.0) } else { rng.uniform(2.0, 10.0) };
    agent(p, t, rng.uniform(-20.0, 15.0), rng.uniform(10.0, 60.0), heading, speed, boxes(l, w, h, 1.5, rng), 0.6)
}

/// One detection before labelling.
struct Detection {
    point: [f32; 4],
    moving: bool,
}

/// Sensor-frame position of a world point at height `z`.
fn to_sensor(p: &Pose, xy: [f64; 2], z: f64) -> [f64; 3] {
    let d = [xy[0] - p.xy[0], xy[1] - p.xy[1]];
    [dot(d, right(p.heading)), dot(d, forward(p.heading)), z - SENSOR_HEIGHT]
}

const SENSOR_HEIGHT: f64 = 0.8;

fn in_view(params: &SynthParams, s: [f64; 3]) -> bool {
    let r = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
    if !(0.5..=params.max_range).contains(&r) || s[1] <= 0.0 {
        return false;
    }
    let az = s[0].atan2(s[1]).abs().to_degrees();
    let el = (s[2] / r).asin().abs().to_degrees();
    az <= params.fov_azimuth_deg && el <= params.fov_elevation_deg
}

/// Measures a scatterer at sensor position `s` with relative velocity `v_rel` (sensor
/// axes): the Doppler of the true position, then range and angle noise on the position.
fn measure(params: &SynthParams, s: [f64; 3], v_rel: [f64; 3], rng: &mut Rng) -> [f32; 4] {
    let r = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
    let doppler = (v_rel[0] * s[0] + v_rel[1] * s[1] + v_rel[2] * s[2]) / r + params.doppler_noise * rng.normal();
    let rn = r + params.range_noise * rng.normal();
    let az = s[0].atan2(s[1]) + params.azimuth_noise_deg.to_radians() * rng.normal();
    let el = (s[2] / r).asin() + params.elevation_noise_deg.to_radians() * rng.normal();
    let horizontal = rn * el.cos();
    [(horizontal * az.sin()) as f32, (horizontal * az.cos()) as f32, (rn * el.sin()) as f32, doppler as f32]
}

fn detect_frame(
    params: &SynthParams,
    i: usize,
    pose: &Pose,
    world: &[Object],
    walls: &[Wall],
    rng: &mut Rng,
) -> Vec<Detection> {
    let t = i as f64 / params.rate_hz;
    let v_sensor = [0.0, pose.speed, 0.0];
    let mut out = Vec::new();
    let mut ghosts = Vec::new();
    for obj in world {
        if obj.born > t || obj.until < t {
            continue;
        }
        let centre = obj.position(t);
        let rough = to_sensor(pose, centre, 0.0);
        if rough[0].hypot(rough[1]) > params.max_range + 20.0 {
            continue;
        }
        let v_world = obj.velocity;
        let v_obj = [dot(v_world, right(pose.heading)), dot(v_world, forward(pose.heading))];
        let moving = obj.speed() > params.moving_threshold;
        let (r_dir, f_dir) = (right(obj.heading), forward(obj.heading));
        for sc in &obj.scatterers {
            let xy = [centre[0] + sc[0] * r_dir[0] + sc[1] * f_dir[0], centre[1] + sc[0] * r_dir[1] + sc[1] * f_dir[1]];
            let s = to_sensor(pose, xy, sc[2]);
            if !in_view(params, s) {
                continue;
            }
            let range = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
            let p_det = params.detection_probability * obj.reflectivity * (-range / params.detection_range).exp();
            if !rng.chance(p_det) {
                continue;
            }
            let vz = if obj.bob > 0.0 { obj.bob * (2.0 * PI * t / 3.0 + sc[2]).sin() } else { 0.0 };
            let v_rel = [v_obj[0] - v_sensor[0], v_obj[1] - v_sensor[1], vz];
            out.push(Detection { point: measure(params, s, v_rel, rng), moving });
            if moving && rng.chance(params.ghost_rate) {
                ghosts.push((xy, sc[2], v_rel));
            }
        }
    }
    // Multipath: the echo of a moving object bounced off a wall appears mirrored behind it,
    // with the object's Doppler. LiDAR sees nothing there: labelled static.
    for (xy, z, v_rel) in ghosts {
        let Some(w) = walls.iter().min_by(|a, b| dist_to(a, xy).total_cmp(&dist_to(b, xy))) else {
            continue;
        };
        let n = right(w.heading);
        let d = dot([xy[0] - w.point[0], xy[1] - w.point[1]], n);
        let mirrored = [xy[0] - 2.0 * d * n[0], xy[1] - 2.0 * d * n[1]];
        let s = to_sensor(pose, mirrored, z);
        if in_view(params, s) {
            out.push(Detection { point: measure(params, s, v_rel, rng), moving: false });
        }
    }
    clutter(params, pose, rng, &mut out);
    if out.len() > params.max_points {
        rng.shuffle(&mut out);
        out.truncate(params.max_points);
    }
    out
}

fn dist_to(w: &Wall, xy: [f64; 2]) -> f64 {
    dot([xy[0] - w.point[0], xy[1] - w.point[1]], right(w.heading)).abs()
}

/// Ground or wave returns (static Doppler, or small random Doppler on water) up to the
/// minimum point count, plus spurious detections with random Doppler. All static.
fn clutter(params: &SynthParams, pose: &Pose, rng: &mut Rng, out: &mut Vec<Detection>) {
    let water = params.preset == Preset::Water;
    let spurious = (params.spurious_per_frame * 2.0 * rng.f64()).round() as usize;
    let wanted = params.min_points.saturating_sub(out.len()) + rng.below(15) + if water { 25 } else { 0 };
    for k in 0..wanted + spurious {
        let r = rng.uniform(2.0, if water { 30.0 } else { params.max_range * 0.6 });
        let az = rng.uniform(-params.fov_azimuth_deg, params.fov_azimuth_deg).to_radians();
        let s = [
            r * az.sin(),
            r * az.cos(),
            if water { -SENSOR_HEIGHT + rng.uniform(-0.2, 0.3) } else { rng.uniform(-SENSOR_HEIGHT, 1.0) },
        ];
        let mut v_rel = [0.0, -pose.speed, 0.0];
        if water {
            v_rel[2] = rng.uniform(-0.5, 0.5);
        }
        let mut point = measure(params, s, v_rel, rng);
        if k >= wanted {
            point[3] = rng.uniform(-12.0, 12.0) as f32;
        }
        out.push(Detection { point, moving: false });
    }
}

/// Contiguous blocks of frames per split, in a repeating pattern (about 70/15/15), so that
/// neighbouring frames never straddle train and test.
fn split_blocks(params: &SynthParams) -> BTreeMap<Split, Vec<u32>> {
    const PATTERN: [Split; 7] =
        [Split::Train, Split::Train, Split::Val, Split::Train, Split::Train, Split::Test, Split::Train];
    let mut splits: BTreeMap<Split, Vec<u32>> = Split::ALL.iter().map(|s| (*s, Vec::new())).collect();
    for f in 0..params.frames {
        let block = (f / params.block_frames.max(1)) as usize;
        splits.get_mut(&PATTERN[block % PATTERN.len()]).unwrap().push(f);
    }
    splits
}

/// Generates the frames, split lists and metadata of a synthetic sequence.
pub fn generate(params: &SynthParams) -> (Vec<Frame>, BTreeMap<Split, Vec<u32>>, LayoutMeta) {
    let mut rng = Rng::new(params.seed);
    let poses = trajectory(params, &mut rng);
    let (mut world, walls) = static_world(params, &poses, &mut rng);
    world.extend(spawn_agents(params, &poses, &mut rng));
    let frames = poses
        .iter()
        .enumerate()
        .map(|(i, pose)| {
            let dets = detect_frame(params, i, pose, &world, &walls, &mut rng);
            Frame {
                number: i as u32,
                points: dets.iter().map(|d| d.point).collect(),
                labels: Some(dets.iter().map(|d| d.moving as u8).collect()),
                ego_speed: Some(pose.speed as f32),
            }
        })
        .collect();
    let mut extra = BTreeMap::new();
    extra.insert("generator".to_string(), serde_yaml::to_value(params).expect("params serialise"));
    let meta = LayoutMeta { source: "synth".into(), labels: LabelKind::Truth, speed: true, extra };
    (frames, split_blocks(params), meta)
}

/// Uniformly random radar-like points `B×N×4` from the torch generator: x ±20 m,
/// y 1–50 m, z ±2 m, v −10–4 m/s. For timing and tracing, where no scene is needed.
pub fn uniform_frames(b: i64, n: i64) -> tch::Tensor {
    use tch::{Device, Kind, Tensor};
    let u = Tensor::rand([b, n, 4], (Kind::Float, Device::Cpu));
    u * Tensor::from_slice(&[40f32, 49.0, 4.0, 14.0]) + Tensor::from_slice(&[-20f32, 1.0, -2.0, -10.0])
}
