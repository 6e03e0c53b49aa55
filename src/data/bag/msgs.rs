//! The ROS 2 message types a radar bag needs: `sensor_msgs/msg/PointCloud2` in and out,
//! the ego twist from `nav_msgs/msg/Odometry`, `geometry_msgs/msg/TwistStamped` or
//! `TwistWithCovarianceStamped`, and the mounting from `tf2_msgs/msg/TFMessage`.

use super::cdr::{Decoder, Encoder};
use anyhow::{bail, Context, Result};

/// `std_msgs/Header`: the stamp in nanoseconds and the frame id.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    pub stamp_ns: i64,
    pub frame_id: String,
}

impl Header {
    fn decode(d: &mut Decoder) -> Result<Header> {
        let sec = d.i32("header.stamp.sec")? as i64;
        let nanosec = d.u32("header.stamp.nanosec")? as i64;
        Ok(Header { stamp_ns: sec * 1_000_000_000 + nanosec, frame_id: d.string("header.frame_id")? })
    }

    fn encode(&self, e: &mut Encoder) {
        e.i32(self.stamp_ns.div_euclid(1_000_000_000) as i32);
        e.u32(self.stamp_ns.rem_euclid(1_000_000_000) as u32);
        e.string(&self.frame_id);
    }
}

/// A PointCloud2 field's element type (`sensor_msgs/PointField` constants).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Datatype {
    I8 = 1,
    U8 = 2,
    I16 = 3,
    U16 = 4,
    I32 = 5,
    U32 = 6,
    F32 = 7,
    F64 = 8,
}

impl Datatype {
    fn from_code(code: u8) -> Option<Datatype> {
        use Datatype::*;
        [I8, U8, I16, U16, I32, U32, F32, F64].into_iter().find(|d| *d as u8 == code)
    }

    pub fn size(self) -> usize {
        use Datatype::*;
        match self {
            I8 | U8 => 1,
            I16 | U16 => 2,
            I32 | U32 | F32 => 4,
            F64 => 8,
        }
    }

    /// The name `data inspect` prints, as in the ROS constants.
    pub fn name(self) -> &'static str {
        use Datatype::*;
        match self {
            I8 => "int8",
            U8 => "uint8",
            I16 => "int16",
            U16 => "uint16",
            I32 => "int32",
            U32 => "uint32",
            F32 => "float32",
            F64 => "float64",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct PointField {
    pub name: String,
    pub offset: u32,
    pub datatype: Datatype,
    pub count: u32,
}

/// `sensor_msgs/msg/PointCloud2`, checked: every field lies inside `point_step`, and the
/// data holds `height` rows of `row_step` bytes with `width` points each.
#[derive(Debug, Clone)]
pub struct PointCloud2 {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: Vec<u8>,
    pub is_dense: bool,
}

impl PointCloud2 {
    pub fn decode(bytes: &[u8]) -> Result<PointCloud2> {
        let mut d = Decoder::new(bytes)?;
        let header = Header::decode(&mut d)?;
        let (height, width) = (d.u32("height")?, d.u32("width")?);
        let n = d.len(13, "fields")?;
        let mut fields = Vec::with_capacity(n);
        for _ in 0..n {
            let name = d.string("fields[].name")?;
            let offset = d.u32("fields[].offset")?;
            let code = d.u8("fields[].datatype")?;
            let count = d.u32("fields[].count")?;
            let datatype = Datatype::from_code(code)
                .with_context(|| format!("field `{name}` has datatype {code}, which is not a PointField type"))?;
            fields.push(PointField { name, offset, datatype, count });
        }
        let is_bigendian = d.u8("is_bigendian")? != 0;
        let (point_step, row_step) = (d.u32("point_step")?, d.u32("row_step")?);
        let data = d.bytes("data")?.to_vec();
        let is_dense = d.u8("is_dense")? != 0;
        let cloud = PointCloud2 { header, height, width, fields, is_bigendian, point_step, row_step, data, is_dense };
        cloud.check()?;
        Ok(cloud)
    }

    fn check(&self) -> Result<()> {
        for f in &self.fields {
            let end = f.offset as u64 + f.datatype.size() as u64 * f.count.max(1) as u64;
            if end > self.point_step as u64 {
                bail!("field `{}` ends at byte {end}, past point_step {}", f.name, self.point_step);
            }
        }
        if (self.row_step as u64) < self.width as u64 * self.point_step as u64 {
            bail!("row_step {} is less than width {} × point_step {}", self.row_step, self.width, self.point_step);
        }
        let need = self.height as u64 * self.row_step as u64;
        if (self.data.len() as u64) < need {
            bail!(
                "data holds {} bytes, but height {} × row_step {} needs {need}",
                self.data.len(),
                self.height,
                self.row_step
            );
        }
        Ok(())
    }

    pub fn points(&self) -> usize {
        self.height as usize * self.width as usize
    }

    pub fn field(&self, name: &str) -> Option<&PointField> {
        self.fields.iter().find(|f| f.name == name)
    }

    /// Where point `i` starts in `data`.
    pub fn offset(&self, i: usize) -> usize {
        let (row, col) = (i / self.width as usize, i % self.width as usize);
        row * self.row_step as usize + col * self.point_step as usize
    }

    /// Field `f` of point `i` as f64.
    pub fn value(&self, f: &PointField, i: usize) -> f64 {
        let at = self.offset(i) + f.offset as usize;
        let raw = &self.data[at..at + f.datatype.size()];
        let mut b = [0u8; 8];
        b[..raw.len()].copy_from_slice(raw);
        if self.is_bigendian {
            b[..raw.len()].reverse();
        }
        use Datatype::*;
        match f.datatype {
            I8 => b[0] as i8 as f64,
            U8 => b[0] as f64,
            I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            F64 => f64::from_le_bytes(b),
        }
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut e = Encoder::default();
        self.header.encode(&mut e);
        e.u32(self.height);
        e.u32(self.width);
        e.u32(self.fields.len() as u32);
        for f in &self.fields {
            e.string(&f.name);
            e.u32(f.offset);
            e.u8(f.datatype as u8);
            e.u32(f.count);
        }
        e.u8(self.is_bigendian as u8);
        e.u32(self.point_step);
        e.u32(self.row_step);
        e.bytes(&self.data);
        e.u8(self.is_dense as u8);
        e.finish()
    }
}

/// A stamped twist (linear and angular velocity, m/s and rad/s) in its frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Twist {
    pub header: Header,
    pub linear: [f64; 3],
    pub angular: [f64; 3],
}

fn vector3(d: &mut Decoder, what: &str) -> Result<[f64; 3]> {
    Ok([d.f64(what)?, d.f64(what)?, d.f64(what)?])
}

fn covariance(d: &mut Decoder, what: &str) -> Result<()> {
    for _ in 0..36 {
        d.f64(what)?;
    }
    Ok(())
}

/// The message types that carry an ego twist, by their schema names.
pub const TWIST_TYPES: [&str; 3] =
    ["nav_msgs/msg/Odometry", "geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/TwistWithCovarianceStamped"];

impl Twist {
    /// Decodes one of [`TWIST_TYPES`]. An Odometry's twist is in its `child_frame_id`.
    pub fn decode(schema: &str, bytes: &[u8]) -> Result<Twist> {
        let mut d = Decoder::new(bytes)?;
        let mut header = Header::decode(&mut d)?;
        if schema == TWIST_TYPES[0] {
            header.frame_id = d.string("child_frame_id")?;
            vector3(&mut d, "pose.pose.position")?;
            for _ in 0..4 {
                d.f64("pose.pose.orientation")?;
            }
            covariance(&mut d, "pose.covariance")?;
        } else if !TWIST_TYPES.contains(&schema) {
            bail!("{schema} carries no twist (expected one of {})", TWIST_TYPES.join(", "));
        }
        let linear = vector3(&mut d, "twist.linear")?;
        let angular = vector3(&mut d, "twist.angular")?;
        Ok(Twist { header, linear, angular })
    }

    /// `geometry_msgs/msg/TwistWithCovarianceStamped` with the row-major 6×6 `covariance`
    /// of (linear x, y, z, angular x, y, z).
    pub fn encode_with_covariance(&self, covariance: &[f64; 36]) -> Vec<u8> {
        let mut e = Encoder::default();
        self.header.encode(&mut e);
        for v in self.linear.iter().chain(&self.angular).chain(covariance) {
            e.f64(*v);
        }
        e.finish()
    }
}

/// One `geometry_msgs/TransformStamped` of a `tf2_msgs/msg/TFMessage`: where `child`
/// sits in `parent`, as a translation and a unit quaternion (x, y, z, w).
#[derive(Debug, Clone, PartialEq)]
pub struct Transform {
    pub parent: String,
    pub child: String,
    pub translation: [f64; 3],
    pub rotation: [f64; 4],
}

pub fn decode_tf(bytes: &[u8]) -> Result<Vec<Transform>> {
    let mut d = Decoder::new(bytes)?;
    let n = d.len(40, "transforms")?;
    (0..n)
        .map(|_| {
            let parent = Header::decode(&mut d)?.frame_id;
            let child = d.string("transforms[].child_frame_id")?;
            let translation = vector3(&mut d, "transforms[].transform.translation")?;
            let rotation = [d.f64("rotation")?, d.f64("rotation")?, d.f64("rotation")?, d.f64("rotation")?];
            Ok(Transform { parent, child, translation, rotation })
        })
        .collect()
}

const SEPARATOR: &str = "================================================================================";
const HEADER_MSG: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const TIME_MSG: &str = "int32 sec\nuint32 nanosec\n";

/// A `ros2msg` schema: the type's definition, then each dependency after a separator
/// line and `MSG: pkg/Type`, as `ros2 bag record` writes them.
fn schema(top: &str, deps: &[(&str, &str)]) -> Vec<u8> {
    let mut text = top.to_string();
    for (name, def) in deps {
        text.push_str(&format!("{SEPARATOR}\nMSG: {name}\n{def}"));
    }
    text.into_bytes()
}

pub fn pointcloud2_schema() -> Vec<u8> {
    schema(
        "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
        &[
            ("std_msgs/Header", HEADER_MSG),
            ("builtin_interfaces/Time", TIME_MSG),
            (
                "sensor_msgs/PointField",
                "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n",
            ),
        ],
    )
}

pub fn twist_with_covariance_stamped_schema() -> Vec<u8> {
    schema(
        "std_msgs/Header header\ngeometry_msgs/TwistWithCovariance twist\n",
        &[
            ("std_msgs/Header", HEADER_MSG),
            ("builtin_interfaces/Time", TIME_MSG),
            ("geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist twist\nfloat64[36] covariance\n"),
            ("geometry_msgs/Twist", "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n"),
            ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(point_step: u32, width: u32, data: usize) -> PointCloud2 {
        let f = |name: &str, offset| PointField { name: name.into(), offset, datatype: Datatype::F32, count: 1 };
        PointCloud2 {
            header: Header { stamp_ns: -1_500_000_000, frame_id: "radar".into() },
            height: 1,
            width,
            fields: vec![f("x", 0), f("y", 4), f("z", 8), f("v_r", 12)],
            is_bigendian: false,
            point_step,
            row_step: point_step * width,
            data: vec![0; data],
            is_dense: true,
        }
    }

    #[test]
    fn a_cloud_round_trips_with_negative_stamps() {
        let mut c = cloud(16, 2, 32);
        c.data[16..20].copy_from_slice(&2.5f32.to_le_bytes());
        let back = PointCloud2::decode(&c.encode()).unwrap();
        assert_eq!(back.header, c.header);
        assert_eq!(back.value(back.field("x").unwrap(), 1), 2.5);
        assert_eq!(back.fields, c.fields);
    }

    #[test]
    fn a_field_past_point_step_and_short_data_are_refused() {
        let err = PointCloud2::decode(&cloud(12, 2, 24).encode()).unwrap_err().to_string();
        assert!(err.contains("field `v_r` ends at byte 16, past point_step 12"), "{err}");
        let err = PointCloud2::decode(&cloud(16, 2, 20).encode()).unwrap_err().to_string();
        assert!(err.contains("data holds 20 bytes"), "{err}");
    }

    #[test]
    fn a_twist_with_covariance_reads_back_as_a_twist() {
        let t = Twist {
            header: Header { stamp_ns: 42, frame_id: "radar".into() },
            linear: [3.0, 0.0, 0.0],
            angular: [0.0, 0.0, 0.1],
        };
        let back = Twist::decode(TWIST_TYPES[2], &t.encode_with_covariance(&[0.04; 36])).unwrap();
        assert_eq!(back, t);
        assert!(Twist::decode("std_msgs/msg/String", &t.encode_with_covariance(&[0.0; 36])).is_err());
    }
}
