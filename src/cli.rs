//! The `radarmoseve` command line: one binary, one subcommand per job. Each job's
//! flags and their help live beside its code in `commands::<job>` (`Args`); the stage
//! commands, whose flags are a config and `--resume`/`--force`, are here.

use crate::commands::{adapt, bench, compare, data, evaluate, export, infer, render, report, study, view};
use crate::config::{Config, ConfigArgs};
use crate::run::Session;
use crate::task::Task;
use crate::train::{predict_velocities, train_stage, StageOptions, StopSignal, Stopped};
use anyhow::{bail, Result};
use clap::{Parser, Subcommand};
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

#[derive(Subcommand)]
enum Command {
    /// Train the ego-velocity network.
    TrainEve {
        #[command(flatten)]
        cfg: ConfigArgs,
        #[command(flatten)]
        flags: StageOptions,
    },
    /// Predict every frame's speed with the best EVE model into the run's velocity_pred/;
    /// with --run and a `data_path=` override, the speeds of other data (the
    /// cross-sequence case) into velocity_pred-<data folder>/ beside the run's own (the
    /// folder name and a fingerprint where other data of that name holds it).
    Compensate {
        /// An existing run, whose config (with the overrides) is used instead of --config.
        #[arg(long, conflicts_with = "config")]
        run: Option<PathBuf>,
        #[command(flatten)]
        cfg: ConfigArgs,
        #[command(flatten)]
        flags: StageOptions,
    },
    /// Train the moving-object network on frames compensated with the EVE predictions.
    TrainMos {
        #[command(flatten)]
        cfg: ConfigArgs,
        #[command(flatten)]
        flags: StageOptions,
    },
    /// train-eve, compensate, train-mos and evaluate, in order.
    Pipeline {
        #[command(flatten)]
        cfg: ConfigArgs,
        #[command(flatten)]
        flags: StageOptions,
    },
    /// Run a study file: variants × seeds of the pipeline, then mean ± std tables.
    Study(study::Args),
    /// Fine-tune a trained run on a recording without labels or ego speeds, into a new
    /// run: pseudo-labels from the run and from geometry, then EVE, the velocity pass and MOS.
    Adapt(adapt::Args),
    /// Export a run's best models to TorchScript: eve.pt, mos.pt, moseve.pt and stream.pt.
    Export(export::Args),
    /// Ego speed and a moving probability for every point of every frame of a sequence.
    Infer(infer::Args),
    /// The stream over a recording, each frame served live to Foxglove (WebSocket).
    View(view::Args),
    /// One self-contained HTML page of a run (config, tables, pictures) or of a study root.
    Report(report::Args),
    /// Pictures of a run: bird's-eye views, ego speed over the test split, training curves.
    Render(render::Args),
    /// Time training steps, inference, neighbour backends and the loader (default model size).
    Bench(bench::Args),
    /// The systems of several evaluated runs on one table, each as deployed (its velocity
    /// pass's ego estimate and its MOS), beside the first run's geometric rows, over the
    /// test split and each category.
    Compare(compare::Args),
    /// The paper's tables for a run: learned models and classical baselines.
    Evaluate(evaluate::Args),
    /// Generate a synthetic 4D-radar sequence in the RadarMOSEVE layout.
    Synth(data::SynthArgs),
    /// Inspect a dataset.
    Data {
        #[command(subcommand)]
        command: data::DataCommand,
    },
    /// Write any supported source into the RadarMOSEVE layout (never writing into SRC).
    Convert(data::ConvertArgs),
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
    let stopping = match command {
        // Ctrl-C stops after the current batch with `last` saved.
        Command::TrainEve { .. }
        | Command::TrainMos { .. }
        | Command::Pipeline { .. }
        | Command::Study(_)
        | Command::Adapt(_) => Some("stopping after this batch (Ctrl-C again to kill)…"),
        // Ctrl-C stops after the current frame and closes the connections.
        Command::View(_) => Some("stopping the live view after this frame…"),
        _ => None,
    };
    if let Some(message) = stopping {
        let on_signal = stop.clone();
        let _ = ctrlc::set_handler(move || {
            on_signal.stop();
            eprintln!("\n{message}");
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
            train_stage(&s, Task::Eve, flags, stop).map(|_| ())
        }
        Command::Compensate { run, cfg, flags } => compensate(run.as_deref(), &cfg, flags.force),
        Command::TrainMos { cfg, flags } => {
            let s = Session::open(cfg.load()?, flags.force)?;
            train_stage(&s, Task::Mos, flags, stop).map(|_| ())
        }
        Command::Pipeline { cfg, flags } => {
            let s = Session::open(cfg.load()?, flags.force)?;
            crate::commands::pipeline::pipeline(&s, flags, stop).map(|_| ())
        }
        Command::Study(args) => args.run(stop),
        Command::Adapt(args) => args.run(stop),
        Command::Export(args) => args.run(),
        Command::Infer(args) => args.run(),
        Command::View(args) => args.run(stop),
        Command::Report(args) => args.run(),
        Command::Render(args) => args.run(),
        Command::Bench(args) => args.run(),
        Command::Evaluate(args) => args.run(),
        Command::Compare(args) => args.run(),
        Command::Info => crate::commands::info::print(),
        Command::Synth(args) => args.run(),
        Command::Data { command } => command.run(),
        Command::Convert(args) => args.run(),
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
