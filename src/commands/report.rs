//! `radarmoseve report`: one self-contained HTML page of a run (its config, every table of
//! `results.json` overall and per category with the paper's numbers beside the learned
//! model and RANSAC, and every picture) or of a study root (the aggregate tables and the
//! chart). Pictures are embedded as data URIs, so the page needs no other file.

use crate::commands::study::{Spread, VariantResult};
use crate::evaluate::report::{eve_columns, Column, MOS_COLUMNS};
use crate::evaluate::{MethodId, Results};
use anyhow::{bail, Context, Result};
use serde::Serialize;
use serde_json::Value;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The first line of every page this command writes: a page without it is not replaced.
const MARK: &str = "<!-- radarmoseve report -->";

/// The paper's numbers (Tables 1 and 2: 13.6k real frames, D = 512, N = 512), by method
/// and the metric keys of `results.json`.
const PAPER: [(MethodId, &str, f64); 3] = [
    (MethodId::Learned, "mae", 0.182),
    (MethodId::RansacPaper, "mae", 0.601),
    (MethodId::LearnedMos, "iou_per_frame.mean", 0.702),
];

/// Writes `<dir>/report.html` (or `out`) and returns its path.
pub fn report(dir: &Path, out: Option<&Path>) -> Result<PathBuf> {
    let results = dir.join("results.json");
    let text = std::fs::read_to_string(&results)
        .with_context(|| format!("cannot read {} (run `evaluate` or the pipeline first)", results.display()))?;
    let json: Value = serde_json::from_str(&text).with_context(|| format!("{}: damaged", results.display()))?;
    let name = dir.file_name().map_or("run".into(), |n| n.to_string_lossy().into_owned());
    let mut page = String::new();
    let _ = writeln!(page, "{MARK}\n<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">");
    let _ = writeln!(page, "<title>radarmoseve: {}</title>\n<style>{STYLE}</style></head><body>", escape(&name));
    let _ = writeln!(page, "<h1>{}</h1>", escape(&name));
    match &json {
        Value::Array(_) => study_page(&mut page, dir, &VariantResult::read_all(&results)?)?,
        Value::Object(_) => run_page(&mut page, dir, &Results::read(&results)?)?,
        _ => bail!("{}: neither a run's nor a study's results", results.display()),
    }
    let _ = writeln!(
        page,
        "<footer>radarmoseve {} · {}</footer></body></html>",
        env!("CARGO_PKG_VERSION"),
        escape(&dir.display().to_string())
    );
    let path = out.map_or_else(|| dir.join("report.html"), Path::to_path_buf);
    if path.exists() && !std::fs::read_to_string(&path).is_ok_and(|t| t.starts_with(MARK)) {
        bail!("{} exists and is not a report this command wrote; choose another --out", path.display());
    }
    crate::fsutil::write_atomic(&path, page.as_bytes())?;
    Ok(path)
}

const STYLE: &str = "body{font-family:sans-serif;margin:2em;max-width:1300px;color:#222}\
table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;padding:4px 8px;text-align:right}\
td:first-child,th:first-child{text-align:left}th{background:#f2f2f2}td.paper{color:#777}\
img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}pre{background:#f7f7f7;padding:1em;overflow:auto}\
footer{color:#888;margin-top:3em;font-size:small}";

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

fn run_page(page: &mut String, dir: &Path, r: &Results) -> Result<()> {
    let _ = writeln!(
        page,
        "<p>{} split: {} EVE and {} MOS pairs. The paper's column is its Tables 1 and 2 (13.6k real frames, D = 512, N = 512), where it has the method.</p>",
        r.split, r.eve_pairs, r.mos_pairs
    );
    tables(page, (&r.eve, &r.mos), "all frames", true)?;
    for c in &r.categories {
        tables(page, (&c.tables.eve, &c.tables.mos), &format!("{} frames", c.category), false)?;
    }
    if let Some(t) = &r.turning {
        let heading = format!("turning frames (|yaw rate| > {} rad/s)", t.yaw_rate_above);
        tables(page, (&t.tables.eve, &t.tables.mos), &heading, false)?;
    }
    if let Some(missing) = draw_missing_pictures(dir) {
        let _ = writeln!(page, "<h2>Pictures</h2>\n<p>{}</p>", escape(&missing));
    }
    pictures(page, &dir.join("pictures"))?;
    let config = dir.join("config.yaml");
    if let Ok(text) = std::fs::read_to_string(&config) {
        let _ = writeln!(page, "<h2>Config</h2>\n<pre>{}</pre>", escape(&text));
    }
    Ok(())
}

/// A row of a table as the page reads it: its method, and its numbers by column key.
fn row_of(id: MethodId, method: &str, row: impl Serialize) -> Result<(MethodId, String, Value)> {
    Ok((id, method.to_string(), serde_json::to_value(row)?))
}

/// The EVE and MOS tables of one set of results, with the Markdown tables' columns and
/// headings; the lateral MAE's column only where some row has one.
fn tables(
    page: &mut String,
    (eve, mos): (&[crate::evaluate::results::EveRow], &[crate::evaluate::results::MosRow]),
    heading: &str,
    paper: bool,
) -> Result<()> {
    let lateral = eve.iter().any(|row| row.lateral_mae.is_some());
    let eve = eve.iter().map(|r| row_of(r.id, &r.method, r)).collect::<Result<Vec<_>>>()?;
    let mos = mos.iter().map(|r| row_of(r.id, &r.method, r)).collect::<Result<Vec<_>>>()?;
    let both =
        [("Ego-velocity estimation", eve_columns(lateral), eve), ("Moving object segmentation", &MOS_COLUMNS[..], mos)];
    for (title, columns, rows) in both {
        if rows.is_empty() {
            continue;
        }
        let _ = writeln!(page, "<h2>{title}: {}</h2>", escape(heading));
        let _ = write!(page, "<table><tr><th>method</th>");
        for c in columns {
            let _ = write!(page, "<th>{}</th>", escape(c.head));
        }
        let _ = writeln!(page, "{}</tr>", if paper { "<th>paper</th>" } else { "" });
        for (id, method, row) in &rows {
            let _ = write!(page, "<tr><td>{}</td>", escape(method));
            for c in columns {
                let _ = write!(page, "<td>{}</td>", cell(row, c));
            }
            if paper {
                let p: Vec<String> = PAPER
                    .iter()
                    .filter(|(m, ..)| m == id)
                    .filter_map(|(_, k, v)| columns.iter().find(|c| c.key == *k).map(|c| format!("{} {v}", c.head)))
                    .collect();
                let _ =
                    write!(page, "<td class=\"paper\">{}</td>", if p.is_empty() { "-".into() } else { p.join(", ") });
            }
            let _ = writeln!(page, "</tr>");
        }
        let _ = writeln!(page, "</table>");
    }
    Ok(())
}

/// A row's value of `column` (a dotted key into nested objects) at its decimals: NaN
/// where `results.json` holds null (how JSON writes NaN), "-" where the row has none.
fn cell(row: &Value, column: &Column) -> String {
    let value = column.key.split('.').try_fold(row, |v, k| v.get(k));
    match value {
        Some(Value::Number(n)) => n.as_f64().map_or(n.to_string(), |f| format!("{f:.*}", column.decimals)),
        Some(Value::Null) => "NaN".into(),
        _ => "-".into(),
    }
}

/// Draws the run's pictures where it has none yet (the training curves, the speed plot
/// and a few bird's-eye views, as `render` draws them). Where they cannot be drawn (the
/// dataset has moved, say), returns what the page and stderr say instead: why, and the
/// command that draws them.
fn draw_missing_pictures(dir: &Path) -> Option<String> {
    let folder = dir.join("pictures");
    if !picture_files(&folder).is_empty() {
        return None;
    }
    let drawn = crate::run::Session::existing(dir, &[]).and_then(|s| super::render::render_run(&s, None, None, false));
    match drawn {
        Ok(paths) => {
            eprintln!("report: the run had no pictures; drew {} into {}", paths.len(), folder.display());
            None
        }
        Err(e) => {
            let why = format!(
                "No pictures: the run has none, and they could not be drawn ({e:#}). Draw them with `radarmoseve render --run {}` (with data_path=… where the dataset has moved), then run report again.",
                dir.display()
            );
            eprintln!("report: {why}");
            Some(why)
        }
    }
}

/// The PNG and GIF files (the sequence video) of `dir`, in name order.
fn picture_files(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut files: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "png" || x == "gif"))
        .collect();
    files.sort();
    files
}

/// Every PNG and GIF (the sequence video) of `dir`, embedded, in name order.
fn pictures(page: &mut String, dir: &Path) -> Result<()> {
    let files = picture_files(dir);
    if !files.is_empty() {
        let _ = writeln!(page, "<h2>Pictures</h2>");
    }
    for f in files {
        let name = f.file_name().unwrap_or_default().to_string_lossy().into_owned();
        embed(page, &f, &name)?;
    }
    Ok(())
}

fn embed(page: &mut String, file: &Path, name: &str) -> Result<()> {
    let bytes = std::fs::read(file).with_context(|| format!("cannot read {}", file.display()))?;
    let _ = writeln!(
        page,
        "<figure><img alt=\"{0}\" src=\"data:image/png;base64,{1}\"><figcaption>{0}</figcaption></figure>",
        escape(name),
        base64(&bytes)
    );
    Ok(())
}

fn study_page(page: &mut String, dir: &Path, variants: &[VariantResult]) -> Result<()> {
    let seeds = variants.first().map_or(0, |v| v.seeds.len());
    let _ = writeln!(page, "<p>{} variants, mean ± std over {seeds} seeds, test split.</p>", variants.len());
    type Table = fn(&VariantResult) -> &[(String, Spread)];
    let tables: [(&str, Table); 2] =
        [("Ego-velocity estimation", |v| &v.eve), ("Moving object segmentation", |v| &v.mos)];
    for (title, table) in tables {
        let _ = writeln!(page, "<h2>{title}</h2>\n<table><tr><th>variant</th><th>overrides</th>");
        for (m, _) in variants.first().map(table).unwrap_or_default() {
            let _ = write!(page, "<th>{}</th>", escape(m));
        }
        let _ = writeln!(page, "</tr>");
        for v in variants {
            let _ = write!(page, "<tr><td>{}</td><td>{}</td>", escape(&v.name), escape(&v.overrides.join(" ")));
            for (_, s) in table(v) {
                let _ = write!(page, "<td>{:.3} ± {:.3}</td>", s.mean, s.std);
            }
            let _ = writeln!(page, "</tr>");
        }
        let _ = writeln!(page, "</table>");
    }
    let chart = dir.join("results.png");
    if chart.exists() {
        embed(page, &chart, "results.png")?;
    }
    Ok(())
}

/// Standard base64 with padding (RFC 4648), for the data URIs.
fn base64(bytes: &[u8]) -> String {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(ABC[(n >> (18 - 6 * i) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// `radarmoseve report`: one self-contained HTML page of a run or of a study root.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A run folder, or a study's root folder (or give it as --run).
    #[arg(required_unless_present = "run", conflicts_with = "run")]
    dir: Option<PathBuf>,
    /// The same folder, as `render` and `evaluate` take it.
    #[arg(long)]
    run: Option<PathBuf>,
    /// Where to write the page (default: <dir>/report.html).
    #[arg(long)]
    out: Option<PathBuf>,
}

impl Args {
    pub fn run(self) -> Result<()> {
        let dir = self.dir.or(self.run).expect("clap requires one of them");
        println!("wrote {}", report(&dir, self.out.as_deref())?.display());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc_4648() {
        let cases = [("", ""), ("f", "Zg=="), ("fo", "Zm8="), ("foo", "Zm9v"), ("foobar", "Zm9vYmFy")];
        for (plain, coded) in cases {
            assert_eq!(base64(plain.as_bytes()), coded);
        }
    }

    #[test]
    fn text_is_escaped() {
        assert_eq!(escape("<a href=\"x\">&"), "&lt;a href=&quot;x&quot;&gt;&amp;");
    }
}
