//! `radarmoseve synth`, `radarmoseve convert` and `radarmoseve data …`.

use crate::config::{Config, ConfigArgs};
use crate::data::source::{ReadOptions, SourceFormat};
use crate::data::synth::{Difficulty, Preset, Sensor, SynthParams};
use crate::data::Split;
use anyhow::Result;
use clap::Subcommand;
use std::path::{Path, PathBuf};

/// `radarmoseve synth`: a synthetic 4D-radar sequence in the RadarMOSEVE layout.
#[derive(clap::Args, Debug)]
pub struct SynthArgs {
    #[arg(long)]
    out: PathBuf,
    #[arg(long, value_enum, default_value = "road")]
    preset: Preset,
    #[arg(long, default_value_t = 600)]
    frames: u32,
    #[arg(long, default_value_t = 3108)]
    seed: u64,
    /// `hard` adds convoys, sparse stretches, occlusion, resolution cells, a sensor ahead
    /// of the rotation centre and odometry noise (every value recorded in meta.yaml).
    #[arg(long, value_enum, default_value = "standard")]
    difficulty: Difficulty,
    /// The radar: `automotive` (the paper's kind, up to 80 m) or `tj4d`, a dense long-range
    /// 4D imaging radar calibrated on TJ4DRadSet (about 2,500 points a frame, up to 400 m).
    #[arg(long, value_enum, default_value = "automotive")]
    sensor: Sensor,
    /// Any generator parameter, `key=value` (repeatable), e.g. `doppler_unambiguous=13.9`.
    #[arg(long = "set")]
    set: Vec<String>,
}

impl SynthArgs {
    pub fn run(self) -> Result<()> {
        let params = SynthParams::new(self.preset, self.difficulty, self.frames, self.seed)
            .with_sensor(self.sensor)
            .with_overrides(&self.set)?;
        synth(&self.out, &params)
    }
}

/// `radarmoseve convert`: any supported source into the RadarMOSEVE layout (never
/// writing into SRC).
#[derive(clap::Args, Debug)]
pub struct ConvertArgs {
    #[arg(long = "from", value_enum)]
    format: SourceFormat,
    src: PathBuf,
    #[arg(long)]
    to: PathBuf,
    /// The split that the converted frames are listed in.
    #[arg(long, value_enum, default_value = "test")]
    split: Split,
    #[command(flatten)]
    read: ReadOptions,
}

impl ConvertArgs {
    pub fn run(self) -> Result<()> {
        let c = crate::data::convert::convert(self.format, &self.src, &self.to, self.split, &self.read)?;
        let left_out = match c.without_speed {
            0 => String::new(),
            n => format!("; left out {n} frames with no ego speed within the tolerance"),
        };
        println!(
            "wrote {} frames from {} to {} (split {}){left_out}",
            c.frames,
            self.src.display(),
            self.to.display(),
            self.split
        );
        Ok(())
    }
}

/// `radarmoseve data …`: inspecting a dataset or a recording.
#[derive(Subcommand, Debug)]
pub enum DataCommand {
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
        read: ReadOptions,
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

impl DataCommand {
    pub fn run(self) -> Result<()> {
        match self {
            DataCommand::Calibrate { format, src, read, name, header } => {
                crate::commands::calibrate::command(format, &src, &read, name, header)
            }
            DataCommand::Inspect { bag } => inspect(&bag),
            DataCommand::Stats { dir, cfg } => stats(&dir, &cfg.load()?),
        }
    }
}

/// `radarmoseve synth`: a synthetic sequence written to `out`, with its frame categories.
pub fn synth(out: &Path, params: &SynthParams) -> Result<()> {
    use crate::data::categories::Category;
    crate::fsutil::ensure_outside_datasets(out, "synth")?;
    let data = crate::data::synth::generate(params);
    data.write(out)?;
    let points: usize = data.frames.iter().map(|f| f.points.len()).sum();
    let counts: Vec<String> = Category::ALL.iter().map(|&c| format!("{} {c}", data.count(c))).collect();
    println!("wrote {} frames ({points} points; {}) to {}", data.frames.len(), counts.join(", "), out.display());
    Ok(())
}

/// `radarmoseve data stats`: a dataset's frames, pairs and what every filter dropped.
pub fn stats(dir: &Path, cfg: &Config) -> Result<()> {
    let ds = crate::data::moseve::read(dir)?;
    print!("{}", crate::data::stats::report(&ds, cfg.data.frame_interval, cfg.data.min_static_points));
    Ok(())
}

/// `radarmoseve data inspect BAG`: one line per topic, then each PointCloud2 topic's
/// fields with their types and offsets.
pub fn inspect(bag: &Path) -> Result<()> {
    let topics = crate::data::bag::inspect(bag)?;
    println!("{}: {} topics", bag.display(), topics.len());
    for t in &topics {
        println!("  {}  {}  ({}, {} messages)", t.topic, t.schema, t.encoding, t.messages);
        for (name, ty, offset, count) in &t.fields {
            let count = if *count == 1 { String::new() } else { format!(" × {count}") };
            println!("      field {name}: {ty}{count} at byte {offset}");
        }
    }
    Ok(())
}
