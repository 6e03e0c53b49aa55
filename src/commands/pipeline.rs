//! The whole job on one run: EVE training, the velocity pass, MOS training, then the
//! paper's tables on the test split.

use crate::commands::evaluate::{evaluate, write, Results};
use crate::data::Split;
use crate::run::Session;
use crate::task::Task;
use crate::train::{predict_velocities, train_stage, StageOptions, StopSignal};
use anyhow::Result;

pub fn pipeline(s: &Session, opts: StageOptions, stop: &StopSignal) -> Result<Results> {
    let t0 = std::time::Instant::now();
    train_stage(s, Task::Eve, opts, stop)?;
    predict_velocities(s, opts.force)?;
    train_stage(s, Task::Mos, opts, stop)?;
    // Every rank evaluates its share of the learned models' predictions; rank 0 writes.
    let results = evaluate(s, Split::Test)?;
    if s.cluster.is_writer() {
        write(s, &results)?;
    }
    println!("pipeline finished in {:.1}s; run folder {}", t0.elapsed().as_secs_f64(), s.run.root.display());
    Ok(results)
}
