//! `radarmoseve infer`: ego speed and a moving probability for every point of every frame
//! of a recorded sequence, through the whole-frame `Predictor`.

use crate::data::source::{self, SourceFormat};
use crate::data::{vod, Frame};
use crate::predict::{Deployable, Predictor};
use crate::run::RunDir;
use anyhow::Result;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

/// What `infer` did, for the caller and the tests.
#[derive(Debug, Clone)]
pub struct InferSummary {
    pub frames: usize,
    pub predicted: usize,
    pub without_history: usize,
    pub frames_per_s: f64,
}

/// Runs over `src` and writes `frames/%06d.txt` and `summary.csv` into the new folder `out`.
pub fn infer(run_dir: &Path, src: &Path, format: SourceFormat, out: &Path, votes: usize) -> Result<InferSummary> {
    crate::fsutil::ensure_outside(out, src, "infer")?;
    // Said before the models and frames load; write_dir_atomic checks again at the end.
    crate::fsutil::ensure_new(out)?;
    let (run, cfg) = RunDir::open(run_dir, &[])?;
    let device = crate::device::init_runtime(&cfg.runtime())?;
    let net = Deployable::from_run(&cfg, &run, cfg.model.neighbours, device)?;
    let frames = source::read(format, src, &vod::VodOptions::default())?.frames;
    let by_number: BTreeMap<u32, &Frame> = frames.iter().map(|f| (f.number, f)).collect();
    let a = cfg.data.frame_interval;
    let p = Predictor::new(&net, &cfg, device, votes);
    let (mut predicted, mut without_history) = (0, 0);
    let mut secs = 0.0;
    crate::fsutil::write_dir_atomic(out, false, |tmp| {
        std::fs::create_dir_all(tmp.join("frames"))?;
        let mut csv = String::from("frame,points,status,predicted_speed,moving_points,true_speed\n");
        let mut speeds = BTreeMap::new();
        let t0 = Instant::now();
        for f in &frames {
            let truth = f.ego_speed.map_or(String::new(), |s| format!("{s:.4}"));
            let history =
                f.number.checked_sub(a).and_then(|p1| Some((by_number.get(&p1)?, by_number.get(&p1.checked_sub(a)?)?)));
            // Every frame involved must have points to resample.
            let usable =
                |(p, o): &(&&Frame, &&Frame)| !f.points.is_empty() && !p.points.is_empty() && !o.points.is_empty();
            let Some((prev, older)) = history.filter(usable) else {
                without_history += 1;
                let _ = writeln!(
                    csv,
                    "{},{},no history (needs frames t-{a} and t-{} with points),,,{truth}",
                    f.number,
                    f.points.len(),
                    2 * a
                );
                continue;
            };
            let (speed, prob) = p.frame((f, prev, older), cfg.seed as u64, &mut speeds);
            let mut text = format!(
                "# frame {:06}: predicted ego speed {speed:.4} m/s; columns x y z v p_moving label\n",
                f.number
            );
            let mut moving = 0;
            for (pt, pr) in f.points.iter().zip(&prob) {
                let label = (*pr > 0.5) as u8;
                moving += label as usize;
                let _ = writeln!(text, "{:.4} {:.4} {:.4} {:.4} {pr:.4} {label}", pt[0], pt[1], pt[2], pt[3]);
            }
            std::fs::write(tmp.join("frames").join(format!("{:06}.txt", f.number)), text)?;
            let _ = writeln!(csv, "{},{},ok,{speed:.4},{moving},{truth}", f.number, f.points.len());
            predicted += 1;
        }
        secs = t0.elapsed().as_secs_f64();
        std::fs::write(tmp.join("summary.csv"), csv)?;
        Ok(())
    })?;
    Ok(InferSummary {
        frames: frames.len(),
        predicted,
        without_history,
        frames_per_s: predicted as f64 / secs.max(1e-9),
    })
}
