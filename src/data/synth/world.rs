//! The world of a synthetic sequence: the sensor's path, static structure along it, and
//! moving agents, including the hard setting's convoys and sparse stretches.

use super::{FarStructure, Preset, SynthParams};
use crate::rng::Rng;
use std::f64::consts::PI;

/// A reflecting point of an object, in the object's frame (x right, y along its heading).
pub(super) type Scatterers = Vec<[f64; 3]>;

/// How an object moves.
#[derive(Debug, Clone)]
pub(super) enum Motion {
    /// World position at time `born` and constant world velocity.
    Straight { origin: [f64; 2], velocity: [f64; 2], heading: f64 },
    /// Following the sensor's road at `lateral` metres to its right, starting at arclength
    /// `s0` and driving at `speed` along it (negative: the oncoming direction).
    Road { s0: f64, speed: f64, lateral: f64 },
}

/// The ground footprint and height of an object that hides what is behind it.
#[derive(Debug, Clone, Copy)]
pub(super) struct Footprint {
    pub length: f64,
    pub width: f64,
    pub height: f64,
    /// A vehicle hides its own far side; a facade's rough surface points stay visible.
    pub hides_own: bool,
}

/// An object of the world: static ones have zero velocity.
#[derive(Debug, Clone)]
pub(super) struct Object {
    pub motion: Motion,
    pub born: f64,
    /// Time after which the object has left the scene.
    pub until: f64,
    pub scatterers: Scatterers,
    /// Detection probability factor (radar cross-section).
    pub reflectivity: f64,
    /// Vertical bobbing (buoys): amplitude of the vertical speed, never labelled moving.
    pub bob: f64,
    /// Where the hard setting casts shadows: solid bodies (vehicles, boats, facades).
    pub footprint: Option<Footprint>,
}

/// Where an object is at one time.
#[derive(Debug, Clone, Copy)]
pub(super) struct Placement {
    pub centre: [f64; 2],
    pub heading: f64,
    pub velocity: [f64; 2],
}

impl Object {
    pub fn at(&self, t: f64, path: &Path) -> Placement {
        let dt = t - self.born;
        match self.motion {
            Motion::Straight { origin, velocity, heading } => {
                Placement { centre: [origin[0] + velocity[0] * dt, origin[1] + velocity[1] * dt], heading, velocity }
            }
            Motion::Road { s0, speed, lateral } => {
                let p = path.at(s0 + speed * dt);
                let f = forward(p.heading);
                let heading = if speed < 0.0 { p.heading + PI } else { p.heading };
                Placement { centre: offset(&p, lateral, 0.0), heading, velocity: [f[0] * speed, f[1] * speed] }
            }
        }
    }

    /// Whether the object is labelled moving (its world speed above the threshold).
    pub fn moving(&self, threshold: f64) -> bool {
        self.speed() > threshold
    }

    /// Its speed over the ground (m/s).
    pub fn speed(&self) -> f64 {
        match self.motion {
            Motion::Straight { velocity, .. } => velocity[0].hypot(velocity[1]),
            Motion::Road { speed, .. } => speed.abs(),
        }
    }
}

/// The sensor's path state per frame (its rotation centre).
#[derive(Debug, Clone, Copy)]
pub(super) struct Pose {
    pub xy: [f64; 2],
    /// Heading, counter-clockwise from world +y.
    pub heading: f64,
    pub speed: f64,
    pub yaw_rate: f64,
}

pub(super) fn forward(h: f64) -> [f64; 2] {
    [-h.sin(), h.cos()]
}

pub(super) fn right(h: f64) -> [f64; 2] {
    [h.cos(), h.sin()]
}

pub(super) fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// A point at `lateral` metres to the right of the path pose and `ahead` metres forward.
pub(super) fn offset(p: &Pose, lateral: f64, ahead: f64) -> [f64; 2] {
    let (f, r) = (forward(p.heading), right(p.heading));
    [p.xy[0] + lateral * r[0] + ahead * f[0], p.xy[1] + lateral * r[1] + ahead * f[1]]
}

/// The sensor's path by arclength, extended straight beyond both ends, so that road-bound
/// objects and structure can be placed anywhere along it.
pub(super) struct Path {
    /// Per frame pose and its arclength.
    stations: Vec<(Pose, f64)>,
    /// Arclength after the last frame's step.
    end: f64,
}

impl Path {
    pub fn new(poses: &[Pose], rate_hz: f64) -> Path {
        let mut travelled = 0.0;
        let stations = poses
            .iter()
            .map(|p| {
                let s = travelled;
                travelled += p.speed * (1.0 / rate_hz);
                (*p, s)
            })
            .collect();
        Path { stations, end: travelled }
    }

    pub fn length(&self) -> f64 {
        self.end
    }

    pub fn arclength(&self, frame: usize) -> f64 {
        self.stations[frame].1
    }

    /// The pose at arclength `s`: the last station at or before it, moved straight ahead.
    pub fn at(&self, s: f64) -> Pose {
        let i = self.stations.partition_point(|(_, si)| *si <= s).saturating_sub(1);
        let (base, si) = self.stations[i];
        Pose { xy: offset(&base, 0.0, s - si), ..base }
    }
}

/// Smooth speed profile with stops and accelerations, and a slowly varying yaw rate.
pub(super) fn trajectory(params: &SynthParams, rng: &mut Rng) -> Vec<Pose> {
    let dt = 1.0 / params.rate_hz;
    let mut poses = Vec::with_capacity(params.frames as usize);
    let mut pose =
        Pose { xy: [0.0, 0.0], heading: 0.0, speed: rng.uniform(0.0, params.max_sensor_speed), yaw_rate: 0.0 };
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
            target = if rng.chance(0.2) { 0.0 } else { rng.uniform(params.min_cruise_speed, params.max_sensor_speed) };
            hold = rng.uniform(3.0, 8.0);
        }
        let accel = (target - pose.speed).clamp(-2.5 * dt, 2.0 * dt);
        pose.speed = (pose.speed + accel).clamp(0.0, params.max_sensor_speed);
        // The rate turned at between this frame and the next, recorded with the next.
        pose.yaw_rate = params.max_yaw_rate
            * (2.0 * PI * t / yaw_period + yaw_phase).sin()
            * (pose.speed / params.max_sensor_speed).min(1.0);
        pose.heading += pose.yaw_rate * dt;
        let f = forward(pose.heading);
        pose.xy = [pose.xy[0] + f[0] * pose.speed * dt, pose.xy[1] + f[1] * pose.speed * dt];
    }
    poses
}

pub(super) fn boxes(l: f64, w: f64, h: f64, spacing: f64, rng: &mut Rng) -> Scatterers {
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

pub(super) fn still(xy: [f64; 2], heading: f64, scatterers: Scatterers, reflectivity: f64) -> Object {
    Object {
        motion: Motion::Straight { origin: xy, velocity: [0.0, 0.0], heading },
        born: 0.0,
        until: f64::INFINITY,
        scatterers,
        reflectivity,
        bob: 0.0,
        footprint: None,
    }
}

fn solid(mut o: Object, length: f64, width: f64, height: f64) -> Object {
    o.footprint = Some(Footprint { length, width, height, hides_own: true });
    o
}

/// A reflecting plane for multipath ghosts: a line in the world through `point` along `heading`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Wall {
    pub point: [f64; 2],
    pub heading: f64,
}

/// Static structure along the whole path, every 10 m; in a sparse stretch (the hard
/// setting's bridges and empty wide roads, or open water far from the shore) a segment
/// keeps only what such a place has.
pub(super) fn static_world(params: &SynthParams, path: &Path, rng: &mut Rng) -> (Vec<Object>, Vec<Wall>) {
    let mut objects = Vec::new();
    let mut walls = Vec::new();
    // Separate streams, so that the standard setting draws exactly what it always drew.
    let mut sparse_rng = Rng::derive(params.seed, &[SPARSE_STREAM]);
    let mut sparse_left = 0.0;
    let solids = params.occlusion;
    // From the first pose to a radar range past the last one (the radar looks forward).
    let mut s = 0.0;
    while s < path.length() + params.max_range {
        let p = path.at(s);
        let sparse = params.sparse_share > 0.0 && {
            if sparse_left <= 0.0 && sparse_rng.chance(sparse_start_chance(params.sparse_share)) {
                sparse_left = sparse_rng.uniform(SPARSE_STRETCH.0, SPARSE_STRETCH.1);
            }
            let inside = sparse_left > 0.0;
            sparse_left -= SEGMENT;
            inside
        };
        let before = objects.len();
        match (params.preset, sparse) {
            (Preset::Road, false) => road_segment(&p, rng, &mut objects, &mut walls),
            (Preset::Road, true) => bridge_segment(&p, rng, &mut objects),
            (Preset::Water, false) => water_segment(&p, rng, &mut objects, &mut walls),
            (Preset::Water, true) => open_water_segment(&p, rng, &mut objects),
        }
        if solids {
            for o in &mut objects[before..] {
                if o.footprint.is_none() && o.scatterers.len() > 12 {
                    // Facades and shorelines: 10 m long, thin, as high as their points.
                    let h = o.scatterers.iter().map(|s| s[2]).fold(0.0, f64::max);
                    o.footprint = Some(Footprint { length: 10.0, width: 0.3, height: h, hides_own: false });
                }
            }
        }
        s += SEGMENT;
    }
    if let Some(far) = &params.far_structure {
        objects.extend(far_structure(params, far, path));
    }
    (objects, walls)
}

/// Facades beyond the roadside along the whole path, from their own random stream, so that
/// the settings without them draw what they always drew.
fn far_structure(params: &SynthParams, far: &FarStructure, path: &Path) -> Vec<Object> {
    let mut rng = Rng::derive(params.seed, &[FAR_STREAM]);
    let mut out = Vec::new();
    let mut s = 0.0;
    while s < path.length() + params.max_range {
        let p = path.at(s);
        for side in [-1.0, 1.0] {
            // Whole facades, then one more with the fractional chance.
            let n = far.per_segment.floor() as usize + rng.chance(far.per_segment.fract()) as usize;
            for _ in 0..n {
                let xy = offset(&p, side * rng.uniform(far.lateral.0, far.lateral.1), rng.uniform(-5.0, 5.0));
                let height = rng.uniform(far.height.0, far.height.1);
                // Facades stand at any angle to the road beyond the first row.
                let heading = p.heading + rng.uniform(-0.5, 0.5);
                out.push(still(xy, heading, wall(SEGMENT, height, 0.8, &mut rng), far.reflectivity));
            }
        }
        s += SEGMENT;
    }
    out
}

const SEGMENT: f64 = 10.0;
const SPARSE_STREAM: u64 = 0x5ba5;
const FAR_STREAM: u64 = 0xfa7;
/// Length of one sparse stretch (m): a bridge or an empty stretch of wide road.
const SPARSE_STRETCH: (f64, f64) = (60.0, 200.0);

/// Chance per segment of a sparse stretch starting, so that `share` of the path is sparse.
fn sparse_start_chance(share: f64) -> f64 {
    let segments = (SPARSE_STRETCH.0 + SPARSE_STRETCH.1) / 2.0 / SEGMENT;
    (share / (segments * (1.0 - share).max(1e-3))).min(1.0)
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
            objects.push(guard_rail(p, side * rng.uniform(4.0, 5.0)));
        }
        if rng.chance(0.5) {
            let xy = offset(p, side * rng.uniform(5.0, 7.0), rng.uniform(-5.0, 5.0));
            objects.push(still(xy, 0.0, column(rng.uniform(3.0, 6.0), 0.6), 0.9));
        }
        if rng.chance(0.35) {
            let xy = offset(p, side * rng.uniform(3.5, 4.5), rng.uniform(-4.0, 4.0));
            objects.push(solid(still(xy, p.heading, boxes(4.5, 1.8, 1.5, 0.7, rng), 1.0), 4.5, 1.8, 1.5));
        }
        if rng.chance(0.3) {
            // Vegetation: a loose cluster.
            let xy = offset(p, side * rng.uniform(6.0, 12.0), rng.uniform(-5.0, 5.0));
            let pts = (0..8).map(|_| [rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(0.3, 3.0)]).collect();
            objects.push(still(xy, 0.0, pts, 0.4));
        }
    }
}

fn guard_rail(p: &Pose, lateral: f64) -> Object {
    still(offset(p, lateral, 0.0), p.heading, (0..10).map(|i| [0.0, i as f64 - 4.5, 0.6]).collect(), 0.6)
}

/// A bridge or an empty wide road: at most low guard rails, far apart and weak.
fn bridge_segment(p: &Pose, rng: &mut Rng, objects: &mut Vec<Object>) {
    for side in [-1.0, 1.0] {
        if rng.chance(0.5) {
            let mut rail = guard_rail(p, side * rng.uniform(6.0, 12.0));
            rail.reflectivity = 0.3;
            objects.push(rail);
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
        objects.push(buoy(p, rng, shore - 5.0));
    }
}

fn buoy(p: &Pose, rng: &mut Rng, max_lateral: f64) -> Object {
    let xy = offset(p, rng.uniform(-25.0, max_lateral), rng.uniform(-5.0, 5.0));
    let mut b = still(xy, 0.0, vec![[0.0, 0.0, 0.5], [0.0, 0.0, 1.0]], 1.0);
    b.bob = rng.uniform(0.05, 0.2);
    b
}

/// Open water: the shore is out of range; now and then a buoy.
fn open_water_segment(p: &Pose, rng: &mut Rng, objects: &mut Vec<Object>) {
    if rng.chance(0.15) {
        objects.push(buoy(p, rng, 25.0));
    }
}

/// Moving agents appear near the sensor over time; some keep pace with it.
pub(super) fn spawn_agents(params: &SynthParams, poses: &[Pose], rng: &mut Rng) -> Vec<Object> {
    let dt = 1.0 / params.rate_hz;
    let mut agents = Vec::new();
    // Episodes of dense traffic make some frames dominated by moving points.
    let mut crowd_until = -1.0;
    for (i, p) in poses.iter().enumerate() {
        let t = i as f64 * dt;
        if rng.chance(0.004) {
            crowd_until = t + rng.uniform(3.0, 6.0);
        }
        let rate = if t < crowd_until { 0.6 } else { params.traffic_per_frame };
        if !rng.chance(rate) {
            continue;
        }
        let mut agent = match params.preset {
            Preset::Road => road_agent(p, t, rng),
            Preset::Water => water_agent(p, t, rng),
        };
        if params.occlusion {
            agent.footprint = bounding_footprint(&agent.scatterers);
        }
        agents.push(agent);
    }
    agents
}

/// The footprint of a vehicle or boat from its outline points (none for a pedestrian).
fn bounding_footprint(sc: &Scatterers) -> Option<Footprint> {
    let extent = |k: usize| sc.iter().map(|p| p[k].abs()).fold(0.0, f64::max);
    let (w, l) = (2.0 * extent(0), 2.0 * extent(1));
    (w > 0.4 && l > 1.0).then(|| Footprint { length: l, width: w, height: extent(2) / 0.7, hides_own: true })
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
        motion: Motion::Straight { origin: offset(p, lateral, ahead), velocity: [f[0] * speed, f[1] * speed], heading },
        born: t,
        until: t + 25.0,
        scatterers,
        reflectivity,
        bob: 0.0,
        footprint: None,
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

const CONVOY_STREAM: u64 = 0xc0a5;

/// The hard setting's convoys: episodes (`convoy_rate` a minute) in which many vehicles or
/// boats share one velocity along the road, so that their Doppler can outvote the static
/// world. On the road: a jam or platoon around the sensor at its own speed (the paper's
/// ill-posed case), or an oncoming column. On water: a group of boats travelling together.
pub(super) fn convoys(params: &SynthParams, path: &Path, poses: &[Pose]) -> Vec<Object> {
    let mut rng = Rng::derive(params.seed, &[CONVOY_STREAM]);
    let dt = 1.0 / params.rate_hz;
    let chance = params.convoy_rate / 60.0 * dt;
    let mut out = Vec::new();
    let mut busy_until = -1.0;
    for (i, p) in poses.iter().enumerate() {
        let t = i as f64 * dt;
        if t < busy_until || !rng.chance(chance) {
            continue;
        }
        let duration = rng.uniform(6.0, 15.0);
        busy_until = t + duration;
        let s = path.arclength(i);
        let along = rng.chance(0.6);
        // Along: at the sensor's speed now, so it drives in the column for a while.
        let speed = if along { p.speed.max(rng.uniform(2.0, 6.0)) } else { -rng.uniform(5.0, 14.0) };
        let count = rng.uniform(params.convoy_size.0 as f64, params.convoy_size.1 as f64 + 1.0) as usize;
        for k in 0..count {
            let (lateral, gap) = match (params.preset, along) {
                (Preset::Road, true) => ([-3.5, 0.0, 3.5][k % 3], 9.0),
                (Preset::Road, false) => (-3.5, 10.0),
                (Preset::Water, _) => (rng.uniform(-25.0, 15.0), 12.0),
            };
            let ahead = if lateral == 0.0 { 10.0 } else { -6.0 } + gap * (k / 3) as f64 + rng.uniform(-2.0, 2.0);
            // An oncoming column enters from ahead and meets the sensor during the episode.
            let start = if along { s + ahead } else { s + ahead + duration * (-speed + p.speed) * 0.5 };
            let lorry = params.preset == Preset::Road && rng.chance(0.3);
            let (l, w, h) = match (params.preset, lorry) {
                (Preset::Road, true) => (12.0, 2.5, 3.5),
                (Preset::Road, false) => (4.5, 1.8, 1.5),
                (Preset::Water, _) => (rng.uniform(5.0, 12.0), 2.5, 2.0),
            };
            let spacing = if params.preset == Preset::Water { 1.5 } else { 0.6 };
            let mut o = Object {
                motion: Motion::Road { s0: start, speed, lateral },
                born: t,
                until: t + duration,
                scatterers: boxes(l, w, h, spacing, &mut rng),
                reflectivity: if params.preset == Preset::Water { 0.6 } else { 1.0 },
                bob: 0.0,
                footprint: None,
            };
            if params.occlusion {
                o.footprint = Some(Footprint { length: l, width: w, height: h, hides_own: true });
            }
            out.push(o);
        }
    }
    out
}
