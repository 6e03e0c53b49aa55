//! `radarmoseve evaluate`: the paper's tables for a run (`crate::evaluate`), printed and
//! written into the run folder.

use crate::data::Split;
use crate::evaluate::report::{board_tables, frames, markdown};
use crate::evaluate::{evaluate, Evaluation, Results};
use crate::fsutil::write_atomic;
use crate::run::Session;
use anyhow::Result;

/// Evaluates `split` and writes its tables (rank 0 writes; every rank evaluates its share
/// of the learned models' predictions).
pub fn command(s: &Session, split: Split) -> Result<Results> {
    let evaluation = evaluate(s, split)?;
    if s.cluster().is_writer() {
        write(s, &evaluation)?;
    }
    Ok(evaluation.results)
}

/// Prints the tables and writes them, and the rows per frame, where `RunDir::results_files`
/// says; TensorBoard gets
/// the test tables of the run's own data.
fn write(s: &Session, e: &Evaluation) -> Result<()> {
    let r = &e.results;
    let md = markdown(r);
    print!("{md}");
    let files = s.run().results_files(s.other_data(), r.split);
    write_atomic(&files.json, serde_json::to_string_pretty(r)?.as_bytes())?;
    write_atomic(&files.md, md.as_bytes())?;
    let categories = &s.data().categories;
    write_atomic(&files.eve_frames, frames::eve_csv(&e.eve, categories).as_bytes())?;
    write_atomic(&files.mos_frames, frames::mos_csv(&e.mos, categories).as_bytes())?;
    println!(
        "wrote {} and {} (and each method's rows per frame: {}, {})",
        files.json.display(),
        files.md.display(),
        files.eve_frames.display(),
        files.mos_frames.display()
    );
    if files.own {
        board_tables(s.run(), r)?;
    }
    Ok(())
}

/// `radarmoseve evaluate`: the paper's tables for a run, learned models and classical
/// baselines.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[arg(long)]
    run: std::path::PathBuf,
    #[arg(long, value_enum, default_value = "test")]
    split: Split,
    /// Overrides of the run's config, such as `data_path=...`.
    overrides: Vec<String>,
}

impl Args {
    pub fn run(self) -> Result<()> {
        command(&Session::existing(&self.run, &self.overrides)?, self.split).map(|_| ())
    }
}
