//! `radarmoseve adapt`: a trained run fine-tuned on a recording without labels or ego
//! speeds, into a new run. The source run labels the recording together with geometry
//! (`crate::adapt`); the pseudo-labelled dataset is written beside the new run; then the
//! staged trainer (EVE, the velocity pass, MOS) runs on it, every stage starting from the
//! source's best models, resumable like any run.

use super::infer::{InferMode, Input, Outcome, Prepared, RunAndData};
use crate::adapt::{Before, Counts, FrameFit, Labeller, Settings, Teaching};
use crate::config::Config;
use crate::data::{Frame, LabelKind, LayoutMeta, Split};
use crate::predict::Limits;
use crate::run::{RunDir, Session};
use crate::task::Task;
use crate::train::{predict_velocities, train_stage, StageOptions, StopSignal};
use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// `--run`: the trained source run (EVE and MOS), which teaches and which training
    /// starts from. `--data`: the recording to adapt to; its labels and ego speeds, where
    /// it has them, are never read.
    #[command(flatten)]
    from: RunAndData,
    /// The new run folder. Its pseudo-labelled dataset is written beside it, as
    /// `OUT-pseudo-labels`.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    settings: Settings,
    /// Continue an interrupted adaptation.
    #[arg(long)]
    resume: bool,
    /// Overrides of the new run's config (the source's), such as `epoch=5`. Those of
    /// `data.` (such as `data.frame_interval=1`) apply to the teacher's predictions too.
    overrides: Vec<String>,
}

/// What `adapt.yaml` in the pseudo-labelled dataset records: where the labels came from
/// and what they kept. A resume reuses the dataset only when the first three match.
#[derive(Debug, Serialize, serde::Deserialize, PartialEq)]
struct Record {
    source: String,
    target: String,
    settings: Settings,
    /// The overrides the teacher predicted with.
    teacher_overrides: Vec<String>,
    frames: usize,
    trusted: usize,
    no_teacher: usize,
    no_fit: usize,
    disagree: usize,
    static_points: usize,
    moving_points: usize,
    unknown_points: usize,
}

/// The frames of a target without train and val splits go to train and val by blocks of
/// at most this many frames: every seventh block is val, as the synthetic pattern.
const BLOCK: usize = 50;

impl Args {
    pub fn run(self, stop: &StopSignal) -> Result<()> {
        let source = self.from.run.as_path();
        let (source_run, source_cfg) = RunDir::open(source, &[])?;
        for task in [Task::Eve, Task::Mos] {
            if !source_run.best(task).is_file() {
                bail!(
                    "{}: the source run has no trained {task} (no {}); adapt fine-tunes a run with both stages",
                    source.display(),
                    source_run.best(task).display()
                );
            }
        }
        let labels = labels_dir(&self.out)?;
        check_target(&self.from.data, Path::new(&source_cfg.data_path))?;
        if !self.resume {
            crate::fsutil::ensure_new(&self.out)?;
            crate::fsutil::ensure_new(&labels)?;
        }
        crate::fsutil::ensure_outside_datasets(&self.out, "adapt")?;
        let source_abs = std::fs::canonicalize(source).with_context(|| format!("--run {}", source.display()))?;
        let target_abs =
            std::fs::canonicalize(&self.from.data).with_context(|| format!("--data {}", self.from.data.display()))?;
        // The new run's config is checked (an unknown key, a bad value) before anything is written.
        let cfg = adapted_config(&source_run, &source_abs, &labels, &self.out, &self.overrides)?;
        let teacher: Vec<String> = self.overrides.iter().filter(|o| o.starts_with("data.")).cloned().collect();
        let record = Record::new(&source_abs, &target_abs, self.settings, teacher);
        if labels.exists() {
            reuse(&labels, &record)?;
        } else {
            let input = self.from.input();
            pseudo_label(
                &source_abs,
                &input,
                Labeller::new(self.settings, &source_cfg.baselines, cfg.data.doppler),
                record,
                &labels,
            )?;
        }
        let s = Session::open(cfg, false)?;
        let opts = StageOptions { resume: self.resume, force: false };
        train_stage(&s, Task::Eve, opts, stop)?;
        predict_velocities(&s, false)?;
        train_stage(&s, Task::Mos, opts, stop)?;
        println!(
            "adapt: wrote {} (trained on the pseudo-labels in {}); where the target has labels, score it with \
             `radarmoseve compensate --run {out} data_path=TARGET` then `radarmoseve evaluate --run {out} data_path=TARGET`",
            self.out.display(),
            labels.display(),
            out = self.out.display()
        );
        Ok(())
    }
}

/// `OUT-pseudo-labels`, beside the run: a run never holds a dataset.
fn labels_dir(out: &Path) -> Result<PathBuf> {
    let name = out.file_name().with_context(|| format!("--out {}: not a folder name", out.display()))?;
    let mut name = name.to_os_string();
    name.push("-pseudo-labels");
    Ok(out.with_file_name(name))
}

/// Refuses the source run's own dataset as the target: adapting to it would train on
/// pseudo-labels of what the source was trained on with true ones.
fn check_target(target: &Path, source_data: &Path) -> Result<()> {
    let (t, s) = (std::fs::canonicalize(target), std::fs::canonicalize(source_data));
    if let (Ok(t), Ok(s)) = (t, s) {
        if t == s {
            bail!(
                "--data {}: the source run's own dataset (its data_path); adapt learns a recording the source was not trained on",
                target.display()
            );
        }
    }
    Ok(())
}

impl Record {
    fn new(source: &Path, target: &Path, settings: Settings, teacher_overrides: Vec<String>) -> Record {
        Record {
            source: source.display().to_string(),
            target: target.display().to_string(),
            settings,
            teacher_overrides,
            frames: 0,
            trusted: 0,
            no_teacher: 0,
            no_fit: 0,
            disagree: 0,
            static_points: 0,
            moving_points: 0,
            unknown_points: 0,
        }
    }

    fn with_counts(self, c: &Counts) -> Record {
        Record {
            frames: c.frames,
            trusted: c.trusted,
            no_teacher: c.no_teacher,
            no_fit: c.no_fit,
            disagree: c.disagree,
            static_points: c.static_points,
            moving_points: c.moving_points,
            unknown_points: c.unknown_points,
            ..self
        }
    }
}

/// A resume's pseudo-labels: those written before, if they were made the same way.
fn reuse(labels: &Path, want: &Record) -> Result<()> {
    let path = labels.join("adapt.yaml");
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let had: Record =
        serde_yaml::from_str(&text).with_context(|| format!("{}: not an adapt record", path.display()))?;
    let made = |r: &Record| (r.source.clone(), r.target.clone(), r.settings, r.teacher_overrides.clone());
    if made(&had) != made(want) {
        bail!(
            "{}: made from {} on {} with {:?} and overrides {:?}, not from {} on {} with {:?} and overrides {:?}; \
             choose a new --out",
            labels.display(),
            had.source,
            had.target,
            had.settings,
            had.teacher_overrides,
            want.source,
            want.target,
            want.settings,
            want.teacher_overrides
        );
    }
    println!("adapt: reusing the pseudo-labels in {}", labels.display());
    Ok(())
}

/// The source run's stream over the target, its predictions labelled with geometry,
/// written as a dataset (atomically: a kill leaves none).
fn pseudo_label(source: &Path, input: &Input, labeller: Labeller, record: Record, dst: &Path) -> Result<()> {
    let prepared = Prepared::open(source, input, &record.teacher_overrides)?;
    let frames = &prepared.rec.frames;
    if frames.is_empty() {
        bail!("--data {}: no frames to adapt to", input.path.display());
    }
    // The teacher's estimate where it made one. Its trust flags (σ, speed steps) are not
    // used: out of its domain it flags most frames, and the agreement with geometry is
    // the test that counts.
    let mut taught: BTreeMap<u32, (f32, Vec<f32>)> = BTreeMap::new();
    let mut job = prepared.job(InferMode::Stream, Limits { max_sigma: 1.0, max_step: 1.0 });
    job.run(|f, outcome| {
        if let Outcome::Predicted { estimate, rows, .. } = outcome {
            taught.insert(f.number, (estimate.speed, rows.iter().map(|r| r.1).collect()));
        }
        Ok(())
    })?;
    let splits = adapt_splits(frames, prepared.rec.splits.as_ref());
    let mut counts = Counts::default();
    let mut out = Vec::new();
    let kept: std::collections::BTreeSet<u32> = splits.values().flatten().copied().collect();
    // The frame before, where it is the recording's previous one and also kept: a test
    // frame's points stay out of the labels as out of the dataset.
    let dt = 1.0 / prepared.rec.rate_hz.unwrap_or(prepared.cfg.data.frame_rate_hz);
    let mut previous: Option<(&Frame, FrameFit)> = None;
    for f in frames.iter().filter(|f| kept.contains(&f.number)) {
        let teaching = taught.get(&f.number).map(|(speed, moving)| Teaching { speed: *speed, moving });
        let fit = labeller.fit(f, prepared.cfg.seed as u64 ^ f.number as u64);
        let before =
            previous.as_ref().filter(|(b, _)| b.number + 1 == f.number).map(|(frame, fit)| Before { frame, fit, dt });
        let l = labeller.label(f, fit.as_ref(), teaching, before);
        counts.add(&l);
        out.push(Frame { number: f.number, points: f.points.clone(), labels: Some(l.labels), ego_speed: l.speed });
        previous = fit.map(|fit| (f, fit));
    }
    if counts.trusted == 0 {
        bail!(
            "--data {}: no frame trusted ({} where the source's ego speed and the geometry's differ by more than \
             --agree {} m/s, {} without a prediction, {} without a fit); nothing written",
            input.path.display(),
            counts.disagree,
            labeller.settings.agree,
            counts.no_teacher,
            counts.no_fit
        );
    }
    let record = record.with_counts(&counts);
    println!(
        "adapt: {} frames pseudo-labelled, {} trusted ({} without a teacher's estimate, {} without a fit, {} where \
         teacher and geometry disagree); points {} static, {} moving, {} unknown",
        counts.frames,
        counts.trusted,
        counts.no_teacher,
        counts.no_fit,
        counts.disagree,
        counts.static_points,
        counts.moving_points,
        counts.unknown_points
    );
    let meta = LayoutMeta { source: "adapt".into(), labels: LabelKind::Pseudo, speed: true, extra: BTreeMap::new() };
    let yaml = serde_yaml::to_string(&record)?;
    crate::data::moseve::write_with(dst, &out, &splits, &meta, &[("adapt.yaml", &yaml)])
}

/// The target's train and val splits where it has both (its test split stays unseen),
/// else every frame in contiguous blocks, one in seven val (blocks shorter than
/// [`BLOCK`] where the recording has fewer than seven of them, so that val has frames).
fn adapt_splits(frames: &[Frame], splits: Option<&BTreeMap<Split, Vec<u32>>>) -> BTreeMap<Split, Vec<u32>> {
    let has = |s: Split| splits.and_then(|m| m.get(&s)).is_some_and(|v| !v.is_empty());
    let mut out: BTreeMap<Split, Vec<u32>> = BTreeMap::new();
    if has(Split::Train) && has(Split::Val) {
        let m = splits.expect("splits");
        out.insert(Split::Train, m[&Split::Train].clone());
        out.insert(Split::Val, m[&Split::Val].clone());
        out.insert(Split::Test, Vec::new());
        return out;
    }
    for s in Split::ALL {
        out.insert(s, Vec::new());
    }
    let block = (frames.len() / 7).clamp(1, BLOCK);
    for (i, f) in frames.iter().enumerate() {
        let split = if (i / block) % 7 == 2 { Split::Val } else { Split::Train };
        out.get_mut(&split).expect("a split").push(f.number);
    }
    out
}

/// The mean-teacher consistency weight an adaptation trains with, unless overridden. The
/// student starts as the teacher (the source's models), so it needs no ramp-up.
const CONSISTENCY: f64 = 1.0;

/// The source's config on the pseudo-labels, starting from the source's models, in the
/// new run folder, with the mean teacher; the user's overrides after that, so that they
/// can change it, and before the last four, so that those stay.
fn adapted_config(
    source: &RunDir,
    source_abs: &Path,
    labels: &Path,
    out: &Path,
    overrides: &[String],
) -> Result<Config> {
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = out.file_name().expect("checked by labels_dir").to_string_lossy();
    let mut all = vec![format!("train.consistency_weight={CONSISTENCY}")];
    all.extend(overrides.iter().cloned());
    all.extend([
        format!("data_path={}", labels.display()),
        format!("train.init_from={}", source_abs.display()),
        format!("train.out_dir={}", parent.display()),
        format!("experiment={name}"),
    ]);
    Config::load(Some(&source.config_path()), &all)
}
