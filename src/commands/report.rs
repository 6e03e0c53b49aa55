//! `radarmoseve report`: one self-contained HTML page of a run (its config, every table of
//! `results.json` overall and per category with the paper's numbers beside the learned
//! model and RANSAC, and every picture) or of a study root (the aggregate tables and the
//! chart). Pictures are embedded as data URIs, so the page needs no other file.

use anyhow::{bail, Context, Result};
use serde_json::Value;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The first line of every page this command writes: a page without it is not replaced.
const MARK: &str = "<!-- radarmoseve report -->";

/// The paper's numbers (Tables 1 and 2: 13.6k real frames, D = 512, N = 512), by the
/// method names `evaluate` writes and the metric keys of `results.json`.
const PAPER: [(&str, &str, f64); 3] = [
    ("RadarMOSEVE (learned)", "mae", 0.182),
    ("RANSAC, paper protocol (Kellner 2013)", "mae", 0.601),
    ("RadarMOSEVE (learned)", "iou_per_frame", 0.702),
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
        Value::Array(variants) => study_page(&mut page, dir, variants)?,
        Value::Object(_) => run_page(&mut page, dir, &json)?,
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

fn run_page(page: &mut String, dir: &Path, r: &Value) -> Result<()> {
    let split = r["split"].as_str().unwrap_or("?");
    let _ = writeln!(
        page,
        "<p>{split} split: {} EVE and {} MOS pairs. The paper's column is its Tables 1 and 2 (13.6k real frames, D = 512, N = 512), where it has the method.</p>",
        r["eve_pairs"], r["mos_pairs"]
    );
    tables(page, r, "all frames", true);
    for c in r["categories"].as_array().into_iter().flatten() {
        tables(page, c, &format!("{} frames", c["category"].as_str().unwrap_or("?")), false);
    }
    if let Some(t) = r.get("turning") {
        tables(page, t, &format!("turning frames (|yaw rate| > {} rad/s)", t["yaw_rate_above"]), false);
    }
    pictures(page, &dir.join("pictures"))?;
    let config = dir.join("config.yaml");
    if let Ok(text) = std::fs::read_to_string(&config) {
        let _ = writeln!(page, "<h2>Config</h2>\n<pre>{}</pre>", escape(&text));
    }
    Ok(())
}

/// The EVE and MOS tables of one set of results, a column per metric.
fn tables(page: &mut String, r: &Value, heading: &str, paper: bool) {
    for (key, title) in [("eve", "Ego-velocity estimation"), ("mos", "Moving object segmentation")] {
        let Some(rows) = r[key].as_array().filter(|rows| !rows.is_empty()) else { continue };
        let _ = writeln!(page, "<h2>{title}: {}</h2>", escape(heading));
        // Every row's columns, in the order they first appear: only some rows have a σ or
        // a lateral speed.
        let mut columns: Vec<String> = Vec::new();
        for (k, _) in rows.iter().flat_map(flat) {
            if !columns.contains(&k) {
                columns.push(k);
            }
        }
        let _ = write!(page, "<table><tr><th>method</th>");
        for c in &columns {
            let _ = write!(page, "<th>{}</th>", escape(c));
        }
        let _ = writeln!(page, "{}</tr>", if paper { "<th>paper</th>" } else { "" });
        for row in rows {
            let method = row["method"].as_str().unwrap_or("?");
            let values: std::collections::BTreeMap<String, String> = flat(row).into_iter().collect();
            let _ = write!(page, "<tr><td>{}</td>", escape(method));
            for c in &columns {
                let _ = write!(page, "<td>{}</td>", values.get(c).map_or("-", String::as_str));
            }
            if paper {
                let p: Vec<String> = PAPER
                    .iter()
                    .filter(|(m, k, _)| *m == method && columns.iter().any(|c| c == k))
                    .map(|(_, k, v)| format!("{k} {v}"))
                    .collect();
                let _ =
                    write!(page, "<td class=\"paper\">{}</td>", if p.is_empty() { "-".into() } else { p.join(", ") });
            }
            let _ = writeln!(page, "</tr>");
        }
        let _ = writeln!(page, "</table>");
    }
}

/// A row's numbers under their dotted keys, in the row's order, without the method.
fn flat(row: &Value) -> Vec<(String, String)> {
    let mut out = Vec::new();
    fn walk(prefix: &str, v: &Value, out: &mut Vec<(String, String)>) {
        match v {
            Value::Object(m) => {
                for (k, v) in m {
                    let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                    walk(&key, v, out);
                }
            }
            Value::Number(n) => out.push((
                prefix.to_string(),
                n.as_f64()
                    .map_or(n.to_string(), |f| if f.fract() == 0.0 { format!("{f:.0}") } else { format!("{f:.3}") }),
            )),
            Value::Null => out.push((prefix.to_string(), "NaN".into())),
            _ => {}
        }
    }
    walk("", row, &mut out);
    out.retain(|(k, _)| k != "method");
    out
}

/// Every PNG and GIF (the sequence video) of `dir`, embedded, in name order.
fn pictures(page: &mut String, dir: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Ok(()) };
    let mut files: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "png" || x == "gif"))
        .collect();
    files.sort();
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

fn study_page(page: &mut String, dir: &Path, variants: &[Value]) -> Result<()> {
    let seeds = variants.first().and_then(|v| v["seeds"].as_array()).map_or(0, Vec::len);
    let _ = writeln!(page, "<p>{} variants, mean ± std over {seeds} seeds, test split.</p>", variants.len());
    for (key, title) in [("eve", "Ego-velocity estimation"), ("mos", "Moving object segmentation")] {
        let _ = writeln!(page, "<h2>{title}</h2>\n<table><tr><th>variant</th><th>overrides</th>");
        let metrics: Vec<&str> = variants
            .first()
            .and_then(|v| v[key].as_array())
            .into_iter()
            .flatten()
            .filter_map(|m| m[0].as_str())
            .collect();
        for m in &metrics {
            let _ = write!(page, "<th>{}</th>", escape(m));
        }
        let _ = writeln!(page, "</tr>");
        for v in variants {
            let overrides: Vec<&str> =
                v["overrides"].as_array().into_iter().flatten().filter_map(Value::as_str).collect();
            let _ = write!(
                page,
                "<tr><td>{}</td><td>{}</td>",
                escape(v["name"].as_str().unwrap_or("?")),
                escape(&overrides.join(" "))
            );
            for pair in v[key].as_array().into_iter().flatten() {
                let (mean, std) =
                    (pair[1]["mean"].as_f64().unwrap_or(f64::NAN), pair[1]["std"].as_f64().unwrap_or(f64::NAN));
                let _ = write!(page, "<td>{mean:.3} ± {std:.3}</td>");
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
