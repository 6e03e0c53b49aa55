//! `radarmoseve compare`: the systems of several runs on one table, each as it is deployed
//! (the ego estimate its velocity pass gives and its MOS), next to the geometric rows of
//! the first run, over the test split and each of its categories. `make demo` ends with it.

use crate::config::{Config, EveEstimate};
use crate::evaluate::method::MethodId;
use crate::evaluate::results::{EveRow, MosRow, Results, Subset};
use crate::fsutil::write_atomic;
use anyhow::{bail, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One run: its name, config and test-split tables.
struct Run {
    name: String,
    cfg: Config,
    results: Results,
}

impl Run {
    fn read(dir: &Path) -> Result<Run> {
        let results_path = dir.join("results.json");
        if !results_path.exists() {
            bail!("{}: no results.json; run `radarmoseve evaluate --run {}` first", dir.display(), dir.display());
        }
        let cfg = Config::load(Some(&dir.join("config.yaml")), &[])?;
        let name = dir.file_name().map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into_owned());
        Ok(Run { name, cfg, results: Results::read(&results_path)? })
    }

    /// The EVE row of the estimate the run deploys: the selection's where its velocity
    /// pass chose among consistent sets, else its network's.
    fn deployed_eve(&self) -> MethodId {
        match (self.cfg.model.eve_estimate, self.cfg.model.eve_head) {
            (EveEstimate::Selection, _) => MethodId::Selection,
            (_, crate::config::EveHead::DopplerFit) => MethodId::LearnedDopplerFit,
            _ => MethodId::Learned,
        }
    }
}

/// A line of the table: what it is called and the ids of its EVE and MOS rows.
struct Line {
    name: String,
    eve: Option<MethodId>,
    mos: Option<MethodId>,
}

/// The geometric systems: an ego estimate and the threshold on the speed it gives.
fn geometric() -> Vec<Line> {
    let line = |name: &str, eve, mos| Line { name: name.into(), eve, mos };
    vec![
        line("RANSAC, paper protocol + threshold", Some(MethodId::RansacPaper), Some(MethodId::ThresholdRansacPaper)),
        line("RANSAC, full frame + threshold", Some(MethodId::RansacFull), Some(MethodId::ThresholdRansacFull)),
        line("threshold with the true velocity", None, Some(MethodId::ThresholdTrueVelocity)),
    ]
}

/// The page: a header that says where the numbers come from, then one table a subset.
pub fn page(dirs: &[PathBuf], commit: Option<&str>) -> Result<String> {
    if dirs.len() < 2 {
        bail!("compare needs at least two runs (--run A --run B)");
    }
    let runs = dirs.iter().map(|d| Run::read(d)).collect::<Result<Vec<_>>>()?;
    let first = &runs[0];
    let mut out = String::new();
    let names: Vec<&str> = runs.iter().map(|r| r.name.as_str()).collect();
    let _ = writeln!(out, "# {}, side by side\n", names.join(" and "));
    let _ = writeln!(
        out,
        "Test split of `{}`, {} EVE / {} MOS frame pairs; radarmoseve {}{}, {}, {}.\n",
        first.cfg.data_path,
        first.results.eve_pairs,
        first.results.mos_pairs,
        env!("CARGO_PKG_VERSION"),
        commit.map_or_else(String::new, |c| format!(" at commit {c}")),
        crate::commands::info::machine(),
        today(),
    );
    same_data(&runs)?;
    for (heading, eve_pairs, mos_pairs, tables) in subsets(&runs) {
        let _ = writeln!(out, "**{heading}** ({eve_pairs} EVE / {mos_pairs} MOS pairs)\n");
        table(&mut out, &runs, &tables);
        let _ = writeln!(out);
    }
    let _ = writeln!(
        out,
        "EVE MAE in m/s; 1σ and 2σ: the share of frames whose error is inside; wrong: the share off by more than {} m/s and more than 3σ (for the learned selection 2σ and 3σ are of its second σ, σ₂, for heavy tails). mIoU (frame) is the paper's mean over frames, mIoU (split) that of the split's confusion matrix, recall the share of moving points found (docs/evaluation.md).",
        crate::metrics::CONFIDENTLY_WRONG
    );
    let given: Vec<String> = dirs.iter().map(|d| format!("--run {}", d.display())).collect();
    let _ = writeln!(out, "\nWritten by `radarmoseve compare {}`.", given.join(" "));
    Ok(out)
}

/// Refuses runs evaluated on other data than the first's: their rows are of other frames.
fn same_data(runs: &[Run]) -> Result<()> {
    let first = &runs[0];
    for r in &runs[1..] {
        if r.cfg.data_path != first.cfg.data_path || r.results.eve_pairs != first.results.eve_pairs {
            bail!(
                "{} was evaluated on {} ({} EVE pairs) and {} on {} ({}): compare runs on the same data",
                first.name,
                first.cfg.data_path,
                first.results.eve_pairs,
                r.name,
                r.cfg.data_path,
                r.results.eve_pairs
            );
        }
    }
    Ok(())
}

/// A subset's EVE and MOS rows.
type Rows<'a> = (&'a [EveRow], &'a [MosRow]);

/// The tables to show, each with its heading, its pair counts and every run's rows: all
/// test frames, then each category every run has.
fn subsets(runs: &[Run]) -> Vec<(String, usize, usize, Vec<Rows<'_>>)> {
    let first = &runs[0];
    let whole: Vec<Rows> = runs.iter().map(|r| (r.results.eve.as_slice(), r.results.mos.as_slice())).collect();
    let mut out = vec![("All test frames".to_string(), first.results.eve_pairs, first.results.mos_pairs, whole)];
    for c in &first.results.categories {
        let tables: Option<Vec<Rows>> = runs
            .iter()
            .map(|r| r.results.categories.iter().find(|x| x.category == c.category).map(|x| rows(&x.tables)))
            .collect();
        if let Some(tables) = tables {
            out.push((format!("{} frames", c.category), c.tables.eve_pairs, c.tables.mos_pairs, tables));
        }
    }
    out
}

fn rows(t: &Subset) -> Rows<'_> {
    (t.eve.as_slice(), t.mos.as_slice())
}

fn table(out: &mut String, runs: &[Run], tables: &[Rows]) {
    let _ = writeln!(out, "| system | EVE MAE | 1σ | 2σ | wrong | mIoU (frame) | mIoU (split) | moving recall |");
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|");
    let mut lines: Vec<(Line, &Rows)> = runs
        .iter()
        .zip(tables)
        .map(|(r, t)| {
            (Line { name: format!("**{}**", r.name), eve: Some(r.deployed_eve()), mos: Some(MethodId::LearnedMos) }, t)
        })
        .collect();
    lines.extend(geometric().into_iter().map(|l| (l, &tables[0])));
    for (line, t) in lines {
        let eve = line.eve.and_then(|id| t.0.iter().find(|r| r.id == id));
        let mos = line.mos.and_then(|id| t.1.iter().find(|r| r.id == id));
        let dash = || "-".to_string();
        let f3 = |x: f64| format!("{x:.3}");
        let f2 = |x: f64| format!("{x:.2}");
        let cal = eve.and_then(|r| r.calibration);
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            line.name,
            eve.map_or_else(dash, |r| f3(r.metrics.mae)),
            cal.map_or_else(dash, |c| f2(c.within_1_sigma)),
            cal.map_or_else(dash, |c| f2(c.within_2_sigma)),
            cal.map_or_else(dash, |c| f3(c.confidently_wrong)),
            mos.map_or_else(dash, |r| f3(r.metrics.iou_per_frame.mean)),
            mos.map_or_else(dash, |r| f3(r.metrics.iou_confusion.mean)),
            mos.map_or_else(dash, |r| f3(r.metrics.accuracy.moving)),
        );
    }
}

/// Today's date (UTC), from the system clock.
fn today() -> String {
    let days = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs() / 86_400);
    // Civil date from days since 1970-01-01 (the proleptic Gregorian calendar).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}")
}

/// Prints the page, and writes it to `out` where given (a new file, or `force`).
pub fn command(dirs: &[PathBuf], commit: Option<&str>, out: Option<&Path>, force: bool) -> Result<()> {
    let text = page(dirs, commit)?;
    print!("{text}");
    if let Some(path) = out {
        if path.exists() && !force {
            bail!("{} exists; --force replaces it", path.display());
        }
        write_atomic(path, text.as_bytes())?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// `radarmoseve compare`: the systems of several evaluated runs on one table, each as
/// deployed, beside the first run's geometric rows.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A run folder with results.json; give two or more.
    #[arg(long = "run", required = true)]
    runs: Vec<PathBuf>,
    /// The source commit the runs were made at, for the page's header.
    #[arg(long)]
    commit: Option<String>,
    /// Also write the page here (a new file, or with --force).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace an existing --out file.
    #[arg(long)]
    force: bool,
}

impl Args {
    pub fn run(self) -> Result<()> {
        command(&self.runs, self.commit.as_deref(), self.out.as_deref(), self.force)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn eve(id: &str, mae: f64, within: Option<(f64, f64, f64)>) -> serde_json::Value {
        let mut row = json!({"id": id, "method": id, "frames": 10, "mae": mae, "mse": mae * mae,
            "precision_0_1": 0.5, "precision_0_3": 0.8, "precision_0_5": 0.9});
        if let Some((one, two, wrong)) = within {
            row["calibration"] = json!({"within_1_sigma": one, "within_2_sigma": two, "confidently_wrong": wrong});
        }
        row
    }

    fn mos(id: &str, frame: f64, split: f64, recall: f64) -> serde_json::Value {
        let per = |mean: f64| json!({"static_": mean, "moving": mean, "mean": mean});
        json!({"id": id, "method": id, "frames": 5, "points": 100, "iou_per_frame": per(frame),
            "iou_confusion": per(split), "f1": per(split), "accuracy": {"static_": 0.9, "moving": recall, "mean": 0.9},
            "overall_accuracy": 0.9})
    }

    /// A run folder with `config.yaml` (overrides on the defaults) and `results.json`.
    fn run(dir: &Path, name: &str, overrides: &[&str], own_eve: serde_json::Value, own_mae: f64) -> PathBuf {
        let root = dir.join(name);
        std::fs::create_dir_all(&root).unwrap();
        let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        std::fs::write(root.join("config.yaml"), Config::load(None, &overrides).unwrap().to_yaml()).unwrap();
        let tables = |mae: f64| {
            json!({"eve_pairs": 10, "mos_pairs": 5,
                "eve": [own_eve.clone(), eve("ransac-paper", 0.2 + mae, None), eve("ransac-full", 0.1, Some((0.3, 0.5, 0.1)))],
                "mos": [mos("learned-mos", 0.8, 0.7, 0.6), mos("threshold-ransac-full", 0.6, 0.65, 0.97),
                        mos("threshold-true-velocity", 0.7, 0.75, 1.0)]})
        };
        let mut results = tables(own_mae);
        results["split"] = json!("test");
        results["categories"] = json!([{"category": "normal", "eve_pairs": 10, "mos_pairs": 5,
            "eve": tables(own_mae)["eve"], "mos": tables(own_mae)["mos"]}]);
        results["notes"] = json!([]);
        std::fs::write(root.join("results.json"), results.to_string()).unwrap();
        Results::read(&root.join("results.json")).expect("the fixture is a results.json");
        root
    }

    #[test]
    fn each_run_shows_the_estimate_it_deploys_beside_the_geometric_rows() {
        let dir = std::env::temp_dir().join(format!("radarmoseve-compare-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let paper = run(&dir, "paper", &[], eve("learned", 0.3, None), 0.0);
        let deploy = run(
            &dir,
            "deploy",
            &["model.eve_head=doppler_fit", "model.eve_estimate=selection"],
            eve("selection", 0.02, Some((0.7, 0.95, 0.0))),
            0.0,
        );
        let text = page(&[paper.clone(), deploy.clone()], Some("abc1234")).unwrap();
        assert!(text.contains("at commit abc1234"), "{text}");
        // The deployed run's row is its selection's, with its σ's coverage.
        assert!(text.contains("| **deploy** | 0.020 | 0.70 | 0.95 | 0.000 | 0.800 | 0.700 | 0.600 |"), "{text}");
        assert!(text.contains("| **paper** | 0.300 | - | - | - |"), "{text}");
        assert!(
            text.contains("| RANSAC, full frame + threshold | 0.100 | 0.30 | 0.50 | 0.100 | 0.600 | 0.650 | 0.970 |"),
            "{text}"
        );
        assert!(
            text.contains("| threshold with the true velocity | - | - | - | - | 0.700 | 0.750 | 1.000 |"),
            "{text}"
        );
        assert!(text.contains("**normal frames** (10 EVE / 5 MOS pairs)"), "{text}");
        // Runs on other data, or not evaluated, are refused with the reason.
        let other = run(&dir, "other", &["data_path=elsewhere"], eve("learned", 0.3, None), 0.0);
        let err = page(&[paper.clone(), other], None).unwrap_err().to_string();
        assert!(err.contains("compare runs on the same data"), "{err}");
        std::fs::remove_file(deploy.join("results.json")).unwrap();
        let err = page(&[paper, deploy], None).unwrap_err().to_string();
        assert!(err.contains("no results.json") && err.contains("radarmoseve evaluate --run"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
