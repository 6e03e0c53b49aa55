//! What the radar measures of the world in one frame: field of view, range- and
//! RCS-dependent detection, occlusion by solid bodies, measurement noise, resolution cells,
//! Doppler quantisation and ambiguity, multipath ghosts and clutter.

use super::world::{dot, forward, right, Footprint, Object, Path, Placement, Pose, Wall};
use super::{Preset, SynthParams};
use crate::data::origins::Origin;
use crate::rng::Rng;
use std::collections::HashSet;
use std::f64::consts::PI;

const SENSOR_HEIGHT: f64 = 0.8;
/// How far (m) a ray may run inside a solid body before the point it reaches counts as
/// hidden: a point on the body's near surface stays visible.
const OCCLUSION_MARGIN: f64 = 0.35;

/// One detection, and what it is a return of (its label: moving where a mover's).
pub(super) struct Detection {
    pub point: [f32; 4],
    pub origin: Origin,
}

/// A frame's detections, and what the frame classification needs to know about it.
pub(super) struct Scan {
    pub detections: Vec<Detection>,
    /// Scatterers in the field of view that a solid body hid.
    pub occluded: usize,
    /// The relative velocity (sensor axes, x right, y forward) of the static world, and of
    /// each moving object that has detections.
    pub static_motion: [f64; 2],
    pub moving_motions: Vec<[f64; 2]>,
}

/// The sensor: mounted `mount_offset` ahead of the rotation centre on the path, so that a
/// turn adds a lateral velocity ω × offset (to the left when turning left).
struct Sensor {
    xy: [f64; 2],
    heading: f64,
    /// Velocity in sensor axes (right, forward, up).
    velocity: [f64; 3],
}

fn sensor(params: &SynthParams, p: &Pose) -> Sensor {
    let f = forward(p.heading);
    let l = params.mount_offset;
    Sensor { xy: [p.xy[0] + l * f[0], p.xy[1] + l * f[1]], heading: p.heading, velocity: sensor_velocity(params, p) }
}

/// The sensor's true velocity in its own axes (right, forward, up): the path's speed, and
/// the lateral ω × mount offset of a turn.
pub(super) fn sensor_velocity(params: &SynthParams, p: &Pose) -> [f64; 3] {
    [-p.yaw_rate * params.mount_offset, p.speed, 0.0]
}

/// Sensor-frame position of a world point at height `z`.
fn to_sensor(s: &Sensor, xy: [f64; 2], z: f64) -> [f64; 3] {
    let d = [xy[0] - s.xy[0], xy[1] - s.xy[1]];
    [dot(d, right(s.heading)), dot(d, forward(s.heading)), z - SENSOR_HEIGHT]
}

fn in_view(params: &SynthParams, s: [f64; 3]) -> bool {
    let r = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
    if !(0.5..=params.max_range).contains(&r) || s[1] <= 0.0 {
        return false;
    }
    let az = s[0].atan2(s[1]).abs().to_degrees();
    let el = (s[2] / r).asin().abs().to_degrees();
    az <= params.fov_azimuth_deg && el <= params.fov_elevation_deg
}

/// The measured Doppler: quantised to the Doppler resolution and, where the radar has an
/// unambiguous velocity, wrapped into [−v_max, v_max).
fn doppler_reading(params: &SynthParams, d: f64) -> f64 {
    let mut d = d;
    if params.doppler_resolution > 0.0 {
        d = (d / params.doppler_resolution).round() * params.doppler_resolution;
    }
    if params.doppler_unambiguous > 0.0 {
        let v = params.doppler_unambiguous;
        d = (d + v).rem_euclid(2.0 * v) - v;
    }
    d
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
    let d = doppler_reading(params, doppler);
    [(horizontal * az.sin()) as f32, (horizontal * az.cos()) as f32, (rn * el.sin()) as f32, d as f32]
}

/// A solid body placed in the world for one frame.
struct Occluder {
    index: usize,
    at: Placement,
    body: Footprint,
}

/// Whether the ray from the sensor to `xy` at height `z` runs through a solid body before
/// reaching the point: a 2-D slab test against the body's footprint, then the ray's
/// height where it enters against the body's height.
fn hidden(from: [f64; 2], xy: [f64; 2], z: f64, own: usize, occluders: &[Occluder]) -> bool {
    let length = (xy[0] - from[0]).hypot(xy[1] - from[1]);
    if length < 1e-6 {
        return false;
    }
    occluders.iter().filter(|o| o.index != own || o.body.hides_own).any(|o| {
        let local = |p: [f64; 2]| {
            let d = [p[0] - o.at.centre[0], p[1] - o.at.centre[1]];
            [dot(d, right(o.at.heading)), dot(d, forward(o.at.heading))]
        };
        let (a, b) = (local(from), local(xy));
        let half = [o.body.width / 2.0, o.body.length / 2.0];
        let (mut enter, mut exit) = (f64::NEG_INFINITY, f64::INFINITY);
        for k in 0..2 {
            let d = b[k] - a[k];
            if d.abs() < 1e-12 {
                if a[k].abs() > half[k] {
                    return false;
                }
                continue;
            }
            let (t1, t2) = ((-half[k] - a[k]) / d, (half[k] - a[k]) / d);
            enter = enter.max(t1.min(t2));
            exit = exit.min(t1.max(t2));
        }
        let enter = enter.max(0.0);
        if enter > exit || enter >= 1.0 - OCCLUSION_MARGIN / length {
            return false;
        }
        SENSOR_HEIGHT + (z - SENSOR_HEIGHT) * enter < o.body.height
    })
}

/// The objects present at time `t` and near enough to be seen, with their placement.
fn nearby(params: &SynthParams, sensor: &Sensor, t: f64, path: &Path, world: &[Object]) -> Vec<(usize, Placement)> {
    world
        .iter()
        .enumerate()
        .filter(|(_, o)| o.born <= t && o.until >= t)
        .map(|(k, o)| (k, o.at(t, path)))
        .filter(|(_, at)| {
            let rough = to_sensor(sensor, at.centre, 0.0);
            rough[0].hypot(rough[1]) <= params.max_range + 20.0
        })
        .collect()
}

pub(super) fn detect_frame(
    params: &SynthParams,
    i: usize,
    pose: &Pose,
    path: &Path,
    world: &[Object],
    walls: &[Wall],
    rng: &mut Rng,
) -> Scan {
    let t = i as f64 / params.rate_hz;
    let sensor = sensor(params, pose);
    let v_sensor = sensor.velocity;
    let mut out = Vec::new();
    let mut ghosts = Vec::new();
    let mut moving_motions = Vec::new();
    let mut occluded = 0;
    let near = nearby(params, &sensor, t, path, world);
    let occluders: Vec<Occluder> = near
        .iter()
        .filter_map(|&(index, at)| world[index].footprint.map(|body| Occluder { index, at, body }))
        .collect();
    for &(index, at) in &near {
        let obj = &world[index];
        let v_obj = [dot(at.velocity, right(sensor.heading)), dot(at.velocity, forward(sensor.heading))];
        let moving = obj.moving(params.moving_threshold);
        let origin = match (moving, obj.speed() > 0.0) {
            (true, _) => Origin::Mover,
            (false, true) => Origin::Slow,
            (false, false) => Origin::World,
        };
        let v_rel2 = [v_obj[0] - v_sensor[0], v_obj[1] - v_sensor[1]];
        let (r_dir, f_dir) = (right(at.heading), forward(at.heading));
        let detected_before = out.len();
        for sc in &obj.scatterers {
            let xy = [
                at.centre[0] + sc[0] * r_dir[0] + sc[1] * f_dir[0],
                at.centre[1] + sc[0] * r_dir[1] + sc[1] * f_dir[1],
            ];
            let s = to_sensor(&sensor, xy, sc[2]);
            if !in_view(params, s) {
                continue;
            }
            if params.occlusion && hidden(sensor.xy, xy, sc[2], index, &occluders) {
                occluded += 1;
                continue;
            }
            let range = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
            let p_det = params.detection_probability * obj.reflectivity * (-range / params.detection_range).exp();
            if !rng.chance(p_det) {
                continue;
            }
            let vz = if obj.bob > 0.0 { obj.bob * (2.0 * PI * t / 3.0 + sc[2]).sin() } else { 0.0 };
            let v_rel = [v_rel2[0], v_rel2[1], vz - v_sensor[2]];
            out.push(Detection { point: measure(params, s, v_rel, rng), origin });
            if moving && rng.chance(params.ghost_rate) {
                ghosts.push((xy, sc[2], v_rel));
            }
        }
        if moving && out.len() > detected_before {
            moving_motions.push(v_rel2);
        }
    }
    multipath(params, &sensor, walls, ghosts, rng, &mut out);
    if params.range_resolution > 0.0 {
        merge_cells(params, &mut out);
    }
    clutter(params, v_sensor, rng, &mut out);
    if out.len() > params.max_points {
        rng.shuffle(&mut out);
        out.truncate(params.max_points);
    }
    Scan { detections: out, occluded, static_motion: [-v_sensor[0], -v_sensor[1]], moving_motions }
}

/// A point seen by the sensor: world position, height and relative velocity.
type Echo = ([f64; 2], f64, [f64; 3]);

/// Multipath: the echo of a moving object bounced off a wall appears mirrored behind it,
/// with the object's Doppler. LiDAR sees nothing there: labelled static.
fn multipath(
    params: &SynthParams,
    sensor: &Sensor,
    walls: &[Wall],
    ghosts: Vec<Echo>,
    rng: &mut Rng,
    out: &mut Vec<Detection>,
) {
    for (xy, z, v_rel) in ghosts {
        let Some(w) = walls.iter().min_by(|a, b| dist_to(a, xy).total_cmp(&dist_to(b, xy))) else {
            continue;
        };
        let n = right(w.heading);
        let d = dot([xy[0] - w.point[0], xy[1] - w.point[1]], n);
        let mirrored = [xy[0] - 2.0 * d * n[0], xy[1] - 2.0 * d * n[1]];
        let s = to_sensor(sensor, mirrored, z);
        if in_view(params, s) {
            out.push(Detection { point: measure(params, s, v_rel, rng), origin: Origin::Ghost });
        }
    }
}

/// Scatterers that fall into one range–azimuth–elevation–Doppler cell are one detection
/// to a radar: the first one found is kept.
fn merge_cells(params: &SynthParams, dets: &mut Vec<Detection>) {
    let cell = |p: &[f32; 4]| {
        let (x, y, z, v) = (p[0] as f64, p[1] as f64, p[2] as f64, p[3] as f64);
        let r = (x * x + y * y + z * z).sqrt();
        let bin = |value: f64, step: f64| if step > 0.0 { (value / step).round() as i64 } else { 0 };
        (
            bin(r, params.range_resolution),
            bin(x.atan2(y).to_degrees(), params.azimuth_resolution_deg),
            bin((z / r.max(1e-9)).asin().to_degrees(), params.elevation_resolution_deg),
            bin(v, params.doppler_resolution.max(0.05)),
        )
    };
    let mut seen = HashSet::new();
    dets.retain(|d| seen.insert(cell(&d.point)));
}

fn dist_to(w: &Wall, xy: [f64; 2]) -> f64 {
    dot([xy[0] - w.point[0], xy[1] - w.point[1]], right(w.heading)).abs()
}

/// Ground or wave returns (static Doppler, or small random Doppler on water) up to the
/// minimum point count, plus spurious detections with random Doppler. All static.
fn clutter(params: &SynthParams, v_sensor: [f64; 3], rng: &mut Rng, out: &mut Vec<Detection>) {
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
        let mut v_rel = [-v_sensor[0], -v_sensor[1], 0.0];
        if water {
            v_rel[2] = rng.uniform(-0.5, 0.5);
            if params.wave_speed > 0.0 {
                let (dir, speed) = (rng.uniform(0.0, 2.0 * PI), rng.uniform(0.0, params.wave_speed));
                v_rel[0] += speed * dir.cos();
                v_rel[1] += speed * dir.sin();
            }
        }
        let mut point = measure(params, s, v_rel, rng);
        let mut origin = Origin::Clutter;
        if k >= wanted {
            point[3] = doppler_reading(params, rng.uniform(-12.0, 12.0)) as f32;
            origin = Origin::Spurious;
        }
        out.push(Detection { point, origin });
    }
}

#[cfg(test)]
mod tests {
    use super::super::world::{boxes, still, Footprint, Motion, Object, Path, Pose};
    use super::super::{Difficulty, Preset, SynthParams};
    use super::*;

    fn solid(xy: [f64; 2], l: f64, w: f64, h: f64, rng: &mut Rng) -> Object {
        let mut o = still(xy, 0.0, boxes(l, w, h, 0.5, rng), 1.0);
        o.footprint = Some(Footprint { length: l, width: w, height: h, hides_own: true });
        o
    }

    /// A lorry 12 m ahead hides a car 35 m ahead in its shadow: the car gets no detection
    /// with occlusion on, and detections with it off.
    #[test]
    fn a_lorry_hides_the_car_behind_it() {
        let mut rng = Rng::new(1);
        let pose = Pose { xy: [0.0, 0.0], heading: 0.0, speed: 5.0, yaw_rate: 0.0 };
        let path = Path::new(&[pose], 10.0);
        let lorry = solid([0.0, 12.0], 12.0, 2.5, 3.5, &mut rng);
        // The car drives away at 10 m/s: its Doppler (+5 m/s) tells its returns from clutter.
        let mut car = solid([0.0, 35.0], 4.5, 1.8, 1.5, &mut rng);
        car.motion = Motion::Straight { origin: [0.0, 35.0], velocity: [0.0, 10.0], heading: 0.0 };
        let world = vec![lorry, car];
        let mut params = SynthParams::new(Preset::Road, Difficulty::Hard, 1, 1);
        params.detection_probability = 1.0;
        params.detection_range = 1e9;
        params.spurious_per_frame = 0.0;
        params.min_points = 0;
        params.range_resolution = 0.0;
        let car_rows = |occlusion: bool| {
            let mut p = params.clone();
            p.occlusion = occlusion;
            let scan = detect_frame(&p, 0, &pose, &path, &world, &[], &mut Rng::new(2));
            scan.detections.iter().filter(|d| d.point[3] > 2.0).count()
        };
        assert!(car_rows(false) > 5, "without occlusion the car is seen");
        assert_eq!(car_rows(true), 0, "the lorry's shadow hides the car");
    }
}
