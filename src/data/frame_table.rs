//! The optional per-frame CSV files beside a dataset (`frames.csv`, `motion.csv`): a
//! header naming the columns, then one row per frame. Every error names the file and line.

use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// The named columns of each row of `path`, by frame (the `frame` column); None where the
/// file does not exist. `example` is a header shown when a column is missing.
pub fn read(path: &Path, columns: &[&str], example: &str) -> Result<Option<BTreeMap<u32, Row>>> {
    if !path.exists() {
        return Ok(None);
    }
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(true)
        .from_path(path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let header = reader.headers().with_context(|| format!("{}:1: cannot read the header", path.display()))?.clone();
    let position = |name: &str| {
        header.iter().position(|h| h == name).with_context(|| {
            format!("{}:1: no `{name}` column (the header names the columns, e.g. `{example}`)", path.display())
        })
    };
    let frame_column = position("frame")?;
    let wanted: Vec<usize> = columns.iter().map(|c| position(c)).collect::<Result<_>>()?;
    let mut out = BTreeMap::new();
    for record in reader.records() {
        let record = record.with_context(|| format!("cannot read {}", path.display()))?;
        let line = record.position().map_or(0, |p| p.line());
        let at = format!("{}:{line}", path.display());
        let field = |i: usize| {
            record.get(i).with_context(|| format!("{at}: {} fields, the header has {}", record.len(), header.len()))
        };
        let f = field(frame_column)?;
        let frame: u32 = f.parse().with_context(|| format!("{at}: frame `{f}` is not a frame number"))?;
        let values = wanted.iter().map(|&i| field(i).map(str::to_string)).collect::<Result<Vec<String>>>()?;
        if out.insert(frame, Row { at, values }).is_some() {
            bail!("{}:{line}: frame {frame} is listed again", path.display());
        }
    }
    Ok(Some(out))
}

/// A row's values of the asked columns, in their order, with "file:line" for errors.
#[derive(Debug)]
pub struct Row {
    pub at: String,
    pub values: Vec<String>,
}

impl Row {
    /// Column `i` as a finite number, `name` for the error.
    pub fn number(&self, i: usize, name: &str) -> Result<f64> {
        let v = &self.values[i];
        match v.parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            _ => bail!("{}: {name} `{v}` is not a finite number", self.at),
        }
    }
}
