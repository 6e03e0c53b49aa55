//! ROS 2 bags (MCAP, through Foxglove's `mcap` crate) as a source: radar clouds from a
//! `sensor_msgs/msg/PointCloud2` topic, the ego speed from an odometry or twist topic
//! matched by timestamp, and the radar's mounting from `/tf_static`. `write` (in
//! [`output`]) puts `infer`'s results back into a bag that Foxglove and `ros2 bag play`
//! open.

pub mod cdr;
pub mod msgs;
pub mod output;
mod records;

use super::{Frame, LabelKind, LayoutMeta};
use anyhow::{bail, Context, Result};
use msgs::{PointCloud2, Transform, Twist, TWIST_TYPES};
use records::{read_topics, Topics};
use std::collections::BTreeMap;
use std::path::Path;

pub const POINTCLOUD2: &str = "sensor_msgs/msg/PointCloud2";
const TF: &str = "tf2_msgs/msg/TFMessage";

/// The Doppler field names tried, in order, when none is given.
pub const DOPPLER_NAMES: [&str; 5] = ["v_r", "velocity", "doppler", "radial_velocity", "vr"];

/// What to read from a bag. Every choice left `None` is made from the bag where it is
/// unambiguous, and is an error naming the candidates where it is not.
#[derive(Debug, Clone, clap::Args)]
pub struct BagOptions {
    /// The PointCloud2 topic of the radar (default: the bag's only PointCloud2 topic).
    #[arg(long = "topic")]
    pub topic: Option<String>,
    /// The Doppler field (default: the first of v_r, velocity, doppler, radial_velocity, vr).
    #[arg(long = "doppler-field")]
    pub doppler_field: Option<String>,
    /// Multiplies the Doppler field, for integer encodings (an int16 in cm/s takes 0.01).
    #[arg(long = "doppler-scale", default_value_t = 1.0)]
    pub doppler_scale: f64,
    /// The Odometry, TwistStamped or TwistWithCovarianceStamped topic of the ego speed
    /// (default: the bag's only such topic; none means no ego speeds).
    #[arg(long = "speed-topic")]
    pub speed_topic: Option<String>,
    /// How far (s) the nearest twist may be from a cloud's stamp.
    #[arg(long = "speed-tolerance", default_value_t = 0.05)]
    pub speed_tolerance: f64,
    /// A per-point label field (0 static, nonzero moving); without it, no labels.
    #[arg(long = "label-field")]
    pub label_field: Option<String>,
}

impl Default for BagOptions {
    fn default() -> Self {
        BagOptions {
            topic: None,
            doppler_field: None,
            doppler_scale: 1.0,
            speed_topic: None,
            speed_tolerance: 0.05,
            label_field: None,
        }
    }
}

/// One topic of a bag, as `data inspect` lists it.
#[derive(Debug, Clone)]
pub struct TopicInfo {
    pub topic: String,
    pub schema: String,
    pub encoding: String,
    pub messages: usize,
    /// The PointCloud2 fields of the topic's first message: (name, type, offset, count).
    pub fields: Vec<(String, &'static str, u32, u32)>,
}

/// The bag's topics, their types and message counts, and each PointCloud2 topic's fields.
pub fn inspect(path: &Path) -> Result<Vec<TopicInfo>> {
    let topics = read_topics(path)?;
    topics
        .into_iter()
        .map(|(topic, (schema, encoding, msgs))| {
            let fields = match (schema.as_str(), msgs.first()) {
                (POINTCLOUD2, Some((_, data))) => PointCloud2::decode(data)
                    .with_context(|| format!("{}: topic {topic}, message 0", path.display()))?
                    .fields
                    .iter()
                    .map(|f| (f.name.clone(), f.datatype.name(), f.offset, f.count))
                    .collect(),
                _ => Vec::new(),
            };
            Ok(TopicInfo { topic, schema, encoding, messages: msgs.len(), fields })
        })
        .collect()
}

/// The one topic of `types`, or the named one (checked to be of those types).
fn choose<'a>(
    topics: &'a Topics,
    named: Option<&str>,
    types: &[&str],
    what: &str,
    path: &Path,
) -> Result<Option<&'a str>> {
    let of_type: Vec<&str> =
        topics.iter().filter(|(_, (s, ..))| types.contains(&s.as_str())).map(|(t, _)| t.as_str()).collect();
    match named {
        Some(name) => match topics.get_key_value(name) {
            Some((t, (s, ..))) if types.contains(&s.as_str()) => Ok(Some(t.as_str())),
            Some((_, (s, ..))) => bail!("{}: topic {name} is a {s}, not a {}", path.display(), types.join(" or ")),
            None => bail!("{}: no topic {name}; {what} topics here: {}", path.display(), list(&of_type)),
        },
        None if of_type.len() > 1 => {
            bail!(
                "{}: {} {what} topics ({}); choose one with --{}",
                path.display(),
                of_type.len(),
                of_type.join(", "),
                if what == "radar" { "topic" } else { "speed-topic" }
            )
        }
        None => Ok(of_type.first().copied()),
    }
}

fn list(items: &[&str]) -> String {
    if items.is_empty() {
        "none".into()
    } else {
        items.join(", ")
    }
}

/// A bag read as a recording: frames numbered by their slot at the sensor's rate (so a
/// dropped message leaves a gap the pairing sees), each frame's original header, and
/// counts of everything left out.
#[derive(Debug, Clone)]
pub struct Bag {
    pub frames: Vec<Frame>,
    pub headers: BTreeMap<u32, msgs::Header>,
    /// Each frame's points as the cloud stored them, every field included.
    pub raw: BTreeMap<u32, RawPoints>,
    pub meta: LayoutMeta,
    /// Messages per second on the radar topic, from the median stamp difference.
    pub rate_hz: Option<f64>,
    /// The mounting applied to the points: the sensor in the base frame.
    pub mount: Option<Transform>,
}

/// Reads the radar topic of `path`; `mount` (the sensor in the base frame) replaces the
/// bag's own `/tf_static` where given.
pub fn read(path: &Path, opts: &BagOptions, mount: Option<Transform>) -> Result<Bag> {
    let topics = read_topics(path)?;
    let (topic, clouds) = read_clouds(&topics, opts, path)?;
    let speed_topic = choose(&topics, opts.speed_topic.as_deref(), &TWIST_TYPES, "speed", path)?;
    let twists = read_twists(&topics, speed_topic, path)?;
    let mount = mount.or_else(|| clouds.first().and_then(|c| mount_of(&topics, &c.header.frame_id)));
    let doppler = match (&opts.doppler_field, clouds.first()) {
        (Some(name), _) => name.clone(),
        (None, Some(c)) => {
            doppler_name(c).with_context(|| format!("{}: topic {topic}, message 0", path.display()))?.to_string()
        }
        (None, None) => DOPPLER_NAMES[0].to_string(),
    };
    let rate_hz = rate(&clouds);
    let mut counts = BTreeMap::<&str, usize>::new();
    let (mut frames, mut headers, mut raw) = (Vec::new(), BTreeMap::new(), BTreeMap::new());
    let t0 = clouds.first().map_or(0, |c| c.header.stamp_ns);
    for (i, c) in clouds.iter().enumerate() {
        let number = match rate_hz {
            Some(r) => ((c.header.stamp_ns - t0) as f64 * 1e-9 * r).round() as u32,
            None => i as u32,
        };
        if headers.contains_key(&number) {
            *counts.entry("clouds_sharing_a_slot").or_default() += 1;
            continue;
        }
        let (points, labels, kept) = cloud_points(c, &doppler, opts, mount.as_ref(), path, i)?;
        *counts.entry("non_finite_points").or_default() += c.points() - kept.len();
        let ego_speed =
            nearest(&twists, c.header.stamp_ns, opts.speed_tolerance).map(|t| forward_speed(t, mount.as_ref()));
        if ego_speed.is_none() && !twists.is_empty() {
            *counts.entry("clouds_without_a_twist").or_default() += 1;
        }
        frames.push(Frame { number, points, labels, ego_speed });
        headers.insert(number, c.header.clone());
        raw.insert(number, RawPoints::of(c, &kept));
    }
    let mut extra = BTreeMap::from([
        ("topic".to_string(), serde_yaml::to_value(topic)?),
        ("doppler_field".into(), serde_yaml::to_value(&doppler)?),
        ("doppler_scale".into(), serde_yaml::to_value(opts.doppler_scale)?),
    ]);
    if let Some(t) = speed_topic {
        extra.insert("speed_topic".into(), serde_yaml::to_value(t)?);
        extra.insert("speed_tolerance_s".into(), serde_yaml::to_value(opts.speed_tolerance)?);
    }
    if let Some(m) = &mount {
        let text = format!(
            "{} in {}: translation {:?}, rotation (x, y, z, w) {:?}",
            m.child, m.parent, m.translation, m.rotation
        );
        extra.insert("mount".into(), serde_yaml::to_value(text)?);
    }
    if let Some(r) = rate_hz {
        extra.insert("rate_hz".into(), serde_yaml::to_value(r)?);
    }
    for (k, n) in &counts {
        extra.insert((*k).into(), serde_yaml::to_value(n)?);
    }
    let labels = if opts.label_field.is_some() { LabelKind::Truth } else { LabelKind::None };
    let meta = LayoutMeta { source: "mcap".into(), labels, speed: frames.iter().any(|f| f.ego_speed.is_some()), extra };
    Ok(Bag { frames, headers, raw, meta, rate_hz, mount })
}

/// The radar topic's clouds, decoded and checked, in stamp order.
fn read_clouds<'a>(topics: &'a Topics, opts: &BagOptions, path: &Path) -> Result<(&'a str, Vec<PointCloud2>)> {
    let Some(topic) = choose(topics, opts.topic.as_deref(), &[POINTCLOUD2], "radar", path)? else {
        let all: Vec<String> = topics.iter().map(|(t, (s, ..))| format!("{t} ({s})")).collect();
        let all: Vec<&str> = all.iter().map(|s| s.as_str()).collect();
        bail!("{}: no {POINTCLOUD2} topic; the bag has {}", path.display(), list(&all));
    };
    let (_, encoding, msgs) = &topics[topic];
    if encoding != "cdr" {
        bail!("{}: topic {topic} is encoded as `{encoding}`; only ROS 2's `cdr` is read", path.display());
    }
    let mut clouds = msgs
        .iter()
        .enumerate()
        .map(|(i, (_, data))| {
            PointCloud2::decode(data).with_context(|| format!("{}: topic {topic}, message {i}", path.display()))
        })
        .collect::<Result<Vec<_>>>()?;
    clouds.sort_by_key(|c| c.header.stamp_ns);
    Ok((topic, clouds))
}

fn read_twists(topics: &Topics, topic: Option<&str>, path: &Path) -> Result<Vec<Twist>> {
    let Some(topic) = topic else {
        return Ok(Vec::new());
    };
    let (schema, _, msgs) = &topics[topic];
    let mut twists = msgs
        .iter()
        .enumerate()
        .map(|(i, (_, data))| {
            Twist::decode(schema, data).with_context(|| format!("{}: topic {topic}, message {i}", path.display()))
        })
        .collect::<Result<Vec<_>>>()?;
    twists.sort_by_key(|t| t.header.stamp_ns);
    Ok(twists)
}

/// The static transform whose child is the radar's frame, where `/tf_static` has one.
fn mount_of(topics: &Topics, frame: &str) -> Option<Transform> {
    let (_, _, msgs) = topics.iter().find(|(t, (s, ..))| t.as_str() == "/tf_static" && s == TF)?.1;
    msgs.iter().filter_map(|(_, d)| msgs::decode_tf(d).ok()).flatten().find(|t| t.child == frame)
}

/// Messages per second from the median stamp difference (robust to a dropped message).
fn rate(clouds: &[PointCloud2]) -> Option<f64> {
    let mut dt: Vec<i64> =
        clouds.windows(2).map(|w| w[1].header.stamp_ns - w[0].header.stamp_ns).filter(|&d| d > 0).collect();
    dt.sort_unstable();
    dt.get(dt.len() / 2).map(|&d| 1e9 / d as f64)
}

fn nearest(twists: &[Twist], stamp: i64, tolerance: f64) -> Option<&Twist> {
    let i = twists.partition_point(|t| t.header.stamp_ns < stamp);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|j| twists.get(j))
        .min_by_key(|t| (t.header.stamp_ns - stamp).abs())
        .filter(|t| ((t.header.stamp_ns - stamp).abs() as f64) <= tolerance * 1e9)
}

/// The rotation matrix of a unit quaternion (x, y, z, w).
pub fn rotation(q: [f64; 4]) -> [[f64; 3]; 3] {
    let [x, y, z, w] = q;
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

fn apply(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2])
}

/// The sensor's forward speed over ground. With a mounting, forward is the base frame's x
/// at the sensor (v + ω × t), the axes the points are rotated into; without one, the
/// twist's own x.
fn forward_speed(t: &Twist, mount: Option<&Transform>) -> f32 {
    let Some(m) = mount else { return t.linear[0] as f32 };
    let (w, r) = (t.angular, m.translation);
    (t.linear[0] + w[1] * r[2] - w[2] * r[1]) as f32
}

/// The first of [`DOPPLER_NAMES`] that the cloud has.
fn doppler_name(c: &PointCloud2) -> Result<&'static str> {
    DOPPLER_NAMES.iter().copied().find(|n| c.field(n).is_some()).with_context(|| {
        let names: Vec<&str> = c.fields.iter().map(|f| f.name.as_str()).collect();
        format!(
            "no Doppler field among {} (fields: {}); name it with --doppler-field",
            DOPPLER_NAMES.join(", "),
            names.join(", ")
        )
    })
}

/// A cloud's points, their labels, and the indices of the points kept.
type CloudPoints = (Vec<[f32; 4]>, Option<Vec<u8>>, Vec<usize>);

/// The points of one cloud in this project's axes (x right, y forward, z up; ROS has x
/// forward, y left), rotated by the mounting into the base frame's axes about the sensor;
/// points with a non-finite value are left out (the caller counts them).
fn cloud_points(
    c: &PointCloud2,
    doppler: &str,
    opts: &BagOptions,
    mount: Option<&Transform>,
    path: &Path,
    i: usize,
) -> Result<CloudPoints> {
    let at = format!("{}: message {i} (stamp {} ns)", path.display(), c.header.stamp_ns);
    let names: Vec<&str> = c.fields.iter().map(|f| f.name.as_str()).collect();
    let field =
        |name: &str| c.field(name).with_context(|| format!("{at}: no field `{name}` (fields: {})", names.join(", ")));
    let (x, y, z) = (field("x")?, field("y")?, field("z")?);
    let doppler = field(doppler)?;
    let label = opts.label_field.as_deref().map(field).transpose()?;
    let rot = mount.map(|m| rotation(m.rotation));
    let (mut points, mut labels, mut kept) = (Vec::with_capacity(c.points()), label.map(|_| Vec::new()), Vec::new());
    for p in 0..c.points() {
        let mut xyz = [c.value(x, p), c.value(y, p), c.value(z, p)];
        let v = c.value(doppler, p) * opts.doppler_scale;
        if !xyz.iter().chain([&v]).all(|a| a.is_finite()) {
            continue;
        }
        kept.push(p);
        if let Some(r) = &rot {
            xyz = apply(r, xyz);
        }
        points.push([-xyz[1] as f32, xyz[0] as f32, xyz[2] as f32, v as f32]);
        if let (Some(l), Some(f)) = (labels.as_mut(), label) {
            l.push((c.value(f, p) != 0.0) as u8);
        }
    }
    Ok((points, labels, kept))
}

/// Points as a cloud stored them: its fields, and `point_step` bytes a point, dense (an
/// organised cloud's row padding dropped) and in the order of the frame's points.
#[derive(Debug, Clone, PartialEq)]
pub struct RawPoints {
    pub fields: Vec<msgs::PointField>,
    pub point_step: u32,
    pub is_bigendian: bool,
    pub data: Vec<u8>,
}

impl RawPoints {
    /// The points `kept` of `c`.
    fn of(c: &PointCloud2, kept: &[usize]) -> RawPoints {
        let step = c.point_step as usize;
        let mut data = Vec::with_capacity(kept.len() * step);
        for &p in kept {
            let at = c.offset(p);
            data.extend_from_slice(&c.data[at..at + step]);
        }
        RawPoints { fields: c.fields.clone(), point_step: c.point_step, is_bigendian: c.is_bigendian, data }
    }

    pub fn len(&self) -> usize {
        self.data.len().checked_div(self.point_step as usize).unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
