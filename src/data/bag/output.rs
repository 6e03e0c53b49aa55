//! `infer --out OUT.mcap`: the results as a ROS 2 bag. Per frame, the input cloud with a
//! moving probability and a label per point (`/radarmoseve/moving_points`, PointCloud2)
//! and the ego velocity with its variance (`/radarmoseve/ego_velocity`,
//! TwistWithCovarianceStamped), under the input's own stamps and frame ids; the
//! per-frame table and the run's choices as attachments.

use super::msgs::{self, Datatype, Header, PointCloud2, PointField, Transform, Twist};
use super::RawPoints;
use crate::model::EgoEstimate;
use anyhow::{ensure, Context, Result};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

pub const CLOUD_TOPIC: &str = "/radarmoseve/moving_points";
pub const VELOCITY_TOPIC: &str = "/radarmoseve/ego_velocity";

pub struct OutBag {
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    cloud: u16,
    velocity: u16,
    sequence: u32,
}

/// The fields this writer appends to each input point: the moving probability (float32)
/// and the label (uint8, 1 where the probability is above 0.5).
const MOVING_PROB: &str = "moving_prob";
const MOVING: &str = "moving";

/// A frame's points as `frame` writes them: the input cloud's own bytes and fields where
/// the input was a bag, else x, y, z and the Doppler (float32, in the sensor frame).
pub enum Points<'a> {
    Bag(&'a RawPoints),
    Plain { doppler: &'a str },
}

impl OutBag {
    /// A new bag at `path` (the caller has made sure nothing is there).
    pub fn create(path: &Path) -> Result<OutBag> {
        let file = std::fs::File::create_new(path).with_context(|| format!("cannot create {}", path.display()))?;
        let opts =
            mcap::WriteOptions::new().profile("ros2").library(concat!("radarmoseve ", env!("CARGO_PKG_VERSION")));
        let mut writer = opts.create(BufWriter::new(file))?;
        let cloud_schema = writer.add_schema(super::POINTCLOUD2, "ros2msg", &msgs::pointcloud2_schema())?;
        let twist_schema = writer.add_schema(
            "geometry_msgs/msg/TwistWithCovarianceStamped",
            "ros2msg",
            &msgs::twist_with_covariance_stamped_schema(),
        )?;
        let cloud = writer.add_channel(cloud_schema, CLOUD_TOPIC, "cdr", &BTreeMap::new())?;
        let velocity = writer.add_channel(twist_schema, VELOCITY_TOPIC, "cdr", &BTreeMap::new())?;
        Ok(OutBag { writer, cloud, velocity, sequence: 0 })
    }

    fn put(&mut self, channel_id: u16, stamp_ns: i64, data: &[u8]) -> Result<()> {
        let time = stamp_ns.max(0) as u64;
        let header =
            mcap::records::MessageHeader { channel_id, sequence: self.sequence, log_time: time, publish_time: time };
        self.sequence += 1;
        Ok(self.writer.write_to_known_channel(&header, data)?)
    }

    /// One frame: `rows` are the points in this project's axes with their moving
    /// probability, in the order of `points`; `mount` (the sensor in the base frame) undoes
    /// the reader's rotation, so that plain points are in the header's frame again. The
    /// cloud keeps every input field and appends `moving_prob` and `moving`; the twist is
    /// the sensor's velocity in the sensor's own frame (the header's), with the covariance
    /// the estimator gives.
    pub fn frame(
        &mut self,
        header: &Header,
        points: Points,
        rows: &[([f32; 4], f32)],
        mount: Option<&Transform>,
        estimate: &EgoEstimate,
    ) -> Result<()> {
        let back = mount.map(|m| super::rotation(m.rotation));
        let plain;
        let raw = match points {
            Points::Bag(raw) => {
                ensure!(raw.len() == rows.len(), "{} input points for {} predictions", raw.len(), rows.len());
                raw
            }
            Points::Plain { doppler } => {
                plain = plain_points(doppler, rows, back.as_ref());
                &plain
            }
        };
        let cloud = with_moving(header, raw, rows.iter().map(|r| r.1));
        self.put(self.cloud, header.stamp_ns, &cloud.encode())?;
        let (linear, covariance) = sensor_velocity(estimate, back.as_ref());
        let twist = Twist { header: header.clone(), linear, angular: [0.0; 3] };
        self.put(self.velocity, header.stamp_ns, &twist.encode_with_covariance(&covariance))
    }

    /// Attaches a file (the per-frame table, the run's choices) and closes the bag.
    pub fn finish(mut self, attachments: &[(&str, &str, Vec<u8>)]) -> Result<()> {
        for (name, media_type, data) in attachments {
            self.writer.attach(&mcap::Attachment {
                log_time: 0,
                create_time: 0,
                name: (*name).into(),
                media_type: (*media_type).into(),
                data: std::borrow::Cow::Borrowed(data),
            })?;
        }
        self.writer.finish()?;
        Ok(())
    }
}

/// Points without an input cloud of their own: x, y, z in the sensor frame (`back` undoes
/// the mounting's rotation) and the Doppler, float32.
fn plain_points(doppler: &str, rows: &[([f32; 4], f32)], back: Option<&[[f64; 3]; 3]>) -> RawPoints {
    let f = |name: &str, offset| PointField { name: name.into(), offset, datatype: Datatype::F32, count: 1 };
    let mut data = Vec::with_capacity(rows.len() * 16);
    for (p, _) in rows {
        // ROS axes: x forward, y left; the project's x points right.
        let base = [p[1] as f64, -p[0] as f64, p[2] as f64];
        let xyz = back.map_or(base, |r| transposed(r, base));
        for v in [xyz[0] as f32, xyz[1] as f32, xyz[2] as f32, p[3]] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    RawPoints {
        fields: vec![f("x", 0), f("y", 4), f("z", 8), f(doppler, 12)],
        point_step: 16,
        is_bigendian: false,
        data,
    }
}

/// The inverse of a rotation (its transpose) applied to `v`.
fn transposed(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| r[0][i] * v[0] + r[1][i] * v[1] + r[2][i] * v[2])
}

/// `raw`'s points with `moving_prob` and `moving` appended to each, in the input's byte
/// order. An input field of either name is left out of the field list (its bytes stay),
/// so that a bag written by `infer` can be read by it again.
fn with_moving(header: &Header, raw: &RawPoints, probs: impl Iterator<Item = f32>) -> PointCloud2 {
    let step = raw.point_step as usize;
    let mut fields: Vec<PointField> =
        raw.fields.iter().filter(|f| f.name != MOVING_PROB && f.name != MOVING).cloned().collect();
    let field = |name: &str, offset, datatype| PointField { name: name.into(), offset, datatype, count: 1 };
    fields.push(field(MOVING_PROB, raw.point_step, Datatype::F32));
    fields.push(field(MOVING, raw.point_step + 4, Datatype::U8));
    let point_step = raw.point_step + 5;
    let n = raw.len();
    let mut data = Vec::with_capacity(n * point_step as usize);
    for (point, prob) in raw.data.chunks_exact(step).zip(probs) {
        data.extend_from_slice(point);
        data.extend_from_slice(&if raw.is_bigendian { prob.to_be_bytes() } else { prob.to_le_bytes() });
        data.push((prob > 0.5) as u8);
    }
    PointCloud2 {
        header: header.clone(),
        height: 1,
        width: n as u32,
        fields,
        is_bigendian: raw.is_bigendian,
        point_step,
        row_step: point_step * n as u32,
        data,
        is_dense: true,
    }
}

/// REP 145's "not estimated" on a covariance's diagonal.
const NOT_ESTIMATED: f64 = -1.0;

/// The sensor's velocity in the sensor's frame, from the estimate in the base frame's axes
/// (`back` turns those into the sensor's), with its 6×6 covariance. With both σs the
/// linear block is Rᵀ diag(σ_f², σ_l², 0) R: the estimate is planar, the vertical speed 0 by
/// construction. With the forward σ alone (and no mounting to turn it) only x is known;
/// the paper's head gives none. The angular velocity is not estimated.
fn sensor_velocity(e: &EgoEstimate, back: Option<&[[f64; 3]; 3]>) -> ([f64; 3], [f64; 36]) {
    // ROS axes: y left; the project's lateral points right.
    let base = [e.speed as f64, -(e.lateral.unwrap_or(0.0) as f64), 0.0];
    let linear = back.map_or(base, |r| transposed(r, base));
    let mut cov = [0.0; 36];
    for i in 0..6 {
        cov[i * 7] = NOT_ESTIMATED;
    }
    match (e.sigma, e.lateral_sigma, back) {
        (Some(sf), Some(sl), r) => {
            let identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
            let r = r.unwrap_or(&identity);
            let var = [(sf as f64).powi(2), (sl as f64).powi(2), 0.0];
            for i in 0..3 {
                for j in 0..3 {
                    // (Rᵀ D R)_ij = Σ_k R_ki D_k R_kj
                    cov[i * 6 + j] = (0..3).map(|k| r[k][i] * var[k] * r[k][j]).sum();
                }
            }
        }
        (Some(sf), None, None) => cov[0] = (sf as f64).powi(2),
        _ => {}
    }
    (linear, cov)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn estimate(sigma: Option<f32>, lateral_sigma: Option<f32>) -> EgoEstimate {
        EgoEstimate { speed: 10.0, sigma, lateral: Some(1.0), lateral_sigma }
    }

    #[test]
    fn a_quarter_turned_radar_sees_the_forward_speed_on_its_own_y_with_its_variance() {
        // The radar's x points to the vehicle's left: yaw +90°, (x, y, z, w).
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let r = super::super::rotation([0.0, 0.0, h, h]);
        let (v, cov) = sensor_velocity(&estimate(Some(0.1), Some(0.3)), Some(&r));
        // Base: 10 forward, 1 to the right (-1 on ROS's y). Sensor x = base y, sensor y = -base x.
        assert!((v[0] + 1.0).abs() < 1e-9 && (v[1] + 10.0).abs() < 1e-9 && v[2].abs() < 1e-9, "{v:?}");
        assert!((cov[0] - 0.09).abs() < 1e-7 && (cov[7] - 0.01).abs() < 1e-7, "{cov:?}");
        assert!(cov[1].abs() < 1e-9 && cov[14].abs() < 1e-9 && cov[21] == NOT_ESTIMATED);
    }

    #[test]
    fn what_the_estimator_does_not_give_is_not_estimated() {
        let (_, cov) = sensor_velocity(&estimate(Some(0.2), None), None);
        assert!((cov[0] - 0.04).abs() < 1e-7 && cov[7] == NOT_ESTIMATED && cov[14] == NOT_ESTIMATED);
        let (_, cov) = sensor_velocity(&estimate(None, None), None);
        assert!((0..6).all(|i| cov[i * 7] == NOT_ESTIMATED));
    }

    #[test]
    fn every_input_field_is_kept_and_the_moving_fields_appended_in_its_byte_order() {
        let f = |name: &str, offset, datatype| PointField { name: name.into(), offset, datatype, count: 1 };
        let raw = RawPoints {
            fields: vec![f("x", 0, Datatype::F32), f("rcs", 4, Datatype::I16), f(MOVING, 6, Datatype::U8)],
            point_step: 7,
            is_bigendian: true,
            data: (0..14).collect(),
        };
        let header = Header { stamp_ns: 5, frame_id: "radar".into() };
        let c = with_moving(&header, &raw, [0.25f32, 0.75].into_iter());
        let names: Vec<&str> = c.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["x", "rcs", MOVING_PROB, MOVING], "the input's own `moving` is replaced");
        assert_eq!((c.point_step, c.width), (12, 2));
        assert_eq!(&c.data[..7], &[0, 1, 2, 3, 4, 5, 6], "the input point's bytes, as they were");
        assert_eq!(&c.data[7..11], &0.25f32.to_be_bytes());
        assert_eq!((c.data[11], c.data[23]), (0, 1));
        assert_eq!(c.value(&c.fields[1], 1), i16::from_be_bytes([11, 12]) as f64);
    }
}
