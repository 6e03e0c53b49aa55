//! The `radarmoseve` command line: one binary, one subcommand per job.

use crate::config::Config;
use crate::data::source::SourceFormat;
use crate::data::Split;
use crate::run::Session;
use crate::task::Task;
use crate::train::{predict_velocities, train_stage, StageOptions, StopSignal, Stopped};
use anyhow::{bail, Result};
use clap::{Args, Parser, Subcommand};
use std::ffi::OsString;
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(
    name = "radarmoseve",
    version,
    about = "RadarMOSEVE on libtorch: radar ego-velocity estimation and moving object segmentation"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// `--config FILE` plus Hydra-style `key.sub=value` overrides.
#[derive(Args, Debug)]
struct ConfigArgs {
    /// YAML experiment file; the built-in defaults when absent.
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Overrides such as `model.transformer_dim=128 batch_size=8`.
    overrides: Vec<String>,
}

impl ConfigArgs {
    fn load(&self) -> Result<Config> {
        Config::load(self.config.as_deref(), &self.overrides)
    }
}

#[derive(Subcommand)]
enum DataCommand {
    /// Frames, usable pairs per split and why the others were dropped, points per frame,
    /// moving share and ego-speed range.
    Stats {
        dir: PathBuf,
        #[command(flatten)]
        cfg: ConfigArgs,
    },
    /// The sensor statistics the synthetic generator is calibrated on (static Doppler
    /// residual around a RANSAC ego-velocity fit, points off the fit, points per frame,
    /// ranges), as a markdown table row, for a recording of any format.
    Calibrate {
        #[arg(long = "from", value_enum, default_value = "moseve")]
        format: SourceFormat,
        src: PathBuf,
        #[command(flatten)]
        read: crate::data::source::ReadOptions,
        /// The row's name (default: the folder name).
        #[arg(long)]
        name: Option<String>,
        /// Print the table header first.
        #[arg(long)]
        header: bool,
    },
    /// A ROS 2 bag's (MCAP) topics, message types and counts, and each PointCloud2
    /// topic's fields, for choosing `--topic`, `--doppler-field` and `--speed-topic`.
    Inspect { bag: PathBuf },
}

/// `radarmoseve infer`'s arguments.
#[derive(Args, Debug)]
struct InferArgs {
    #[arg(long)]
    run: PathBuf,
    #[arg(long)]
    data: PathBuf,
    #[arg(long, value_enum, default_value = "moseve")]
    format: SourceFormat,
    /// A new folder for frames/*.txt and summary.csv, or a new `.mcap` bag with the
    /// clouds, moving probabilities and ego velocity (the table attached).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    read: crate::data::source::ReadOptions,
    /// Every point of every frame through whole-frame chunks, several predictions per
    /// point (`--votes`), instead of the stream: slower, and labels every point from
    /// its own neighbourhood.
    #[arg(long, conflicts_with = "stream")]
    frames: bool,
    /// Predictions per point with `--frames` (each a different resampling; default 3).
    #[arg(long, requires = "frames", value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    votes: Option<usize>,
    /// One frame at a time, as a robot sees them (the default): each frame sampled once
    /// (num_point points) and encoded once per network; every point takes the
    /// prediction of its nearest sampled point.
    #[arg(long)]
    stream: bool,
    /// Flag frames whose ego speed's σ exceeds this (m/s; the Doppler-fit head gives
    /// a σ, the paper's head none).
    #[arg(long, default_value_t = 1.0, value_parser = positive_speed)]
    max_sigma: f32,
    /// Flag frames whose speed differs from the last trusted frame's by more than this
    /// per frame (m/s; beyond 2σ): 1 is 10 m/s² at 10 Hz. It is what flags a frame
    /// whose points all move with the sensor, which looks like standing still.
    #[arg(long, default_value_t = 1.0, value_parser = positive_speed)]
    max_speed_step: f32,
    /// Overrides of the run's config for this data, such as `data.frame_interval=13`
    /// (default for a bag: a frame interval of about 1 s at its rate) or `num_point=256`.
    overrides: Vec<String>,
}

/// `--resume` and `--force` of the stage commands.
#[derive(Args, Debug, Clone, Copy)]
struct StageFlags {
    /// Continue an interrupted stage from its last checkpoint.
    #[arg(long)]
    resume: bool,
    /// Redo stages whose outputs already exist.
    #[arg(long)]
    force: bool,
}

impl StageFlags {
    fn options(self) -> StageOptions {
        StageOptions { resume: self.resume, force: self.force }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Train the ego-velocity network.
    TrainEve {
        #[command(flatten)]
        cfg: ConfigArgs,
        #[command(flatten)]
        flags: StageFlags,
    },
    /// Predict every frame's speed with the best EVE model into the run's velocity_pred/;
    /// with --run and a `data_path=` override, the speeds of other data (the
    /// cross-sequence case) into velocity_pred-<data folder>/, beside the run's own.
    Compensate {
        /// An existing run, whose config (with the overrides) is used instead of --config.
        #[arg(long, conflicts_with = "config")]
        run: Option<PathBuf>,
        #[command(flatten)]
        cfg: ConfigArgs,
        #[command(flatten)]
        flags: StageFlags,
    },
    /// Train the moving-object network on frames compensated with the EVE predictions.
    TrainMos {
        #[command(flatten)]
        cfg: ConfigArgs,
        #[command(flatten)]
        flags: StageFlags,
    },
    /// train-eve, compensate, train-mos and evaluate, in order.
    Pipeline {
        #[command(flatten)]
        cfg: ConfigArgs,
        #[command(flatten)]
        flags: StageFlags,
    },
    /// Run a study file: variants × seeds of the pipeline, then mean ± std tables.
    Study {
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
    },
    /// Export a run's best models to TorchScript: eve.pt, mos.pt and moseve.pt.
    Export {
        #[arg(long)]
        run: PathBuf,
        /// Where to write them (default: <run>/export).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace existing files.
        #[arg(long)]
        force: bool,
    },
    /// Ego speed and a moving probability for every point of every frame of a sequence.
    Infer(InferArgs),
    /// One self-contained HTML page of a run (config, tables, pictures) or of a study root.
    Report {
        /// A run folder, or a study's root folder (or give it as --run).
        #[arg(required_unless_present = "run", conflicts_with = "run")]
        dir: Option<PathBuf>,
        /// The same folder, as `render` and `evaluate` take it.
        #[arg(long)]
        run: Option<PathBuf>,
        /// Where to write the page (default: <dir>/report.html).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Pictures of a run: bird's-eye views, ego speed over the test split, training curves.
    Render {
        #[arg(long)]
        run: PathBuf,
        /// Frame numbers to draw (default: three test frames).
        #[arg(long, value_delimiter = ',')]
        frames: Option<Vec<u32>>,
        /// Where to write the PNGs (default: <run>/pictures).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace existing pictures.
        #[arg(long)]
        force: bool,
        /// Also write `sequence.gif`: the bird's-eye view of every frame of `--frames`, or
        /// of every test frame with its history, at 10 frames a second.
        #[arg(long)]
        video: bool,
        /// Overrides of the run's config, such as `data_path=...`.
        overrides: Vec<String>,
    },
    /// Time training steps, inference, neighbour backends and the loader (default model size).
    Bench {
        /// Print JSON instead of the table.
        #[arg(long)]
        json: bool,
        /// Timed runs per benchmark, after one warm-up.
        #[arg(long, default_value_t = 3)]
        runs: usize,
        /// Largest N of the neighbour-search benchmarks (512, 2048, 8192, …).
        #[arg(long, default_value_t = 8192)]
        max_points: i64,
        /// Only this group (scripts/bench_pairs.py runs each in its own process).
        #[arg(long, value_enum)]
        only: Option<crate::commands::bench::Group>,
        /// Also profile one run of each benchmark with libtorch's operator profiler into
        /// this new folder, each trace summarised beside it (`<row>.md`) and in the table.
        #[arg(long)]
        profile: Option<PathBuf>,
        #[command(flatten)]
        cfg: ConfigArgs,
    },
    /// The systems of several evaluated runs on one table, each as deployed (its velocity
    /// pass's ego estimate and its MOS), beside the first run's geometric rows, over the
    /// test split and each category.
    Compare {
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
    },
    /// The paper's tables for a run: learned models and classical baselines.
    Evaluate {
        #[arg(long)]
        run: PathBuf,
        #[arg(long, value_enum, default_value = "test")]
        split: Split,
        /// Overrides of the run's config, such as `data_path=...`.
        overrides: Vec<String>,
    },
    /// Generate a synthetic 4D-radar sequence in the RadarMOSEVE layout.
    Synth {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, value_enum, default_value = "road")]
        preset: crate::data::synth::Preset,
        #[arg(long, default_value_t = 600)]
        frames: u32,
        #[arg(long, default_value_t = 3108)]
        seed: u64,
        /// `hard` adds convoys, sparse stretches, occlusion, resolution cells, a sensor ahead
        /// of the rotation centre and odometry noise (every value recorded in meta.yaml).
        #[arg(long, value_enum, default_value = "standard")]
        difficulty: crate::data::synth::Difficulty,
        /// Any generator parameter, `key=value` (repeatable), e.g. `doppler_unambiguous=13.9`.
        #[arg(long = "set")]
        set: Vec<String>,
    },
    /// Inspect a dataset.
    Data {
        #[command(subcommand)]
        command: DataCommand,
    },
    /// Write any supported source into the RadarMOSEVE layout (never writing into SRC).
    Convert {
        #[arg(long = "from", value_enum)]
        format: SourceFormat,
        src: PathBuf,
        #[arg(long)]
        to: PathBuf,
        /// The split that the converted frames are listed in.
        #[arg(long, value_enum, default_value = "test")]
        split: Split,
        #[command(flatten)]
        read: crate::data::source::ReadOptions,
    },
    /// Print versions, threads, and CUDA and native-kernel availability.
    Info,
    /// Print the resolved config (file plus overrides), optionally saving it.
    Config {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// Also write the resolved config here (never replacing a different file).
        #[arg(long)]
        save: Option<PathBuf>,
        /// Print the reference of every key instead (docs/config-reference.md).
        #[arg(long, conflicts_with = "save")]
        reference: bool,
    },
    /// Convert a reference `.pth` checkpoint into safetensors, checked against the model.
    Import {
        #[arg(long)]
        task: Task,
        #[arg(long = "from")]
        from: PathBuf,
        #[arg(long)]
        to: PathBuf,
        #[command(flatten)]
        cfg: ConfigArgs,
    },
    /// Run a network in eval mode (FPS from the first point) on `x1`, `x2` of a safetensors file.
    Forward {
        #[arg(long)]
        task: Task,
        #[arg(long)]
        weights: PathBuf,
        #[arg(long)]
        inputs: PathBuf,
        #[arg(long)]
        output: PathBuf,
        /// Replace `--output` if it exists.
        #[arg(long)]
        force: bool,
        #[command(flatten)]
        cfg: ConfigArgs,
    },
}

/// Whether a command line (its words, `radarmoseve` first) is one this binary takes: the
/// subcommand and its flags exist and their values parse, and every `key=value`
/// override names a config key (values are not checked: a shown line may hold a shell
/// variable). A line quoted in a sentence (`whole` false) may leave out required
/// arguments. Runs nothing; the docs test checks every command line the docs show.
pub fn check(args: &[String], whole: bool) -> Result<()> {
    if let Err(e) = Cli::try_parse_from(args) {
        let partial = e.kind() == clap::error::ErrorKind::MissingRequiredArgument;
        if whole || !partial {
            bail!("{}", e.render().to_string().lines().next().unwrap_or("does not parse"));
        }
    }
    let keys = Config::keys();
    // `synth --set` takes the generator's parameters, not config keys.
    let mut after_set = false;
    for word in &args[1..] {
        let config_override = !word.starts_with('-') && !after_set;
        after_set = word == "--set";
        let Some((key, _)) = word.split_once('=').filter(|_| config_override) else { continue };
        if !keys.contains(key) {
            bail!("`{word}`: {key} is not a config key (docs/config-reference.md lists them)");
        }
    }
    Ok(())
}

pub fn run(args: impl IntoIterator<Item = OsString>) -> Result<()> {
    let command = Cli::parse_from(args).command;
    let distributed = matches!(
        command,
        Command::TrainEve { .. } | Command::Compensate { .. } | Command::TrainMos { .. } | Command::Pipeline { .. }
    );
    if !distributed && crate::distributed::Launch::from_env()?.is_some() {
        bail!(
            "this is a distributed launch (RANK and WORLD_SIZE are set), but only train-eve, compensate, train-mos \
             and pipeline run on several ranks; run this command in one process"
        );
    }
    let stop = StopSignal::default();
    if let Command::TrainEve { .. } | Command::TrainMos { .. } | Command::Pipeline { .. } | Command::Study { .. } =
        command
    {
        // Ctrl-C stops after the current batch with `last` saved.
        let on_signal = stop.clone();
        let _ = ctrlc::set_handler(move || {
            on_signal.stop();
            eprintln!("\nstopping after this batch (Ctrl-C again to kill)…");
        });
    }
    let result = dispatch(command, &stop);
    if let Err(e) = &result {
        if let Some(stopped) = e.downcast_ref::<Stopped>() {
            let again: Vec<String> = std::env::args().filter(|a| a != "--resume" && a != "--force").collect();
            eprintln!("{stopped}\nresume with: {} --resume", again.join(" "));
        }
    }
    result
}

/// The velocity pass of a run being made (`--config`), or of an existing run over its own
/// data or, with a `data_path` override, over other data (`--run`).
fn compensate(run: Option<&Path>, cfg: &ConfigArgs, force: bool) -> Result<()> {
    let s = match run {
        Some(run) => Session::existing(run, &cfg.overrides)?,
        None => Session::open(cfg.load()?, force)?,
    };
    predict_velocities(&s, force).map(|_| ())
}

fn dispatch(command: Command, stop: &StopSignal) -> Result<()> {
    match command {
        Command::TrainEve { cfg, flags } => {
            let s = Session::open(cfg.load()?, flags.force)?;
            train_stage(&s, Task::Eve, flags.options(), stop).map(|_| ())
        }
        Command::Compensate { run, cfg, flags } => compensate(run.as_deref(), &cfg, flags.force),
        Command::TrainMos { cfg, flags } => {
            let s = Session::open(cfg.load()?, flags.force)?;
            train_stage(&s, Task::Mos, flags.options(), stop).map(|_| ())
        }
        Command::Pipeline { cfg, flags } => {
            let s = Session::open(cfg.load()?, flags.force)?;
            crate::commands::pipeline::pipeline(&s, flags.options(), stop).map(|_| ())
        }
        Command::Study { file, seeds, force, overrides } => {
            let root = crate::commands::study::run(&file, seeds, &overrides, force, stop)?;
            println!("study: wrote {} and results.md", root.join("results.json").display());
            Ok(())
        }
        Command::Export { run, out, force } => {
            crate::commands::export::export(&run, out.as_deref(), force)?
                .iter()
                .for_each(|p| println!("wrote {}", p.display()));
            Ok(())
        }
        Command::Infer(args) => infer(args),
        Command::Report { dir, run, out } => {
            let dir = dir.or(run).expect("clap requires one of them");
            println!("wrote {}", crate::commands::report::report(&dir, out.as_deref())?.display());
            Ok(())
        }
        Command::Render { run, frames, out, force, video, overrides } => {
            let s = Session::existing(&run, &overrides)?;
            if video {
                let path = out.clone().unwrap_or_else(|| s.run().root.join("pictures")).join("sequence.gif");
                let range = frames.clone().unwrap_or_else(|| crate::commands::render::test_frames(&s));
                let n = crate::commands::render::video::video(&s, &range, &path, force)?;
                println!("wrote {} ({n} frames)", path.display());
            }
            crate::commands::render::render_run(&s, frames, out.as_deref(), force)?
                .iter()
                .for_each(|p| println!("wrote {}", p.display()));
            Ok(())
        }
        Command::Bench { json, runs, max_points, only, profile, cfg } => {
            crate::commands::bench::command(json, runs, max_points, only, profile, cfg.load()?)
        }
        Command::Evaluate { run, split, overrides } => {
            let s = Session::existing(&run, &overrides)?;
            crate::commands::evaluate::command(&s, split).map(|_| ())
        }
        Command::Compare { runs, commit, out, force } => {
            crate::commands::compare::command(&runs, commit.as_deref(), out.as_deref(), force)
        }
        Command::Info => crate::commands::info::print(),
        Command::Synth { out, preset, frames, seed, difficulty, set } => {
            crate::commands::data::synth(&out, preset, difficulty, frames, seed, &set)
        }
        Command::Data { command } => data(command),
        Command::Convert { format, src, to, split, read } => convert(format, &src, &to, split, &read),
        Command::Config { cfg, save, reference } => config(&cfg, save.as_deref(), reference),
        Command::Import { task, from, to, cfg } => crate::commands::import::command(task, &from, &to, &cfg.load()?),
        Command::Forward { task, weights: w, inputs, output, force, cfg } => {
            let size = crate::predict::forward_file(task, &w, &inputs, &output, force, &cfg.load()?)?;
            println!("wrote {} (output {size:?})", output.display());
            Ok(())
        }
    }
}

/// `config`: the resolved config (and saved), or the reference of every key.
fn config(cfg: &ConfigArgs, save: Option<&Path>, reference: bool) -> Result<()> {
    if reference {
        print!("{}", crate::config::reference::markdown());
        return Ok(());
    }
    let cfg = cfg.load()?;
    print!("{}", cfg.to_yaml());
    if let Some(path) = save {
        cfg.save(path)?;
        eprintln!("saved {}", path.display());
    }
    Ok(())
}

fn infer(a: InferArgs) -> Result<()> {
    let input = crate::commands::infer::Input { path: &a.data, format: a.format, read: &a.read };
    let limits = crate::predict::Limits { max_sigma: a.max_sigma, max_step: a.max_speed_step };
    crate::commands::infer::command(&a.run, &input, &a.out, (a.frames, a.votes), limits, &a.overrides)
}

fn convert(
    format: SourceFormat,
    src: &Path,
    to: &Path,
    split: Split,
    read: &crate::data::source::ReadOptions,
) -> Result<()> {
    let c = crate::data::convert::convert(format, src, to, split, read)?;
    let left_out = match c.without_speed {
        0 => String::new(),
        n => format!("; left out {n} frames with no ego speed within the tolerance"),
    };
    println!("wrote {} frames from {} to {} (split {split}){left_out}", c.frames, src.display(), to.display());
    Ok(())
}

fn data(command: DataCommand) -> Result<()> {
    match command {
        DataCommand::Calibrate { format, src, read, name, header } => {
            crate::commands::calibrate::command(format, &src, &read, name, header)
        }
        DataCommand::Inspect { bag } => crate::commands::data::inspect(&bag),
        DataCommand::Stats { dir, cfg } => crate::commands::data::stats(&dir, &cfg.load()?),
    }
}

/// A positive, finite speed in m/s.
fn positive_speed(text: &str) -> std::result::Result<f32, String> {
    let v: f32 = text.parse().map_err(|e| format!("{text:?}: {e}"))?;
    if v > 0.0 && v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{text}: must be a positive speed in m/s"))
    }
}
