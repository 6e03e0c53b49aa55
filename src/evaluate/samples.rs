//! The evaluated frame pairs as plain points, for the classical methods: the same samples
//! the learned models are evaluated on.

use crate::points::tensor_to_points;
use crate::run::Session;
use crate::task::Task;

/// One evaluation sample as plain points: the current and previous frame (v in the XY
/// plane, uncompensated), the true speed and the current frame's labels.
pub struct RawSample {
    pub frame: u32,
    /// Every point of the current frame, v in the XY plane.
    pub full: Vec<[f32; 4]>,
    pub cur: Vec<[f32; 4]>,
    pub prev: Vec<[f32; 4]>,
    pub speed: f32,
    pub seg: Vec<i64>,
    /// The point of the frame (its index in `full`) that each point of `cur` is, found by
    /// its position; none where one is not found.
    pub index: Option<Vec<usize>>,
    /// The seed of the frame's random hypotheses: the same frame gets the same ones in
    /// every row.
    pub seed: u64,
}

/// The samples of `pairs`, drawn as the learned models' evaluation draws them (each
/// pair's draw depends on its position in `pairs`).
pub fn raw_samples(s: &Session, pairs: Vec<(u32, u32)>) -> Vec<RawSample> {
    let mut out = Vec::new();
    for b in s.eval_batches(Task::Eve, pairs, None) {
        let speeds = Vec::<f32>::try_from(b.speed.flatten(0, -1)).unwrap();
        for (i, &(frame, _)) in b.frames.iter().enumerate() {
            let row = i as i64;
            let full = s.cfg().data.doppler.xy_plane_points(&s.data().frames[&frame].points);
            let cur = tensor_to_points(&b.x1.get(row));
            out.push(RawSample {
                frame,
                index: index_in(&cur, &full),
                full,
                cur,
                prev: tensor_to_points(&b.x2.get(row)),
                speed: speeds[i],
                seg: Vec::<i64>::try_from(b.seg1.get(row)).unwrap(),
                seed: frame as u64 ^ s.cfg().seed as u64,
            });
        }
    }
    out
}

/// Where each of `points` is in `frame`, by its x, y and z (a sample's points are copies
/// of its frame's); none where one is not there.
fn index_in(points: &[[f32; 4]], frame: &[[f32; 4]]) -> Option<Vec<usize>> {
    let key = |p: &[f32; 4]| [p[0].to_bits(), p[1].to_bits(), p[2].to_bits()];
    let mut at = std::collections::HashMap::with_capacity(frame.len());
    for (i, p) in frame.iter().enumerate() {
        at.entry(key(p)).or_insert(i);
    }
    points.iter().map(|p| at.get(&key(p)).copied()).collect()
}
