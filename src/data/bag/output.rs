//! `infer --out OUT.mcap`: the results as a ROS 2 bag. Per frame, the input cloud with a
//! moving probability and a label per point (`/radarmoseve/moving_points`, PointCloud2)
//! and the ego velocity with its variance (`/radarmoseve/ego_velocity`,
//! TwistWithCovarianceStamped), under the input's own stamps and frame ids; the
//! per-frame table and the run's choices as attachments.

use super::msgs::{self, Datatype, Header, PointCloud2, PointField, Transform, Twist};
use crate::egomotion::Velocity;
use anyhow::{Context, Result};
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

/// The fields of every output point: the input's x, y, z and Doppler (float32, in the
/// sensor frame), then `moving_prob` (float32) and `moving` (uint8, 1 where above 0.5).
fn fields(doppler: &str) -> Vec<PointField> {
    let f = |name: &str, offset, datatype| PointField { name: name.into(), offset, datatype, count: 1 };
    vec![
        f("x", 0, Datatype::F32),
        f("y", 4, Datatype::F32),
        f("z", 8, Datatype::F32),
        f(doppler, 12, Datatype::F32),
        f("moving_prob", 16, Datatype::F32),
        f("moving", 20, Datatype::U8),
    ]
}
const POINT_STEP: u32 = 21;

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
    /// probability; `mount` (the sensor in the base frame) undoes the reader's rotation,
    /// so that the points are in the header's frame again. The velocity is the sensor's
    /// forward (and, from the Doppler-fit head, lateral) speed, in the base frame's axes
    /// where a mounting is known.
    pub fn frame(
        &mut self,
        header: &Header,
        doppler: &str,
        rows: &[([f32; 4], f32)],
        mount: Option<&Transform>,
        velocity: Velocity,
        sigma: Option<f32>,
    ) -> Result<()> {
        let back = mount.map(|m| super::rotation(m.rotation));
        let mut data = Vec::with_capacity(rows.len() * POINT_STEP as usize);
        for (p, prob) in rows {
            let base = [p[1] as f64, -p[0] as f64, p[2] as f64];
            // The inverse of a rotation is its transpose.
            let xyz =
                back.map_or(base, |r| [0, 1, 2].map(|i| r[0][i] * base[0] + r[1][i] * base[1] + r[2][i] * base[2]));
            for v in [xyz[0] as f32, xyz[1] as f32, xyz[2] as f32, p[3], *prob] {
                data.extend_from_slice(&v.to_le_bytes());
            }
            data.push((*prob > 0.5) as u8);
        }
        let cloud = PointCloud2 {
            header: header.clone(),
            height: 1,
            width: rows.len() as u32,
            fields: fields(doppler),
            is_bigendian: false,
            point_step: POINT_STEP,
            row_step: POINT_STEP * rows.len() as u32,
            data,
            is_dense: true,
        };
        self.put(self.cloud, header.stamp_ns, &cloud.encode())?;
        let frame_id = mount.map_or(header.frame_id.clone(), |m| m.parent.clone());
        let twist = Twist {
            header: Header { stamp_ns: header.stamp_ns, frame_id },
            // ROS axes: x forward, y left; the project's lateral points right.
            linear: [velocity.forward as f64, -velocity.lateral as f64, 0.0],
            angular: [0.0; 3],
        };
        // REP 145: a variance of -1 says "not estimated".
        let variance = sigma.map_or(-1.0, |s| (s as f64).powi(2));
        self.put(self.velocity, header.stamp_ns, &twist.encode_with_covariance(variance))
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
