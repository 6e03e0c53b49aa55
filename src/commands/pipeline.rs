//! The whole job on one run: EVE training, the velocity pass, MOS training, then the
//! paper's tables on the test split.

use crate::commands::evaluate::command as evaluate;
use crate::data::Split;
use crate::evaluate::Results;
use crate::run::Session;
use crate::task::Task;
use crate::train::{predict_velocities, train_stage, StageOptions, StopSignal};
use anyhow::Result;

/// Runs the stages in order and says what each took, so that the time outside training
/// (the velocity pass, the evaluation) is visible.
pub fn pipeline(s: &Session, opts: StageOptions, stop: &StopSignal) -> Result<Results> {
    let t0 = std::time::Instant::now();
    let mut took: Vec<(&str, f64)> = Vec::new();
    let mut timed = |name: &'static str, t: std::time::Instant| took.push((name, t.elapsed().as_secs_f64()));
    // Said where each stage starts, so that a log shows where the job is.
    let stage = |k: usize, name: &str| {
        if s.cluster().is_writer() {
            println!("pipeline: stage {k} of 4, {name} ({:.0} s so far)", t0.elapsed().as_secs_f64());
        }
        std::time::Instant::now()
    };
    let t = stage(1, "EVE training");
    train_stage(s, Task::Eve, opts, stop)?;
    timed("EVE training", t);
    let t = stage(2, "the velocity pass");
    predict_velocities(s, opts.force)?;
    timed("velocity pass", t);
    let t = stage(3, "MOS training");
    train_stage(s, Task::Mos, opts, stop)?;
    timed("MOS training", t);
    // Every rank evaluates its share of the learned models' predictions; rank 0 writes.
    let t = stage(4, "evaluation on the test split");
    let results = evaluate(s, Split::Test)?;
    timed("evaluation", t);
    let parts: Vec<String> = took.iter().map(|(name, secs)| format!("{name} {secs:.1}s")).collect();
    println!(
        "pipeline finished in {:.1}s ({}); run folder {}",
        t0.elapsed().as_secs_f64(),
        parts.join(", "),
        s.run().root.display()
    );
    Ok(results)
}
