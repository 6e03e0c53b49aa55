//! Studies: a set of variants, each a list of config overrides, times a set of seeds, each
//! an ordinary run folder `<train.out_dir>/<study>/<variant>/seed-<s>/`, aggregated into
//! mean ± standard deviation tables in the layout of the paper's tables.
//!
//! A seed fixes a run completely here (the paper averages "three models trained with the
//! same seed", which on its GPUs differ by nondeterminism), so a study uses distinct seeds.

use crate::commands::pipeline::pipeline;
use crate::commands::render::plot::{drawn, font, tick, Picture, FAINT, FALSE_STATIC};
use crate::config::Config;
use crate::data::Split;
use crate::evaluate::Results;
use crate::fsutil::write_atomic;
use crate::progress::duration;
use crate::run::{RunDir, Session};
use crate::train::{StageOptions, StopSignal};
use anyhow::{bail, Context, Result};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A study file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyFile {
    /// The study's folder name under `train.out_dir`.
    pub name: String,
    /// The experiment config every run starts from, relative to the study file.
    pub config: PathBuf,
    pub seeds: Vec<i64>,
    /// Overrides of every run.
    #[serde(default)]
    pub overrides: Vec<String>,
    pub variants: Vec<Variant>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    pub name: String,
    #[serde(default)]
    pub overrides: Vec<String>,
}

/// What a study writes beside its variants' folders.
const STUDY_FILES: [&str; 3] = ["results.json", "results.md", "results.png"];

/// The learned models' numbers that a study aggregates, as results.json names them.
const EVE_KEYS: [&str; 5] = ["mae", "mse", "precision_0_1", "precision_0_3", "precision_0_5"];
const MOS_KEYS: [(&str, &str); 10] = [
    ("iou_per_frame.static_", "IoU static"),
    ("iou_per_frame.moving", "IoU moving"),
    ("iou_per_frame.mean", "mIoU"),
    ("f1.static_", "F1 static"),
    ("f1.moving", "F1 moving"),
    ("f1.mean", "mean F1"),
    ("accuracy.static_", "acc static"),
    ("accuracy.moving", "acc moving"),
    ("accuracy.mean", "mAcc"),
    ("overall_accuracy", "acc (all points)"),
];

/// Mean and sample standard deviation over seeds (NaN with fewer than two).
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Spread {
    #[serde(deserialize_with = "crate::metrics::nan_if_null")]
    pub mean: f64,
    #[serde(deserialize_with = "crate::metrics::nan_if_null")]
    pub std: f64,
    pub n: usize,
}

impl Spread {
    fn of(values: &[f64]) -> Spread {
        let n = values.len();
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n as f64 - 1.0);
        Spread { mean, std: if n > 1 { var.sqrt() } else { f64::NAN }, n }
    }

    fn cell(&self, digits: usize) -> String {
        if self.std.is_nan() {
            format!("{:.digits$}", self.mean)
        } else {
            format!("{:.digits$} ± {:.digits$}", self.mean, self.std)
        }
    }
}

/// A variant's line of a study's `results.json`, read back typed by `report`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct VariantResult {
    pub name: String,
    pub overrides: Vec<String>,
    pub seeds: Vec<i64>,
    pub eve: Vec<(String, Spread)>,
    pub mos: Vec<(String, Spread)>,
}

impl VariantResult {
    /// A study's `results.json`, naming the file where it is not one this version writes.
    pub fn read_all(path: &Path) -> Result<Vec<VariantResult>> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| {
            format!(
                "{}: not the results of this version's `study` (damaged, or older: run the study again)",
                path.display()
            )
        })
    }
}

/// Reads a study file, checking every variant's config before any run starts.
pub fn read(path: &Path) -> Result<StudyFile> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read study file {}", path.display()))?;
    let de = serde_yaml::Deserializer::from_str(&text);
    let mut study: StudyFile = serde_path_to_error::deserialize(de)
        .map_err(|e| anyhow::anyhow!("{}: key `{}`: {}", path.display(), e.path(), e.inner()))?;
    if study.seeds.is_empty() || study.variants.is_empty() {
        bail!("{}: a study needs at least one seed and one variant", path.display());
    }
    let mut names = std::collections::BTreeSet::new();
    for v in std::iter::once(&study.name).chain(study.variants.iter().map(|v| &v.name)) {
        // Each becomes one folder under train.out_dir.
        crate::fsutil::ensure_folder_name(v).with_context(|| format!("{}", path.display()))?;
    }
    for v in &study.variants {
        if !names.insert(v.name.as_str()) {
            bail!("{}: variant `{}` is listed twice", path.display(), v.name);
        }
        if STUDY_FILES.contains(&v.name.as_str()) {
            bail!("{}: variant `{}` would be a folder in place of the study's own {}", path.display(), v.name, v.name);
        }
    }
    distinct_seeds(&study.seeds).with_context(|| path.display().to_string())?;
    study.config = path.parent().unwrap_or(Path::new(".")).join(&study.config);
    Ok(study)
}

/// The config of one run of the study.
fn run_config(study: &StudyFile, variant: &Variant, seed: i64, extra: &[String], out: &Path) -> Result<Config> {
    let mut o: Vec<String> = study.overrides.iter().chain(&variant.overrides).chain(extra).cloned().collect();
    o.push(format!("seed={seed}"));
    o.push(format!("experiment=seed-{seed}"));
    o.push(format!("train.out_dir={}", out.join(&variant.name).display()));
    Config::load(Some(&study.config), &o)
        .with_context(|| format!("study {} variant {} seed {seed}", study.name, variant.name))
}

/// " (at most about 12 min left, 4.1 min a run)" for `left` runs still to go at the mean
/// of those `took`, an upper bound since some may be finished; nothing before any ran.
fn time_left(took: &[f64], left: usize) -> String {
    if took.is_empty() {
        return String::new();
    }
    let per_run = took.iter().sum::<f64>() / took.len() as f64;
    let (all, one) = (duration(per_run * left as f64), duration(per_run));
    format!(" (at most about {all} left, {one} a run)")
}

/// Each seed is one run: a seed listed twice would count one run twice in the spread.
fn distinct_seeds(seeds: &[i64]) -> Result<()> {
    let mut seen = std::collections::BTreeSet::new();
    if let Some(s) = seeds.iter().find(|s| !seen.insert(**s)) {
        bail!("seed {s} is listed twice (each seed is one run)");
    }
    Ok(())
}

/// Runs the study at `path`: every (variant, seed) not finished yet, resuming interrupted
/// ones, then the aggregate into `<train.out_dir>/<study>/`; returns that folder. `seeds`,
/// where given, replace the file's seeds (a quicker look with fewer of them, or more).
/// A finished run made with another config (another `data_path`, say) is an error that
/// names the differing keys, as `pipeline` does, or with `force` is run again.
pub fn run(path: &Path, seeds: Option<Vec<i64>>, extra: &[String], force: bool, stop: &StopSignal) -> Result<PathBuf> {
    let mut study = read(path)?;
    if let Some(seeds) = seeds {
        if seeds.is_empty() {
            bail!("--seeds: give at least one seed");
        }
        distinct_seeds(&seeds).context("--seeds")?;
        study.seeds = seeds;
    }
    let base = Config::load(Some(&study.config), &[study.overrides.clone(), extra.to_vec()].concat())?;
    let root = Path::new(&base.train.out_dir).join(&study.name);
    let runs: Vec<(&Variant, i64)> =
        study.variants.iter().flat_map(|v| study.seeds.iter().map(move |&s| (v, s))).collect();
    let configs = runs.iter().map(|(v, s)| run_config(&study, v, *s, extra, &root)).collect::<Result<Vec<_>>>()?;
    // How long the runs trained here took, for the time left (finished ones are skipped).
    let mut took: Vec<f64> = Vec::new();
    for (i, ((variant, seed), cfg)) in runs.iter().zip(configs).enumerate() {
        let dir = root.join(&variant.name).join(format!("seed-{seed}"));
        println!(
            "study {}: run {}/{}: {} seed {seed}{}",
            study.name,
            i + 1,
            runs.len(),
            variant.name,
            time_left(&took, runs.len() - i)
        );
        let mut redo = false;
        match results_split(&dir.join("results.json"))? {
            Some(Split::Test) => match (RunDir { root: dir.clone() }.bind_config(&cfg, false), force) {
                (Ok(()), _) => {
                    println!("study {}: {} has its results; skipping", study.name, dir.display());
                    continue;
                }
                (Err(e), false) => {
                    return Err(e.context(format!(
                        "study {}: a finished run does not match the study's config; pass --force to run it again",
                        study.name
                    )))
                }
                (Err(e), true) => {
                    println!("study {}: {e}: running it again (--force)", study.name);
                    redo = true;
                }
            },
            Some(split) => println!(
                "study {}: {} holds results of the {split} split (an evaluate --split {split}): evaluating the test split again",
                study.name,
                dir.display()
            ),
            None => {}
        }
        let t = std::time::Instant::now();
        let s = Session::open(cfg, redo)?;
        pipeline(&s, StageOptions { resume: !redo, force: redo }, stop)?;
        took.push(t.elapsed().as_secs_f64());
    }
    let results = study.variants.iter().map(|v| aggregate(&root, v, &study.seeds)).collect::<Result<Vec<_>>>()?;
    let [json, md_file, png] = STUDY_FILES.map(|f| root.join(f));
    write_atomic(&json, serde_json::to_string_pretty(&results)?.as_bytes())?;
    let md = markdown(&study, &results);
    print!("{md}");
    write_atomic(&md_file, md.as_bytes())?;
    chart(&study, &results)?.save(&png)?;
    Ok(root)
}

/// A number of a results.json row by its dotted key; NaN where the run has no such row.
fn value(row: Option<impl Serialize>, key: &str) -> f64 {
    let row = row.and_then(|r| serde_json::to_value(r).ok()).unwrap_or_default();
    key.split('.').fold(&row, |v, k| &v[k]).as_f64().unwrap_or(f64::NAN)
}

/// The split of a run's results.json, `None` where the run has none yet.
fn results_split(p: &Path) -> Result<Option<Split>> {
    if !p.exists() {
        return Ok(None);
    }
    Ok(Some(Results::read(p)?.split))
}

fn aggregate(root: &Path, variant: &Variant, seeds: &[i64]) -> Result<VariantResult> {
    let mut runs = Vec::new();
    for seed in seeds {
        let p = root.join(&variant.name).join(format!("seed-{seed}")).join("results.json");
        let r = Results::read(&p)?;
        // Never averaged under "test split" unless they are (the loop above re-evaluates).
        if r.split != Split::Test {
            bail!("{}: results of the {} split, not the test split", p.display(), r.split);
        }
        runs.push(r);
    }
    let eve = |key: &str| Spread::of(&runs.iter().map(|r| value(r.learned().0, key)).collect::<Vec<_>>());
    let mos = |key: &str| Spread::of(&runs.iter().map(|r| value(r.learned().1, key)).collect::<Vec<_>>());
    Ok(VariantResult {
        name: variant.name.clone(),
        overrides: variant.overrides.clone(),
        seeds: seeds.to_vec(),
        eve: EVE_KEYS.iter().map(|k| (k.to_string(), eve(k))).collect(),
        mos: MOS_KEYS.iter().map(|(k, _)| (k.to_string(), mos(k))).collect(),
    })
}

/// Tables 1 and 2 of the paper (MOS IoU/F1/accuracy; EVE MAE/MSE/precision), one row per
/// variant, as mean ± std over the seeds.
pub fn markdown(study: &StudyFile, results: &[VariantResult]) -> String {
    let mut out = String::new();
    let seeds: Vec<String> = study.seeds.iter().map(|s| s.to_string()).collect();
    let _ = writeln!(out, "# Study {}: mean ± std over {} seeds ({})\n", study.name, seeds.len(), seeds.join(", "));
    let _ = writeln!(out, "## Moving object segmentation (test split, learned model)\n");
    let names: Vec<&str> = MOS_KEYS.iter().map(|(_, n)| *n).collect();
    let _ = writeln!(out, "| variant | {} |", names.join(" | "));
    let _ = writeln!(out, "|---|{}", "---|".repeat(names.len()));
    for r in results {
        let cells: Vec<String> = r.mos.iter().map(|(_, s)| s.cell(3)).collect();
        let _ = writeln!(out, "| {} | {} |", r.name, cells.join(" | "));
    }
    let _ = writeln!(out, "\n## Ego-velocity estimation (test split, learned model)\n");
    let _ = writeln!(out, "| variant | MAE (m/s) | MSE | prec@0.1 | prec@0.3 | prec@0.5 |\n|---|---|---|---|---|---|");
    for r in results {
        let cells: Vec<String> = r.eve.iter().map(|(_, s)| s.cell(3)).collect();
        let _ = writeln!(out, "| {} | {} |", r.name, cells.join(" | "));
    }
    let _ = writeln!(out, "\n## Variants\n");
    for r in results {
        let o = if r.overrides.is_empty() { "the configured model".to_string() } else { r.overrides.join(" ") };
        let _ = writeln!(out, "- {}: {o}", r.name);
    }
    let _ = writeln!(
        out,
        "\nEach seed is a separate run (a seed fixes a run completely); ± is the sample standard deviation. \
         mIoU is the reference's per-frame IoU; F1 and accuracy come from the split's confusion matrix."
    );
    out
}

/// Bars of mIoU and EVE MAE per variant: the mean over seeds with ±1 std error bars, each
/// bar labelled with its value, and the seeds in the title.
fn chart(study: &StudyFile, results: &[VariantResult]) -> Result<Picture> {
    let pick = |r: &VariantResult, table: &str, key: &str| {
        let list = if table == "mos" { &r.mos } else { &r.eve };
        list.iter().find(|(k, _)| k == key).map(|(_, s)| *s)
    };
    let seeds = study.seeds.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(", ");
    let title = format!("study {}: mean ± std over {} seeds ({seeds}), test split", study.name, study.seeds.len());
    Picture::draw(1300, 600, |root| {
        let root = drawn(root.titled(&title, font(18)))?;
        let n = results.len() as i32;
        for (area, (table, key, name)) in root
            .split_evenly((1, 2))
            .iter()
            .zip([("mos", "iou_per_frame.mean", "MOS mIoU"), ("eve", "mae", "EVE MAE (m/s)")])
        {
            let spreads: Vec<Option<Spread>> = results.iter().map(|r| pick(r, table, key)).collect();
            let top =
                spreads.iter().flatten().map(|s| s.mean + if s.std.is_nan() { 0.0 } else { s.std }).fold(0.0, f64::max);
            let mut chart = drawn(
                ChartBuilder::on(area)
                    .caption(name, font(16))
                    .margin(16)
                    .x_label_area_size(50)
                    .y_label_area_size(60)
                    .build_cartesian_2d((0..n).into_segmented(), 0.0..(top * 1.2).max(1e-3)),
            )?;
            drawn(
                chart
                    .configure_mesh()
                    .disable_x_mesh()
                    .light_line_style(FAINT)
                    .label_style(font(13))
                    .y_label_formatter(&tick)
                    .x_label_formatter(&|v| match v {
                        SegmentValue::CenterOf(i) => results.get(*i as usize).map_or(String::new(), |r| r.name.clone()),
                        _ => String::new(),
                    })
                    .draw(),
            )?;
            for (i, s) in spreads.iter().enumerate() {
                let Some(s) = s else { continue };
                let i = i as i32;
                let bar = Rectangle::new(
                    [(SegmentValue::Exact(i), 0.0), (SegmentValue::Exact(i + 1), s.mean)],
                    FALSE_STATIC.mix(0.8).filled(),
                );
                drawn(chart.draw_series([bar]))?;
                let centre = SegmentValue::CenterOf(i);
                let label =
                    if s.std.is_nan() { format!("{:.3}", s.mean) } else { format!("{:.3} ± {:.3}", s.mean, s.std) };
                if !s.std.is_nan() {
                    drawn(chart.draw_series([ErrorBar::new_vertical(
                        centre.clone(),
                        s.mean - s.std,
                        s.mean,
                        s.mean + s.std,
                        BLACK.stroke_width(2),
                        12,
                    )]))?;
                }
                let above = s.mean + if s.std.is_nan() { 0.0 } else { s.std };
                let text =
                    Text::new(label, (centre, above + 0.04 * top), font(13).pos(Pos::new(HPos::Center, VPos::Bottom)));
                drawn(chart.draw_series([text]))?;
            }
        }
        Ok(())
    })
}

/// `radarmoseve study`: a study file's variants × seeds of the pipeline, then mean ± std
/// tables.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A study YAML file (see studies/).
    file: PathBuf,
    /// Seeds to run instead of the file's, comma-separated (`--seeds 1,2`).
    #[arg(long, value_delimiter = ',')]
    seeds: Option<Vec<i64>>,
    /// Run again the finished runs whose config differs from the study's (another
    /// `data_path`, say), instead of refusing.
    #[arg(long)]
    force: bool,
    /// Overrides applied to every run, such as `data_path=...` or `eve.epoch=2`.
    overrides: Vec<String>,
}

impl Args {
    pub fn run(self, stop: &StopSignal) -> Result<()> {
        let root = run(&self.file, self.seeds, &self.overrides, self.force, stop)?;
        println!("study: wrote {} and results.md", root.join("results.json").display());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_time_left_is_the_mean_run_times_the_runs_to_go() {
        assert_eq!(time_left(&[], 4), "");
        assert_eq!(time_left(&[30.0, 50.0], 3), " (at most about 2.0 min left, 40 s a run)");
        assert_eq!(time_left(&[600.0], 2), " (at most about 20.0 min left, 10.0 min a run)");
    }

    fn study(text: &str) -> Result<StudyFile> {
        let dir = std::env::temp_dir().join(format!("radarmoseve-study-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(format!("s{}.yaml", text.len()));
        std::fs::write(&path, text).unwrap();
        read(&path)
    }

    const HEAD: &str = "name: s\nconfig: c.yaml\nseeds: [1, 2]\n";

    #[test]
    fn a_study_file_names_its_mistakes() {
        let ok = study(&format!("{HEAD}variants:\n  - name: a\n  - name: b\n    overrides: [seed=3]\n")).unwrap();
        assert_eq!(ok.variants.len(), 2);
        let dir = std::env::temp_dir().join(format!("radarmoseve-study-unit-{}", std::process::id()));
        assert_eq!(ok.config, dir.join("c.yaml"), "relative to the study file");
        let e = |t: String| format!("{:#}", study(&t).unwrap_err());
        assert!(e(format!("{HEAD}variants:\n  - name: a\n  - name: a\n")).contains("listed twice"));
        assert!(e(format!("{HEAD}variants:\n  - name: ../x\n")).contains("one folder name"));
        assert!(e(format!("{HEAD}variants: []\n")).contains("at least one"));
        assert!(e(format!("{HEAD}variants:\n  - nam: a\n")).contains("unknown field"));
        assert!(e(format!("{HEAD}variants:\n  - name: results.md\n")).contains("the study's own results.md"));
        let twice = "name: s\nconfig: c.yaml\nseeds: [1, 1]\nvariants:\n  - name: a\n";
        assert!(e(twice.to_string()).contains("seed 1 is listed twice"));
    }

    #[test]
    fn spreads_are_sample_statistics_and_undefined_for_one_seed() {
        let s = Spread::of(&[1.0, 3.0]);
        assert_eq!((s.mean, s.n), (2.0, 2));
        assert!((s.std - 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(s.cell(2), "2.00 ± 1.41");
        let one = Spread::of(&[0.5]);
        assert!(one.std.is_nan() && one.cell(3) == "0.500");
    }
}
