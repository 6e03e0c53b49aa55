//! nuScenes radar sweeps (Continental ARS408) as binary PCD v0.7: an ASCII header ending
//! in `DATA binary`, then packed little-endian records. x forward, y left, z 0 (2-D radar);
//! `vx, vy` are the radial velocity as a vector, `vx_comp, vy_comp` ego-compensated.

use super::{list_files, Frame};
use crate::egomotion::fit_ego_velocity;
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::Path;

/// A sweep with the ego velocity its own compensation implies.
#[derive(Debug, Clone)]
pub struct NuscenesSweep {
    pub frame: Frame,
    pub file: String,
    /// Ego velocity in the sensor's axes (forward, left), m/s, from `v − v_comp`.
    pub ego_velocity: Option<[f64; 2]>,
}

struct Header {
    fields: Vec<(String, usize, char)>,
    points: usize,
    data_start: usize,
}

/// The values of a numeric header line such as `SIZE 4 4 4 1`.
fn numbers(words: &[&str], key: &str, path: &Path) -> Result<Vec<usize>> {
    words
        .iter()
        .map(|s| s.parse::<usize>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{}: bad {key} line", path.display()))
}

fn parse_header(bytes: &[u8], path: &Path) -> Result<Header> {
    let mut fields = Vec::new();
    let (mut sizes, mut types, mut counts) = (Vec::new(), Vec::new(), Vec::new());
    let mut points = None;
    let mut pos = 0;
    loop {
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map(|e| pos + e)
            .with_context(|| format!("{}: unreadable PCD header: no `DATA` line", path.display()))?;
        let line = std::str::from_utf8(&bytes[pos..end])
            .with_context(|| format!("{}: unreadable PCD header (not text)", path.display()))?;
        pos = end + 1;
        let mut words = line.split_whitespace();
        let key = words.next().unwrap_or("");
        let rest: Vec<&str> = words.collect();
        match key {
            "FIELDS" => fields = rest.iter().map(|s| s.to_string()).collect(),
            "SIZE" => sizes = numbers(&rest, "SIZE", path)?,
            "TYPE" => types = rest.iter().map(|s| s.chars().next().unwrap_or('?')).collect(),
            "COUNT" => counts = numbers(&rest, "COUNT", path)?,
            "POINTS" => {
                points = Some(
                    rest.first()
                        .and_then(|s| s.parse().ok())
                        .with_context(|| format!("{}: bad POINTS line", path.display()))?,
                )
            }
            "DATA" => {
                if rest.first() != Some(&"binary") {
                    bail!("{}: PCD `DATA {}` is not supported, only `DATA binary`", path.display(), rest.join(" "));
                }
                break;
            }
            _ => {}
        }
    }
    if fields.is_empty() || sizes.len() != fields.len() || types.len() != fields.len() {
        bail!("{}: unreadable PCD header: FIELDS, SIZE and TYPE disagree", path.display());
    }
    if counts.is_empty() {
        counts = vec![1; fields.len()];
    }
    if counts.iter().any(|&c| c != 1) {
        bail!("{}: PCD fields with COUNT other than 1 are not supported", path.display());
    }
    let fields = fields.into_iter().zip(sizes).zip(types).map(|((f, s), t)| (f, s, t)).collect();
    Ok(Header {
        fields,
        points: points.with_context(|| format!("{}: PCD header lacks POINTS", path.display()))?,
        data_start: pos,
    })
}

/// Every sweep of `src` (a file or a folder of them). Each sweep is turned by its radar's
/// mounting yaw into the vehicle's axes about the sensor, so that a rear radar's forward
/// speed is the vehicle's: `mount_yaw` (degrees) for all, or else each sweep's
/// `calibrated_sensor` record found through `sample_data.json` in `tables`.
pub fn read(src: &Path, tables: Option<&Path>, mount_yaw: Option<f64>) -> Result<Vec<NuscenesSweep>> {
    let files = if src.is_file() { vec![src.to_path_buf()] } else { list_files(src, "pcd")? };
    let yaws = tables.map(Tables::read).transpose()?;
    let mut sweeps = Vec::with_capacity(files.len());
    for (i, p) in files.iter().enumerate() {
        let mut sweep = read_sweep(p, i as u32)?;
        let yaw = match (mount_yaw, &yaws) {
            (Some(y), _) => Some(y.to_radians()),
            (None, Some(t)) => Some(t.yaw_of(&sweep.file)?),
            (None, None) => None,
        };
        if let Some(yaw) = yaw {
            sweep.turn(yaw);
        }
        sweeps.push(sweep);
    }
    Ok(sweeps)
}

impl NuscenesSweep {
    /// Turns the points and the ego velocity by `yaw` (radians, counter-clockwise seen
    /// from above) about the sensor.
    fn turn(&mut self, yaw: f64) {
        let (s, c) = yaw.sin_cos();
        // In this project's axes (x right, y forward) a counter-clockwise turn is x' = c·x − s·y.
        for p in &mut self.frame.points {
            let (x, y) = (p[0] as f64, p[1] as f64);
            p[0] = (c * x - s * y) as f32;
            p[1] = (s * x + c * y) as f32;
        }
        if let Some([f, l]) = self.ego_velocity {
            let v = [c * f - s * l, s * f + c * l];
            self.ego_velocity = Some(v);
            self.frame.ego_speed = Some(v[0] as f32);
        }
    }
}

/// Each sweep file's mounting yaw, from nuScenes' `sample_data.json` (file name →
/// calibrated sensor) and `calibrated_sensor.json` (rotation as w, x, y, z).
struct Tables {
    by_file: HashMap<String, f64>,
    dir: std::path::PathBuf,
}

impl Tables {
    fn read(dir: &Path) -> Result<Tables> {
        let load = |name: &str| -> Result<Vec<serde_json::Value>> {
            let path = dir.join(name);
            let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
            serde_json::from_str(&text).with_context(|| format!("{}: not a JSON list of records", path.display()))
        };
        let mut yaw_of_token = HashMap::new();
        for r in load("calibrated_sensor.json")? {
            let q: Option<Vec<f64>> = r["rotation"].as_array().map(|a| a.iter().filter_map(|v| v.as_f64()).collect());
            if let (Some(token), Some([w, x, y, z])) = (r["token"].as_str(), q.as_deref()) {
                yaw_of_token.insert(token.to_string(), (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z)));
            }
        }
        let mut by_file = HashMap::new();
        for r in load("sample_data.json")? {
            let (Some(file), Some(token)) = (r["filename"].as_str(), r["calibrated_sensor_token"].as_str()) else {
                continue;
            };
            if let (Some(name), Some(&yaw)) = (file.rsplit('/').next(), yaw_of_token.get(token)) {
                by_file.insert(name.to_string(), yaw);
            }
        }
        Ok(Tables { by_file, dir: dir.to_path_buf() })
    }

    fn yaw_of(&self, file: &str) -> Result<f64> {
        self.by_file.get(file).copied().with_context(|| {
            format!(
                "{}: no sample_data record with a calibrated sensor for {file}; give --mount-yaw instead",
                self.dir.display()
            )
        })
    }
}

pub fn read_sweep(path: &Path, number: u32) -> Result<NuscenesSweep> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let h = parse_header(&bytes, path)?;
    let mut offsets = HashMap::new();
    let mut record = 0;
    for (name, size, ty) in &h.fields {
        offsets.insert(name.as_str(), (record, *size, *ty));
        record += size;
    }
    let float = |name: &str| -> Result<usize> {
        match offsets.get(name) {
            Some(&(o, 4, 'F')) => Ok(o),
            Some(_) => bail!("{}: PCD field `{name}` is not a float32", path.display()),
            None => bail!("{}: PCD has no field `{name}`", path.display()),
        }
    };
    let (ox, oy, oz, ovx, ovy) = (float("x")?, float("y")?, float("z")?, float("vx")?, float("vy")?);
    let comp = (float("vx_comp").ok(), float("vy_comp").ok());
    let payload = &bytes[h.data_start..];
    if payload.len() < h.points * record {
        bail!("{}: POINTS {} × {record} bytes, but only {} bytes of data", path.display(), h.points, payload.len());
    }
    let at = |rec: &[u8], o: usize| f32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]]);
    let mut points = Vec::with_capacity(h.points);
    let (mut dirs, mut delta) = (Vec::new(), Vec::new());
    // Only POINTS records: the payload may carry zero padding after them.
    for (i, rec) in payload.chunks_exact(record).take(h.points).enumerate() {
        let (x, y, z, vx, vy) = (at(rec, ox), at(rec, oy), at(rec, oz), at(rec, ovx), at(rec, ovy));
        if ![x, y, z, vx, vy].iter().all(|v| v.is_finite()) {
            bail!("{}: record {i} holds NaN or Inf", path.display());
        }
        let n = (x * x + y * y).sqrt();
        let u = if n > 1e-6 { [x / n, y / n] } else { [1.0, 0.0] };
        let radial = vx * u[0] + vy * u[1];
        points.push([-y, x, z, radial]);
        if let (Some(cx), Some(cy)) = comp {
            if n > 1e-6 {
                let d = [(vx - at(rec, cx)) as f64, (vy - at(rec, cy)) as f64];
                dirs.push([u[0] as f64, u[1] as f64]);
                delta.push(d[0] * u[0] as f64 + d[1] * u[1] as f64);
            }
        }
    }
    if points.is_empty() {
        bail!("{}: empty sweep (POINTS 0)", path.display());
    }
    let ego_velocity = fit_ego_velocity(&dirs, &delta).map(|(v, _)| v);
    let frame = Frame { number, points, labels: None, ego_speed: ego_velocity.map(|v| v[0] as f32) };
    Ok(NuscenesSweep { frame, file: path.file_name().unwrap_or_default().to_string_lossy().into(), ego_velocity })
}
