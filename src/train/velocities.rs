//! The velocity pass between the stages: the best EVE model predicts the speed of the
//! frames `data.velocity_frames` names (by default the reference's: those whose pair
//! (t, t − a) passes the EVE filter) into the run's `velocity_pred/` (never the dataset).
//! MOS compensates its frames with these speeds.

use crate::data::pairs::{velocity_frames, VelocityFrames};
use crate::data::Split;
use crate::predict::evaluate_eve;
use crate::run::{RunDir, Session};
use crate::task::Task;
use crate::weights;
use anyhow::{bail, Result};

/// Writes `velocity_pred/` (one file per frame and `predictions.csv`); returns the number
/// of frames predicted. An existing folder is kept unless `force`.
pub fn predict_velocities(s: &Session, force: bool) -> Result<usize> {
    let dir = s.run.velocity_pred();
    if dir.exists() && !force {
        println!("compensate: {} exists; skipping (--force redoes it)", dir.display());
        return Ok(0);
    }
    let model = s.model(Task::Eve);
    let best = s.run.best(Task::Eve);
    if !best.exists() {
        bail!("{}: no EVE model; run `radarmoseve train-eve` first", best.display());
    }
    weights::load(&model.vs, &best)?;
    // A MOS model trained on other predictions no longer fits.
    super::clear(&s.run.stage_dir(Task::Mos))?;
    let replaced = dir.exists();
    let mut n = 0;
    crate::fsutil::write_dir_atomic(&dir, true, |tmp| {
        let mut csv = String::from("frame,split,previous,predicted_speed,true_speed\n");
        for split in Split::ALL {
            let d = &s.cfg.data;
            let frames = velocity_frames(&s.data, split, d.frame_interval, d.min_static_points, d.velocity_frames);
            let skipped = s.data.split(split).len() - frames.len();
            let (_, rows) = evaluate_eve(s, &model, frames);
            for ((t, prev), pred, truth) in &rows {
                RunDir::write_speed(tmp, *t, *pred)?;
                let truth = if truth.is_nan() { String::new() } else { format!("{truth:.6}") };
                csv.push_str(&format!("{t},{split},{prev},{pred:.6},{truth}\n"));
            }
            let why = match d.velocity_frames {
                VelocityFrames::Reference => "whose pair (t, t-a) fails the EVE filter",
                VelocityFrames::All => "without frame t-a in the split",
            };
            println!("compensate: {split}: {} frames predicted, {skipped} {why}", rows.len());
            n += rows.len();
        }
        std::fs::write(tmp.join("predictions.csv"), csv)?;
        Ok(())
    })?;
    if replaced {
        println!("replaced {} (outdated by the new EVE predictions)", dir.display());
    }
    println!("compensate: wrote {n} predictions to {}", dir.display());
    Ok(n)
}
