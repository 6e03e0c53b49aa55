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

pub fn read(src: &Path) -> Result<Vec<NuscenesSweep>> {
    let files = if src.is_file() { vec![src.to_path_buf()] } else { list_files(src, "pcd")? };
    files.iter().enumerate().map(|(i, p)| read_sweep(p, i as u32)).collect()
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
