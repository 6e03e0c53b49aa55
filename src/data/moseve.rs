//! The RadarMOSEVE layout: `points/%06d.xyz` (`x y z v label`, label 0 static, 252
//! moving), `speed/%06d.txt` (first number: forward ego speed, m/s), and `train.txt`,
//! `val.txt`, `test.txt` listing frame files. This project adds an optional `meta.yaml`.

use super::{Dataset, Frame, LabelKind, LayoutMeta, Split};
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A speed file's word for a frame whose ego speed is not known.
const UNKNOWN_SPEED: &str = "unknown";

/// The largest ego speed (m/s) a speed file may hold: the speed of sound, beyond any ground
/// or sea vehicle's, so that a corrupt or mis-scaled number is refused rather than trained on.
pub const MAX_SPEED: f32 = 343.0;

/// The label value the reference's files use for moving points.
pub const MOVING_LABEL: u32 = 252;

pub fn frame_file(number: u32) -> String {
    format!("{number:06}.xyz")
}

/// What identifies a dataset's content cheaply: the hashes of its split lists, `meta.yaml`
/// (the generator's or converter's every setting) and `frames.csv`, where present. Two
/// folders with one fingerprint hold the same frames under the same names.
pub fn fingerprint(root: &Path) -> Result<String> {
    let mut parts = Vec::new();
    for name in ["train.txt", "val.txt", "test.txt", "meta.yaml", "frames.csv"] {
        let p = root.join(name);
        parts.push(if p.exists() { crate::fsutil::content_hash(&p)? } else { "-".into() });
    }
    Ok(parts.join(" "))
}

/// Reads the dataset at `root`: the split lists, then every frame they name.
pub fn read(root: &Path) -> Result<Dataset> {
    // The system's reason (a loop of links, no permission) rather than "does not exist".
    let info =
        std::fs::metadata(root).with_context(|| format!("{}: cannot open the dataset folder", root.display()))?;
    if !info.is_dir() {
        bail!("{}: not a dataset folder", root.display());
    }
    let meta_path = root.join("meta.yaml");
    let meta: LayoutMeta = if meta_path.exists() {
        let text =
            std::fs::read_to_string(&meta_path).with_context(|| format!("cannot read {}", meta_path.display()))?;
        serde_yaml::from_str(&text).with_context(|| format!("{}: not a dataset meta file", meta_path.display()))?
    } else {
        LayoutMeta::default()
    };
    let mut splits = BTreeMap::new();
    let mut frames = BTreeMap::new();
    let mut listed: BTreeMap<u32, String> = BTreeMap::new();
    let mut odd_speed_files = 0;
    for split in Split::ALL {
        let list = read_split(root, split)?;
        for &(number, ref line_ref) in &list {
            if let Some(first) = listed.insert(number, line_ref.clone()) {
                bail!(
                    "{line_ref}: frame {} is listed again (first at {first}); a frame belongs to one split, once",
                    frame_file(number)
                );
            }
            let path = root.join("points").join(frame_file(number));
            if !path.exists() {
                bail!("{line_ref}: names frame {} but {} does not exist", frame_file(number), path.display());
            }
            let (frame, odd) = read_frame(root, number, &meta)?;
            odd_speed_files += odd as usize;
            frames.insert(number, frame);
        }
        splits.insert(split, list.into_iter().map(|(n, _)| n).collect());
    }
    if odd_speed_files > 0 {
        eprintln!(
            "note: {}: {odd_speed_files} speed files hold neither 1 nor 3 numbers; the first (the forward speed) is used, as the reference reads them",
            root.join("speed").display()
        );
    }
    let mut categories = super::categories::read(root)?;
    let listed_before = categories.len();
    categories.retain(|n, _| frames.contains_key(n));
    if categories.len() < listed_before {
        eprintln!(
            "note: {}: {} frames are in no split list; their categories are not used",
            root.join(super::categories::FILE).display(),
            listed_before - categories.len()
        );
    }
    let mut motion = super::motion::read(root)?;
    motion.retain(|n, _| frames.contains_key(n));
    let (origins, mismatched) = super::origins::read(root, &|n| frames.get(&n).map(|f| f.points.len()))?;
    if let Some(first) = mismatched.first() {
        eprintln!(
            "note: {first}: {} frames' rows of origins do not have one letter per point of their points file (edited since?); those frames have no origins",
            mismatched.len()
        );
    }
    Ok(Dataset { root: root.to_path_buf(), meta, frames, splits, categories, motion, origins })
}

/// A split file's frame numbers, each with "file:line" for errors.
fn read_split(root: &Path, split: Split) -> Result<Vec<(u32, String)>> {
    let path = root.join(format!("{split}.txt"));
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!("cannot read split list {} (a dataset has train.txt, val.txt and test.txt)", path.display())
    })?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let entry = line.trim();
        if entry.is_empty() {
            continue;
        }
        let where_ = format!("{}:{}", path.display(), i + 1);
        let stem = Path::new(entry).file_stem().and_then(|s| s.to_str()).unwrap_or(entry);
        let number: u32 =
            stem.parse().with_context(|| format!("{where_}: `{entry}` is not a frame file such as 000123.xyz"))?;
        out.push((number, where_));
    }
    Ok(out)
}

/// The frame, and whether its speed file has an unexpected count of numbers.
fn read_frame(root: &Path, number: u32, meta: &LayoutMeta) -> Result<(Frame, bool)> {
    let path = root.join("points").join(frame_file(number));
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let (points, labels) = parse_points(&text, &path, meta.labels != LabelKind::None)?;
    let (ego_speed, odd) = match meta.speed {
        true => read_speed(root, number)?,
        false => (None, false),
    };
    Ok((Frame { number, points, labels, ego_speed }, odd))
}

/// Parses `x y z v label` lines (`x y z v` where the dataset has no labels).
/// Points `x y z v` and, for a labelled dataset, their 0/1 labels.
pub type ParsedPoints = (Vec<[f32; 4]>, Option<Vec<u8>>);

pub fn parse_points(text: &str, path: &Path, labelled: bool) -> Result<ParsedPoints> {
    let mut points = Vec::new();
    let mut labels = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        let at = || format!("{}:{}", path.display(), i + 1);
        let want = if labelled { 5 } else { 4 };
        // An unlabelled dataset may still carry a placeholder label column.
        let placeholder = !labelled && fields.len() == 5;
        if fields.len() != want && !placeholder {
            bail!(
                "{}: {} columns, expected {want} (x y z v{})",
                at(),
                fields.len(),
                if labelled { " label" } else { "" }
            );
        }
        let mut p = [0f32; 4];
        for (c, slot) in p.iter_mut().enumerate() {
            let v: f32 = fields[c]
                .parse()
                .with_context(|| format!("{}: column {} `{}` is not a number", at(), c + 1, fields[c]))?;
            if !v.is_finite() {
                bail!("{}: column {} is {v}; coordinates and velocities must be finite", at(), c + 1);
            }
            *slot = v;
        }
        points.push(p);
        if labelled {
            labels.push(match fields[4].parse::<f64>() {
                Ok(0.0) => 0,
                Ok(l) if l == 1.0 || l == MOVING_LABEL as f64 => 1,
                Ok(-1.0) => super::UNKNOWN,
                _ => bail!(
                    "{}: label `{}`: expected 0 (static), 1 or {MOVING_LABEL} (moving), or -1 (unknown)",
                    at(),
                    fields[4]
                ),
            });
        }
    }
    Ok((points, labelled.then_some(labels)))
}

/// The first number of the speed file (the forward speed), and whether the file holds a
/// count of numbers other than the two layouts read here: the forward speed alone, or
/// forward, lateral and vertical speed as this project writes them. A file that says
/// `unknown` (a pseudo-labelled frame whose ego speed was not trusted) gives none.
fn read_speed(root: &Path, number: u32) -> Result<(Option<f32>, bool)> {
    let path = root.join("speed").join(format!("{number:06}.txt"));
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("missing speed file {} for frame {number:06}", path.display()))?;
    let mut numbers = text.split_whitespace();
    let first = numbers.next().with_context(|| format!("{}: empty speed file", path.display()))?;
    if first == UNKNOWN_SPEED && numbers.next().is_none() {
        return Ok((None, false));
    }
    let s: f32 = first.parse().with_context(|| format!("{}:1: `{first}` is not a speed", path.display()))?;
    if !(s.is_finite() && s.abs() <= MAX_SPEED) {
        bail!("{}:1: speed is {s} m/s; a vehicle's is finite and at most {MAX_SPEED} m/s", path.display());
    }
    let rest = numbers.count();
    Ok((Some(s), rest != 0 && rest != 2))
}

/// Writes frames and splits as a new dataset folder. The folder is assembled beside `dst`
/// and renamed into place, so a crash leaves no half-written dataset, and an existing
/// `dst` is never touched.
pub fn write(dst: &Path, frames: &[Frame], splits: &BTreeMap<Split, Vec<u32>>, meta: &LayoutMeta) -> Result<()> {
    write_with(dst, frames, splits, meta, &[])
}

/// `write`, with more files (name, text) in the dataset folder, such as `frames.csv`.
pub fn write_with(
    dst: &Path,
    frames: &[Frame],
    splits: &BTreeMap<Split, Vec<u32>>,
    meta: &LayoutMeta,
    files: &[(&str, &str)],
) -> Result<()> {
    crate::fsutil::write_dir_atomic(dst, false, |tmp| {
        write_into(tmp, frames, splits, meta)?;
        for (name, text) in files {
            std::fs::write(tmp.join(name), text).with_context(|| format!("cannot write {name}"))?;
        }
        Ok(())
    })
}

fn write_into(dir: &Path, frames: &[Frame], splits: &BTreeMap<Split, Vec<u32>>, meta: &LayoutMeta) -> Result<()> {
    let mkdir = |p: PathBuf| std::fs::create_dir_all(&p).with_context(|| format!("cannot create {}", p.display()));
    mkdir(dir.join("points"))?;
    mkdir(dir.join("speed"))?;
    for f in frames {
        let mut text = String::with_capacity(f.points.len() * 40);
        for (i, p) in f.points.iter().enumerate() {
            let label = f.labels.as_ref().map_or(0, |l| match l[i] {
                1 => MOVING_LABEL as i32,
                super::UNKNOWN => -1,
                _ => 0,
            });
            writeln!(text, "{:.4} {:.4} {:.4} {:.4} {label}", p[0], p[1], p[2], p[3]).unwrap();
        }
        std::fs::write(dir.join("points").join(frame_file(f.number)), text)?;
        let speed = dir.join("speed").join(format!("{:06}.txt", f.number));
        if let Some(s) = f.ego_speed {
            // The authors' loader indexes the file's values (`velocity[[0]]`), which fails on a
            // file of one number: forward, lateral and vertical speed, the last two 0 here.
            std::fs::write(speed, format!("{s:.4} 0 0\n"))?;
        } else if meta.speed {
            // Else the dataset would not read back.
            std::fs::write(speed, format!("{UNKNOWN_SPEED}\n"))?;
        }
    }
    for split in Split::ALL {
        let list: String = splits.get(&split).into_iter().flatten().map(|n| frame_file(*n) + "\n").collect();
        std::fs::write(dir.join(format!("{split}.txt")), list)?;
    }
    std::fs::write(dir.join("meta.yaml"), serde_yaml::to_string(meta)?)?;
    Ok(())
}
