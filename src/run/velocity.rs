//! The velocity folder (`velocity_pred/`): what the velocity pass writes and MOS reads. A
//! file per frame with its speed, where MOS takes them a file per frame with the points
//! the Doppler-fit head weighed, `predictions.csv` with every estimate, the selection
//! where one was fitted, and the manifest that seals them.

use super::RunDir;
use crate::data::{Speeds, Split, StaticWeights};
use crate::egomotion::select::{Selector, FEATURES};
use crate::egomotion::Velocity;
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// The columns of `velocity_pred/predictions.csv`.
pub const PREDICTIONS_HEADER: &str = "frame,split,previous,predicted_speed,true_speed,sigma,predicted_lateral";

/// One row of `predictions.csv`: a frame's estimate, its pair's earlier frame, the true
/// speed and the head's σ and lateral speed where known (NaN: a blank cell).
pub struct PredictionRow {
    pub frame: u32,
    pub split: Split,
    pub previous: u32,
    pub speed: f32,
    pub truth: f32,
    pub sigma: f32,
    pub lateral: f32,
}

impl RunDir {
    /// Writes one frame's predicted speed into a velocity folder being assembled.
    /// A frame's file: its forward speed, as the reference writes it, then the lateral
    /// speed where there is one (planar ego-motion), then both σs where the estimator
    /// gives them (forward, lateral).
    pub fn write_speed(dir: &Path, frame: u32, v: Velocity) -> Result<()> {
        let path = dir.join(format!("{frame:06}.txt"));
        let text = match v.sigma {
            Some([lateral_sigma, sigma]) => {
                format!("{:.6} {:.6} {sigma:.6} {lateral_sigma:.6}\n", v.forward, v.lateral)
            }
            None if v.lateral == 0.0 => format!("{:.6}\n", v.forward),
            None => format!("{:.6} {:.6}\n", v.forward, v.lateral),
        };
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
    }

    /// Writes the points of one frame that the Doppler-fit head weighed, with their static
    /// weights, into a velocity folder being assembled (`model.mos_static_weight`): a line
    /// `x y z weight` each.
    pub fn write_static_weights(dir: &Path, frame: u32, weighed: &[[f32; 4]]) -> Result<()> {
        let path = dir.join(format!("{frame:06}.{WEIGHTS}"));
        let text: String = weighed.iter().map(|[x, y, z, w]| format!("{x:.6} {y:.6} {z:.6} {w:.6}\n")).collect();
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
    }

    /// The static weights of every frame in a velocity folder (`write_static_weights`),
    /// read after `read_speeds`, which checks the folder against its manifest.
    pub fn read_static_weights(dir: &Path) -> Result<StaticWeights> {
        let mut out = BTreeMap::new();
        for p in crate::data::list_files(dir, WEIGHTS)? {
            let frame: u32 = p
                .file_stem()
                .and_then(|s| s.to_str())
                .and_then(|s| s.parse().ok())
                .with_context(|| format!("{}: not a frame file", p.display()))?;
            let text = std::fs::read_to_string(&p).with_context(|| format!("cannot read {}", p.display()))?;
            let mut weighed = Vec::new();
            for (i, line) in text.lines().enumerate() {
                let numbers: Option<Vec<f32>> = line.split_whitespace().map(|x| x.parse().ok()).collect();
                match numbers.as_deref() {
                    Some(&[x, y, z, w]) => weighed.push([x, y, z, w]),
                    _ => bail!("{}:{}: expected x y z weight, got {line:?}", p.display(), i + 1),
                }
            }
            out.insert(frame, weighed);
        }
        Ok(out)
    }

    /// Seals a velocity folder being assembled: `manifest.txt` lists every file in it with
    /// its content hash, so that a file deleted, added or changed afterwards is noticed
    /// before MOS trains on the folder.
    pub fn seal_velocities(dir: &Path) -> Result<()> {
        let mut text = String::new();
        for name in folder_files(dir)? {
            text.push_str(&format!("{name} {}\n", crate::fsutil::content_hash(&dir.join(&name))?));
        }
        let path = dir.join(MANIFEST);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
    }

    /// The selection the velocity pass fitted (`model.eve_estimate: selection`), after
    /// checking the folder against its manifest; none where the pass fitted none.
    pub fn selector(&self) -> Result<Option<Selector>> {
        let dir = self.velocity_pred();
        let path = dir.join(SELECTOR);
        if !path.exists() {
            return Ok(None);
        }
        check_manifest(&dir)?;
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let selector: Selector = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a selection the velocity pass wrote", path.display()))?;
        let s = &selector.scorer;
        if [&s.mean, &s.scale, &s.weights].iter().any(|v| v.len() != FEATURES) {
            bail!(
                "{}: the scorer has {} weights; this version's has {FEATURES} features",
                path.display(),
                s.weights.len()
            );
        }
        Ok(Some(selector))
    }

    /// Writes the selection into a velocity folder being assembled (before it is sealed).
    pub fn write_selector(dir: &Path, selector: &Selector) -> Result<()> {
        let path = dir.join(SELECTOR);
        let text = serde_json::to_string_pretty(selector)?;
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
    }

    /// The EVE speed of every frame that the velocity pass predicted into `dir`, after
    /// checking the folder against its manifest.
    pub fn read_speeds(dir: &Path) -> Result<Speeds> {
        if !dir.is_dir() {
            bail!("{}: no velocity predictions; run `radarmoseve compensate` (or `pipeline`) first", dir.display());
        }
        check_manifest(dir)?;
        let mut out = BTreeMap::new();
        for p in crate::data::list_files(dir, "txt")? {
            let n: u32 = p
                .file_stem()
                .and_then(|s| s.to_str())
                .and_then(|s| s.parse().ok())
                .with_context(|| format!("{}: not a frame file", p.display()))?;
            let text = std::fs::read_to_string(&p)?;
            let numbers: Vec<f32> = text
                .split_whitespace()
                .map(str::parse)
                .collect::<std::result::Result<_, _>>()
                .with_context(|| format!("{}: not a speed", p.display()))?;
            let v = match numbers[..] {
                [forward] => Velocity::forward_only(forward),
                [forward, lateral] => Velocity { forward, lateral, sigma: None },
                [forward, lateral, sigma, lateral_sigma] => {
                    Velocity { forward, lateral, sigma: Some([lateral_sigma, sigma]) }
                }
                _ => bail!(
                    "{}: {} numbers; expected the forward speed, then optionally the lateral, then optionally both σs",
                    p.display(),
                    numbers.len()
                ),
            };
            out.insert(n, v);
        }
        Ok(out)
    }

    /// The Doppler-fit head's lateral speed of every frame the velocity pass predicted
    /// into `dir` (its `predictions.csv`); empty for the paper's head, which solves for
    /// none, and for folders written before the column.
    pub fn read_laterals(dir: &Path) -> Result<BTreeMap<u32, f32>> {
        let path = dir.join("predictions.csv");
        let header = std::fs::read_to_string(&path).map(|t| t.lines().next().unwrap_or("").to_string());
        if !header.is_ok_and(|h| h.split(',').any(|c| c == "predicted_lateral")) {
            return Ok(BTreeMap::new());
        }
        let rows =
            crate::data::frame_table::read(&path, &["predicted_lateral"], PREDICTIONS_HEADER)?.unwrap_or_default();
        let mut out = BTreeMap::new();
        for (frame, r) in rows.into_iter().filter(|(_, r)| !r.values[0].is_empty()) {
            out.insert(frame, r.number(0, "predicted_lateral")? as f32);
        }
        Ok(out)
    }

    /// Writes `predictions.csv` into a velocity folder being assembled.
    pub fn write_prediction_table(dir: &Path, rows: &[PredictionRow]) -> Result<()> {
        let blank_nan = |x: f32| if x.is_nan() { String::new() } else { format!("{x:.6}") };
        let mut csv = format!("{PREDICTIONS_HEADER}\n");
        for r in rows {
            csv.push_str(&format!(
                "{},{},{},{:.6},{},{},{}\n",
                r.frame,
                r.split,
                r.previous,
                r.speed,
                blank_nan(r.truth),
                blank_nan(r.sigma),
                blank_nan(r.lateral)
            ));
        }
        let path = dir.join("predictions.csv");
        std::fs::write(&path, csv).with_context(|| format!("cannot write {}", path.display()))
    }
}

/// A velocity folder of other data than the run's: the data it was predicted on, so that
/// a folder of the same name made on other frames is refused (no `.txt`: it is not a
/// frame's speed).
const SOURCE: &str = "SOURCE";

impl RunDir {
    /// Records, in a velocity folder of other data being assembled, which data it holds:
    /// its path, then its fingerprint (`data::moseve::fingerprint`).
    pub fn write_velocity_source(dir: &Path, data_path: &str, fingerprint: &str) -> Result<()> {
        let path = dir.join(SOURCE);
        std::fs::write(&path, format!("{data_path}\n{fingerprint}\n"))
            .with_context(|| format!("cannot write {}", path.display()))
    }

    /// Refuses a velocity folder of other data that was not predicted on the data of
    /// `fingerprint` (at `data_path`).
    pub fn check_velocity_source(dir: &Path, data_path: &str, fingerprint: &str) -> Result<()> {
        let path = dir.join(SOURCE);
        let redo = format!("run `radarmoseve compensate --force --run RUN data_path={data_path}` to predict it again");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("{}: missing, so the folder's data cannot be checked; {redo}", path.display()))?;
        let mut lines = text.lines();
        let (made_on, made_fp) = (lines.next().unwrap_or(""), lines.next().unwrap_or(""));
        if made_fp != fingerprint {
            bail!("{}: these predictions were made on {made_on}, other data than {data_path}; {redo}", dir.display());
        }
        Ok(())
    }
}

/// The velocity folder's list of its files and their hashes (no `.txt`: it is not a
/// frame's speed).
const MANIFEST: &str = "MANIFEST";
/// The extension of a velocity folder's static-weight files (no `.txt`: they are not a
/// frame's speed).
const WEIGHTS: &str = "weights";
/// The velocity folder's selection (`model.eve_estimate: selection`).
const SELECTOR: &str = "selector.json";

/// The names of the plain files of `dir` other than the manifest, sorted.
fn folder_files(dir: &Path) -> Result<Vec<String>> {
    let mut names = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))? {
        let name = e?.file_name().to_string_lossy().into_owned();
        if name != MANIFEST {
            names.push(name);
        }
    }
    names.sort();
    Ok(names)
}

/// Refuses a velocity folder that is not exactly what its manifest lists, naming the file.
fn check_manifest(dir: &Path) -> Result<()> {
    let path = dir.join(MANIFEST);
    let redo = "run `radarmoseve compensate --force` to predict it again";
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{}: missing, so the folder cannot be checked; {redo}", path.display()))?;
    let mut listed = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let (name, hash) =
            line.split_once(' ').with_context(|| format!("{}:{}: not `file hash`; {redo}", path.display(), i + 1))?;
        listed.insert(name.to_string(), hash.to_string());
    }
    let present = folder_files(dir)?;
    if let Some(extra) = present.iter().find(|n| !listed.contains_key(*n)) {
        bail!("{}: not written by the velocity pass (not in {MANIFEST}); {redo}", dir.join(extra).display());
    }
    for (name, hash) in &listed {
        let file = dir.join(name);
        if !file.exists() {
            bail!("{}: missing (listed in {MANIFEST}); {redo}", file.display());
        }
        if &crate::fsutil::content_hash(&file)? != hash {
            bail!("{}: changed since the velocity pass wrote it; {redo}", file.display());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn velocity_files_hold_the_forward_speed_then_the_lateral_one_then_both_sigmas() {
        let root = std::env::temp_dir().join(format!("radarmoseve-velocities-{}", std::process::id()));
        let run = RunDir { root: root.clone() };
        let dir = run.velocity_pred();
        std::fs::create_dir_all(&dir).unwrap();
        let planar = Velocity { forward: 12.5, lateral: -0.375, sigma: None };
        let with_sigma = Velocity { forward: 7.5, lateral: 0.0, sigma: Some([0.25, 0.125]) };
        RunDir::write_speed(&dir, 5, with_sigma).unwrap();
        RunDir::write_speed(&dir, 3, Velocity::forward_only(9.25)).unwrap();
        RunDir::write_speed(&dir, 4, planar).unwrap();
        assert_eq!(std::fs::read_to_string(dir.join("000003.txt")).unwrap(), "9.250000\n", "the reference's file");
        RunDir::seal_velocities(&dir).unwrap();
        let read = RunDir::read_speeds(&dir).unwrap();
        assert_eq!((read[&3], read[&4], read[&5]), (Velocity::forward_only(9.25), planar, with_sigma));
        assert_eq!(std::fs::read_to_string(dir.join("000005.txt")).unwrap(), "7.500000 0.000000 0.125000 0.250000\n");
        std::fs::write(dir.join("000004.txt"), "1 2 3\n").unwrap();
        RunDir::seal_velocities(&dir).unwrap();
        let e = RunDir::read_speeds(&dir).unwrap_err().to_string();
        assert!(e.contains("000004.txt: 3 numbers"), "{e}");
        // The table's lateral column is read back; a blank cell is no estimate.
        let row = |frame, lateral| PredictionRow {
            frame,
            split: Split::Test,
            previous: frame - 1,
            speed: 1.0,
            truth: f32::NAN,
            sigma: f32::NAN,
            lateral,
        };
        RunDir::write_prediction_table(&dir, &[row(3, 0.5), row(4, f32::NAN)]).unwrap();
        let text = std::fs::read_to_string(dir.join("predictions.csv")).unwrap();
        assert_eq!(text.lines().nth(2), Some("4,test,3,1.000000,,,"), "{text}");
        assert_eq!(RunDir::read_laterals(&dir).unwrap(), BTreeMap::from([(3, 0.5)]));
        // A folder of other data knows which: another dataset's is refused by name.
        RunDir::write_velocity_source(&dir, "data/a", "fp-a").unwrap();
        RunDir::check_velocity_source(&dir, "elsewhere/a", "fp-a").unwrap();
        let e = RunDir::check_velocity_source(&dir, "data/b", "fp-b").unwrap_err().to_string();
        assert!(e.contains("made on data/a, other data than data/b"), "{e}");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
