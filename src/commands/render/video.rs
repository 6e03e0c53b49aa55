//! `render --video`: the bird's-eye view of every frame of a range as one animated GIF
//! (10 frames a second, looping), at one view size, so that a person sees the convoy
//! episodes, and where each method fails, at a glance.

use super::{predict_view, reach, BEV_SIZE};
use crate::predict::{Deployable, Predictor};
use crate::run::Session;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// GIF frame delay in hundredths of a second: 10 frames a second, a radar's rate.
const DELAY: u16 = 10;
/// NeuQuant's sampling (1 best, 30 fastest): the pictures are a few flat colours.
const QUANTISE_SPEED: i32 = 20;

/// Writes `path` (a new file) from `frames`; returns how many frames it holds.
pub fn video(s: &Session, frames: &[u32], path: &Path, force: bool) -> Result<usize> {
    if frames.is_empty() {
        bail!("no frames for the video: the test split has none with frames t-a and t-2a before them");
    }
    crate::fsutil::ensure_outside(path, &s.data().root, "render")?;
    if path.exists() && !force {
        bail!("{} exists; pass --force to replace it", path.display());
    }
    let net = Deployable::from_run(s.cfg(), s.run(), s.cfg().model.neighbours, s.device())?;
    let predictor = Predictor::new(&net, s.cfg(), s.device(), 2);
    // Every frame through the networks first: the view size must hold all of them.
    let views = frames.iter().map(|&n| predict_view(s, &predictor, n)).collect::<Result<Vec<_>>>()?;
    let view = views.iter().map(|v| reach(v.frame)).fold(10.0, f64::max);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    crate::fsutil::replace_atomic(path, |tmp| {
        let file = std::fs::File::create(tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        let (w, h) = (BEV_SIZE.0 as u16, BEV_SIZE.1 as u16);
        let mut gif = gif::Encoder::new(std::io::BufWriter::new(file), w, h, &[])?;
        gif.set_repeat(gif::Repeat::Infinite)?;
        for (i, v) in views.iter().enumerate() {
            let picture = super::bev(&v.as_bev(), view)?;
            let mut frame = gif::Frame::from_rgb_speed(w, h, picture.rgb(), QUANTISE_SPEED);
            frame.delay = DELAY;
            gif.write_frame(&frame)
                .with_context(|| format!("{}: frame {} of {}", tmp.display(), i + 1, views.len()))?;
        }
        Ok(())
    })?;
    Ok(views.len())
}
