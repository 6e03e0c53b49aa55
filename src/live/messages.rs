//! A frame's results as the live view's messages: the points as `foxglove.PointCloud`, the
//! moving objects and the ego velocity's arrow as `foxglove.SceneUpdate`, the ego
//! velocity with its σ and the status as JSON (which the app's plot panel reads by field).

use crate::model::EgoEstimate;
use foxglove::schemas::{
    packed_element_field::NumericType, ArrowPrimitive, Color, CubePrimitive, PackedElementField, PointCloud, Pose,
    Quaternion, SceneEntity, SceneUpdate, Timestamp, Vector3,
};
use serde::Serialize;

/// One frame as it is served, in the reader's axes (x right, y forward, z up) under the
/// frame id of the recording (or "radar").
pub struct LiveFrame<'a> {
    pub number: u32,
    pub stamp_ns: i64,
    pub frame_id: &'a str,
    /// None for a frame the stream has no history for yet.
    pub predicted: Option<Predicted<'a>>,
}

/// A predicted frame's results.
pub struct Predicted<'a> {
    pub estimate: &'a EgoEstimate,
    /// σ₂ / σ: the σ for 2σ and 3σ is this times the estimate's σ.
    pub sigma_tail: f32,
    /// Why the estimate is flagged (`infer`'s flags), if it is.
    pub flag: Option<&'static str>,
    /// Every point with its moving probability.
    pub rows: &'a [([f32; 4], f32)],
    /// Each point's Doppler with the ego velocity taken out.
    pub compensated: Vec<f32>,
    pub objects: Vec<Object>,
}

impl<'a> Predicted<'a> {
    pub fn new(
        estimate: &'a EgoEstimate,
        sigma_tail: f32,
        flag: Option<&'static str>,
        rows: &'a [([f32; 4], f32)],
        object_radius: f64,
        doppler: crate::egomotion::Doppler,
    ) -> Predicted<'a> {
        let points: Vec<[f32; 4]> = rows.iter().map(|(p, _)| *p).collect();
        let v = estimate.velocity();
        let compensated = doppler.compensated_planar(&points, [v.lateral as f64, v.forward as f64]);
        Predicted { estimate, sigma_tail, flag, rows, compensated, objects: objects(rows, object_radius) }
    }
}

/// A moving object: the box around a cluster of points called moving.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    pub center: [f32; 3],
    pub size: [f32; 3],
    pub points: usize,
}

/// The smallest box edge drawn (m): a one-point object is still seen.
const MIN_EDGE: f32 = 0.2;

/// The points called moving (probability above 0.5), joined by single linkage within
/// `radius` m, each cluster's axis-aligned box: largest first.
pub fn objects(rows: &[([f32; 4], f32)], radius: f64) -> Vec<Object> {
    let moving: Vec<[f32; 4]> = rows.iter().filter(|(_, p)| *p > 0.5).map(|(x, _)| *x).collect();
    let roots = crate::baselines::clusters(&moving, radius);
    let mut boxes: std::collections::BTreeMap<usize, ([f32; 3], [f32; 3], usize)> = Default::default();
    for (x, r) in moving.iter().zip(roots) {
        let b = boxes.entry(r).or_insert(([f32::INFINITY; 3], [f32::NEG_INFINITY; 3], 0));
        for (k, &c) in x[..3].iter().enumerate() {
            b.0[k] = b.0[k].min(c);
            b.1[k] = b.1[k].max(c);
        }
        b.2 += 1;
    }
    let mut out: Vec<Object> = boxes
        .into_values()
        .map(|(lo, hi, points)| Object {
            center: [0, 1, 2].map(|k| (lo[k] + hi[k]) / 2.0),
            size: [0, 1, 2].map(|k| (hi[k] - lo[k]).max(MIN_EDGE)),
            points,
        })
        .collect();
    out.sort_by_key(|o| std::cmp::Reverse(o.points));
    out
}

fn timestamp(stamp_ns: i64) -> Timestamp {
    let ns = stamp_ns.max(0) as u64;
    Timestamp::new((ns / 1_000_000_000).min(u32::MAX as u64) as u32, (ns % 1_000_000_000) as u32)
}

/// The fields of each point in the cloud's data, little-endian: six float32 and the label
/// as a uint8.
const POINT_FIELDS: [(&str, NumericType); 7] = [
    ("x", NumericType::Float32),
    ("y", NumericType::Float32),
    ("z", NumericType::Float32),
    ("doppler", NumericType::Float32),
    ("doppler_compensated", NumericType::Float32),
    ("moving_prob", NumericType::Float32),
    ("moving", NumericType::Uint8),
];
const POINT_STRIDE: u32 = 6 * 4 + 1;

pub fn point_cloud(frame: &LiveFrame, p: &Predicted) -> PointCloud {
    let mut data = Vec::with_capacity(p.rows.len() * POINT_STRIDE as usize);
    for ((x, prob), compensated) in p.rows.iter().zip(&p.compensated) {
        for v in [x[0], x[1], x[2], x[3], *compensated, *prob] {
            data.extend_from_slice(&v.to_le_bytes());
        }
        data.push((*prob > 0.5) as u8);
    }
    let fields = POINT_FIELDS
        .iter()
        .enumerate()
        .map(|(i, (name, kind))| PackedElementField {
            name: name.to_string(),
            offset: 4 * i as u32,
            r#type: *kind as i32,
        })
        .collect();
    PointCloud {
        timestamp: Some(timestamp(frame.stamp_ns)),
        frame_id: frame.frame_id.to_string(),
        pose: Some(identity()),
        point_stride: POINT_STRIDE,
        fields,
        data: data.into(),
    }
}

fn identity() -> Pose {
    Pose {
        position: Some(Vector3 { x: 0.0, y: 0.0, z: 0.0 }),
        orientation: Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
    }
}

/// The moving objects' boxes (entity `moving_objects`) and the ego velocity as an arrow
/// from the sensor, as long as a second's travel (entity `ego_velocity`); each frame's
/// entities replace the last frame's.
pub fn scene(frame: &LiveFrame, p: &Predicted) -> SceneUpdate {
    let entity = |id: &str| SceneEntity {
        timestamp: Some(timestamp(frame.stamp_ns)),
        frame_id: frame.frame_id.to_string(),
        id: id.to_string(),
        ..Default::default()
    };
    let cubes = p
        .objects
        .iter()
        .map(|o| CubePrimitive {
            pose: Some(Pose {
                position: Some(Vector3 { x: o.center[0] as f64, y: o.center[1] as f64, z: o.center[2] as f64 }),
                ..identity()
            }),
            size: Some(Vector3 { x: o.size[0] as f64, y: o.size[1] as f64, z: o.size[2] as f64 }),
            color: Some(Color { r: 1.0, g: 0.2, b: 0.2, a: 0.4 }),
        })
        .collect();
    let v = p.estimate.velocity();
    // The arrow points along its pose's x axis: turn x onto the velocity (lateral, forward).
    let half = (v.forward as f64).atan2(v.lateral as f64) / 2.0;
    let length = (v.forward as f64).hypot(v.lateral as f64);
    let arrow = ArrowPrimitive {
        pose: Some(Pose {
            orientation: Some(Quaternion { x: 0.0, y: 0.0, z: half.sin(), w: half.cos() }),
            ..identity()
        }),
        shaft_length: length,
        shaft_diameter: 0.15,
        head_length: 0.6,
        head_diameter: 0.4,
        color: Some(if p.flag.is_some() {
            Color { r: 1.0, g: 0.6, b: 0.0, a: 1.0 }
        } else {
            Color { r: 0.2, g: 0.6, b: 1.0, a: 1.0 }
        }),
    };
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![
            SceneEntity { cubes, ..entity("moving_objects") },
            SceneEntity { arrows: vec![arrow], ..entity("ego_velocity") },
        ],
    }
}

/// The ego velocity channel's message.
#[derive(Debug, Serialize)]
pub struct Ego {
    pub frame: u32,
    /// The frame's stamp (s).
    pub time: f64,
    /// Forward speed and its σ (m/s; σ null where the estimator gives none).
    pub speed: f32,
    pub sigma: Option<f32>,
    /// The σ for 2σ and 3σ (the errors are heavy-tailed): 2 `sigma_2` bounds 95 % of them.
    pub sigma_2: Option<f32>,
    pub lateral: Option<f32>,
    pub lateral_sigma: Option<f32>,
    /// Why the estimate is not to be trusted (`sigma` or `jump`), null where it is.
    pub flag: Option<&'static str>,
    pub moving_points: usize,
    pub objects: usize,
}

pub fn ego(frame: &LiveFrame, p: &Predicted) -> Ego {
    let e = p.estimate;
    Ego {
        frame: frame.number,
        time: frame.stamp_ns as f64 * 1e-9,
        speed: e.speed,
        sigma: e.sigma,
        sigma_2: e.sigma.map(|s| s * p.sigma_tail),
        lateral: e.lateral,
        lateral_sigma: e.lateral_sigma,
        flag: p.flag,
        moving_points: p.rows.iter().filter(|(_, prob)| *prob > 0.5).count(),
        objects: p.objects.len(),
    }
}

pub const EGO_SCHEMA: &str = r#"{"type":"object","properties":{"frame":{"type":"integer"},"time":{"type":"number"},"speed":{"type":"number"},"sigma":{"type":["number","null"]},"sigma_2":{"type":["number","null"]},"lateral":{"type":["number","null"]},"lateral_sigma":{"type":["number","null"]},"flag":{"type":["string","null"]},"moving_points":{"type":"integer"},"objects":{"type":"integer"}}}"#;

/// The status channel's message, one per frame, predicted or not.
#[derive(Debug, Clone, Serialize)]
pub struct Status {
    pub frame: u32,
    /// The frame's stamp (s).
    pub time: f64,
    /// Frames published since the view started, this one included: a client that lost
    /// frames in its queue sees the gap.
    pub published: u64,
    /// The pass over the recording (1 unless `--loop`).
    pub pass: u64,
    /// "ok", or why the frame has no prediction.
    pub state: String,
    /// Frames per second over the last `RATE_WINDOW` frames, as published.
    pub rate_hz: f64,
    /// Frames published more than one frame's time after their time at the requested
    /// rate: the pipeline fell behind the recording.
    pub late: u64,
    pub clients: usize,
}

pub const STATUS_SCHEMA: &str = r#"{"type":"object","properties":{"frame":{"type":"integer"},"time":{"type":"number"},"published":{"type":"integer"},"pass":{"type":"integer"},"state":{"type":"string"},"rate_hz":{"type":"number"},"late":{"type":"integer"},"clients":{"type":"integer"}}}"#;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_points_near_each_other_make_one_box_and_static_points_none() {
        let rows = [
            ([0.0, 10.0, 0.0, 1.0], 0.9),
            ([0.5, 10.5, 0.2, 1.0], 0.8),
            ([0.2, 11.0, 0.0, 1.0], 0.7),
            ([20.0, 5.0, 0.0, 1.0], 0.9),
            ([0.1, 10.2, 0.0, 0.0], 0.1),
        ];
        let o = objects(&rows, 1.0);
        assert_eq!(o.len(), 2);
        assert_eq!(o[0].points, 3);
        assert_eq!(o[0].center, [0.25, 10.5, 0.1]);
        assert_eq!(o[0].size, [0.5, 1.0, 0.2]);
        assert_eq!((o[1].points, o[1].size), (1, [MIN_EDGE; 3]));
    }

    #[test]
    fn the_cloud_holds_every_point_with_its_fields_at_their_offsets() {
        let e = EgoEstimate { speed: 2.0, sigma: Some(0.1), lateral: None, lateral_sigma: None };
        // The second point is static, straight ahead: its compensated Doppler is 0.
        let rows = [([1.0, 2.0, 3.0, -1.5], 0.75), ([0.0, 10.0, 0.0, -2.0], 0.25)];
        let p = Predicted::new(&e, 1.0, None, &rows, 1.0, crate::egomotion::Doppler::Radial);
        let frame = LiveFrame { number: 7, stamp_ns: 1_500_000_000, frame_id: "radar", predicted: None };
        let c = point_cloud(&frame, &p);
        assert_eq!(c.data.len(), 2 * POINT_STRIDE as usize);
        let f32_at = |point: usize, field: usize| {
            let at = point * POINT_STRIDE as usize + c.fields[field].offset as usize;
            f32::from_le_bytes(c.data[at..at + 4].try_into().unwrap())
        };
        assert_eq!([f32_at(0, 0), f32_at(0, 1), f32_at(0, 2), f32_at(0, 3)], [1.0, 2.0, 3.0, -1.5]);
        assert_eq!(f32_at(1, 5), 0.25);
        assert!(f32_at(1, 4).abs() < 1e-6 && f32_at(0, 4) != f32_at(0, 3));
        assert_eq!(c.data[POINT_STRIDE as usize - 1], 1);
        assert_eq!(c.data[2 * POINT_STRIDE as usize - 1], 0);
        assert_eq!(c.timestamp, Some(Timestamp::new(1, 500_000_000)));
    }
}
