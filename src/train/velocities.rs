//! The velocity pass between the stages: the best EVE model predicts the speed of the
//! frames `data.velocity_frames` names (by default the reference's: those whose pair
//! (t, t − a) passes the EVE filter) into the run's `velocity_pred/` (never the dataset).
//! MOS compensates its frames with these speeds. In a distributed run each rank predicts
//! its share and rank 0 writes the folder.
//!
//! On other data than the run's (`compensate --run RUN data_path=…`, the cross-sequence
//! case) the run's models predict into `velocity_pred-<data folder>/`, beside the run's
//! own predictions, which its MOS model was trained on and which stay.

use crate::config::{EgoMotion, EveEstimate};
use crate::data::pairs::{velocity_frames, VelocityFrames};
use crate::data::{Split, Weighed};
use crate::egomotion::select::Selector;
use crate::egomotion::Velocity;
use crate::predict::{eve_predictions, selection, SpeedRow};
use crate::run::{PredictionRow, RunDir, Session};
use crate::task::Task;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// Writes the velocity folder of the session's data (one file per frame and
/// `predictions.csv`); returns the number of frames predicted. An existing folder is kept
/// unless `force`.
pub fn predict_velocities(s: &Session, force: bool) -> Result<usize> {
    let dir = if force { s.velocity_dir() } else { s.checked_velocity_dir()? };
    let best = s.run().best(Task::Eve);
    let [exists, has_best] = s.cluster().agree(&[dir.exists() as i64, best.exists() as i64])?[..] else {
        unreachable!("two values agreed")
    };
    if exists == 1 && !force {
        println!("compensate: {} exists; skipping (--force redoes it)", dir.display());
        return Ok(0);
    }
    if has_best == 0 {
        bail!("{}: no EVE model; run `radarmoseve train-eve` first", best.display());
    }
    let model = s.model(Task::Eve);
    s.load_best(Task::Eve, &model)?;
    let d = &s.cfg().data;
    let mut predicted = Vec::new();
    for split in Split::ALL {
        let frames = velocity_frames(s.data(), split, d.frame_interval, d.min_static_points, d.velocity_frames);
        let skipped = s.data().split(split).len() - frames.len();
        let (rows, weighed) = eve_predictions(s, &model, frames, s.cfg().model.mos_static_weight)?;
        predicted.push(Predicted { split, rows, weighed, skipped });
    }
    let selector = match s.cfg().model.eve_estimate {
        EveEstimate::Network => None,
        EveEstimate::Selection => Some(select(s, &mut predicted)?),
    };
    if !s.cluster().is_writer() {
        return Ok(predicted.iter().map(|p| p.rows.len()).sum());
    }
    if s.other_data().is_none() {
        // A MOS model trained on other predictions no longer fits.
        super::clear(&s.run().stage_dir(Task::Mos))?;
    }
    write_predictions(s, &dir, &predicted, selector.as_ref())
}

/// Puts the selection's estimates in place of the network's in every split: on the run's
/// own data a selection fitted on the network's train and validation rows, on other data
/// the run's own (a trained part of the model, as the export takes it). Every rank fits
/// the same (the rows are the same on all), so that all compensate alike.
fn select(s: &Session, predicted: &mut [Predicted]) -> Result<Selector> {
    let rows = |split: Split| predicted.iter().find(|p| p.split == split).map_or(&[][..], |p| &p.rows[..]);
    let (selector, note) = match s.other_data() {
        None => selection::fit(s, rows(Split::Train), rows(Split::Val))?,
        Some(_) => {
            let own = s.run().velocity_pred();
            let selector = s.run().selector()?.with_context(|| {
                format!("{}: no selection; run `radarmoseve compensate` on the run's own data first", own.display())
            })?;
            (selector, format!("the run's own, from {}", own.display()))
        }
    };
    if s.cluster().is_writer() {
        println!("compensate: selection: {note}");
    }
    for p in predicted.iter_mut() {
        p.rows = selection::apply(&selector, s, &p.rows);
    }
    Ok(selector)
}

/// One split's predictions: a row per frame and, where MOS takes them, the points the
/// Doppler-fit head weighed in each (the selection weighs none, and keeps them).
struct Predicted {
    split: Split,
    rows: Vec<SpeedRow>,
    weighed: Option<Vec<Weighed>>,
    /// The split's frames without a prediction.
    skipped: usize,
}

/// The folder of predictions, replacing an older one whole.
fn write_predictions(s: &Session, dir: &Path, predicted: &[Predicted], selector: Option<&Selector>) -> Result<usize> {
    let replaced = dir.exists();
    let mut n = 0;
    crate::fsutil::write_dir_atomic(dir, true, |tmp| {
        let mut table = Vec::new();
        for Predicted { split, rows, weighed, skipped } in predicted {
            for (i, r) in rows.iter().enumerate() {
                let (frame, previous) = r.frames;
                let lateral = match s.cfg().model.ego_motion {
                    EgoMotion::Forward => 0.0,
                    EgoMotion::Planar => r.lateral,
                };
                // The σs where the estimator gives them, for MOS's evidence inputs.
                let sigma = (!r.sigma.is_nan() && !r.lateral_sigma.is_nan()).then_some([r.lateral_sigma, r.sigma]);
                RunDir::write_speed(tmp, frame, Velocity { forward: r.speed, lateral, sigma })?;
                if let Some(weighed) = weighed {
                    RunDir::write_static_weights(tmp, frame, &weighed[i])?;
                }
                let (speed, truth, sigma, lateral) = (r.speed, r.truth, r.sigma, r.lateral);
                table.push(PredictionRow { frame, split: *split, previous, speed, truth, sigma, lateral });
            }
            let why = match s.cfg().data.velocity_frames {
                VelocityFrames::Reference => "whose pair (t, t-a) fails the EVE filter",
                VelocityFrames::All => "without frame t-a in the split",
            };
            println!("compensate: {split}: {} frames predicted, {skipped} {why}", rows.len());
            n += rows.len();
        }
        RunDir::write_prediction_table(tmp, &table)?;
        match (selector, s.other_data()) {
            (Some(selector), None) => RunDir::write_selector(tmp, selector)?,
            // The run's own selection, kept in the run's own folder.
            (_, Some(_)) => s.write_velocity_source(tmp)?,
            (None, None) => {}
        }
        RunDir::seal_velocities(tmp)
    })?;
    if replaced {
        println!("replaced {} (outdated by the new EVE predictions)", dir.display());
    }
    println!("compensate: wrote {n} predictions to {}", dir.display());
    Ok(n)
}
