//! Streaming prediction for a robot that sees one frame at a time.
//!
//! Each frame is sampled once (`num_point` points evenly spread over the frame, the
//! deterministic `sampling::strided` that `stream.pt` repeats) and goes through each network's per-frame half once: the EVE
//! encoder when it arrives, and, as soon as its speed is known, the MOS encoder on its
//! compensated points. When frame t arrives, frame t − a's results are in the ring and are
//! joined with t's: EVE decodes (t, t − a) into the speed of t; MOS decodes (t, t − a),
//! t − a compensated with its own speed computed when it arrived. The ring holds the last
//! `a` frames, so a stream costs one encoder pass per frame per network, where the
//! three-frame `Deployable::forward` encodes five frames.

use super::Deployable;
use crate::data::{sampling, Frame};
use crate::model::{EveOutput, Level};
use std::collections::VecDeque;
use tch::{Device, Kind, Tensor};

/// What the stream keeps of a frame.
struct Entry {
    number: u32,
    eve: Vec<Level>,
    /// The MOS levels of the frame compensated with its own speed: known once frame t − a
    /// was in the ring when this frame arrived.
    mos: Option<Vec<Level>>,
}

/// The prediction for one frame.
#[derive(Debug)]
pub struct StreamOutput {
    pub frame: u32,
    /// The sampled points, raw (`N×4`), in the order of `moving`.
    pub sample: Tensor,
    /// Forward ego speed: known from the a-th frame on.
    pub speed: Option<f32>,
    /// Its σ (m/s), where the EVE head gives one (the Doppler-fit head).
    pub sigma: Option<f32>,
    /// The lateral speed (m/s, to the right), where the EVE head solves for one.
    pub lateral: Option<f32>,
    /// Its σ (m/s), alike.
    pub lateral_sigma: Option<f32>,
    /// Per sampled point, the moving probability: known from the 2a-th frame on.
    pub moving: Option<Vec<f32>>,
    /// Per point of the frame pushed, in its order, the moving probability (`frame_moving`):
    /// known with `moving`.
    pub frame_moving: Option<Vec<f32>>,
    /// The MOS logits `1×N×2`, as the networks return them.
    pub logits: Option<Tensor>,
}

/// The moving probability of every point of a frame (raw `M×4`) from the logits of its
/// sample (raw `N×4`, point ⌊i·M/N⌋ in slot i; logits `1×N×2`): the moving logit (moving
/// less static) of the point's nearest sampled point, its own where it was sampled. With
/// the residual head's threshold logits of every point (`M`,
/// `Deployable::threshold_logits`), the nearest sampled point's threshold is swapped for
/// the point's own: the network's correction is shared with the neighbourhood, the
/// threshold is each point's.
fn frame_moving(frame: &Tensor, sample: &Tensor, logits: &Tensor, threshold: Option<&Tensor>) -> Vec<f32> {
    let xyz = |t: &Tensor| t.narrow(1, 0, 3).unsqueeze(0);
    let nearest = crate::neighbours::square_distance(&xyz(frame), &xyz(sample)).argmin(-1, false).squeeze_dim(0);
    let l = logits.squeeze_dim(0);
    let mut moving = (l.select(-1, 1) - l.select(-1, 0)).index_select(0, &nearest);
    if let Some(own) = threshold {
        let (m, n) = (frame.size()[0], sample.size()[0]);
        let slot = (&nearest * m).floor_divide_scalar(n);
        moving = moving - own.index_select(0, &slot) + own;
    }
    Vec::<f32>::try_from(moving.sigmoid().to_device(Device::Cpu)).expect("float32 probabilities")
}

pub struct Stream<'a> {
    net: &'a Deployable,
    n: usize,
    interval: usize,
    device: Device,
    ring: VecDeque<Entry>,
}

impl<'a> Stream<'a> {
    /// A stream over frames `interval` (a) apart: frame t is paired with the one pushed
    /// `interval` frames before it.
    pub fn new(net: &'a Deployable, num_point: usize, interval: usize, device: Device) -> Self {
        Stream { net, n: num_point, interval: interval.max(1), device, ring: VecDeque::new() }
    }

    /// The frame's one sample, raw `1×N×4`: a function of the frame alone.
    pub fn sample(&self, frame: &Frame) -> Tensor {
        Tensor::from_slice(&sampling::strided(&frame.points, self.n)).view([1, -1, 4])
    }

    /// Takes the next frame and returns what is known of it. A frame without points
    /// breaks the chain: the ring is emptied and the stream starts over after it.
    pub fn push(&mut self, frame: &Frame) -> StreamOutput {
        if frame.points.is_empty() {
            self.reset();
            let sample = Tensor::zeros([0, 4], (Kind::Float, Device::Cpu));
            return StreamOutput {
                frame: frame.number,
                sample,
                speed: None,
                sigma: None,
                lateral: None,
                lateral_sigma: None,
                moving: None,
                frame_moving: None,
                logits: None,
            };
        }
        tch::no_grad(|| {
            let raw = self.sample(frame);
            let x = self.net.to_xy_plane(&raw.to_device(self.device));
            let eve = self.net.eve.encode(&x);
            let previous = (self.ring.len() == self.interval).then(|| self.ring.front().unwrap());
            // The selection and the support see every point of the frame, not the sample.
            let whole = self.net.frame_points(&frame.points).unsqueeze(0).to_device(self.device);
            let speed = previous.map(|p| {
                let network = EveOutput::of(&self.net.eve.decode(&eve, Some(&p.eve)));
                if !self.net.selects() {
                    return network;
                }
                self.net.estimate(&whole, network)
            });
            let mos = speed.as_ref().map(|s| self.net.mos.encode(&self.net.mos_input(&x, s, &whole)));
            let logits = match (previous, &mos) {
                (Some(Entry { mos: Some(prev_mos), .. }), Some(cur_mos)) => {
                    Some(self.net.mos.decode(cur_mos, Some(prev_mos)))
                }
                _ => None,
            };
            let frame_moving = logits.as_ref().zip(speed.as_ref()).map(|(l, s)| {
                let threshold = self.net.threshold_logits(&whole, s).map(|t| t.squeeze_dim(0));
                frame_moving(&whole.squeeze_dim(0), &x.squeeze_dim(0), l, threshold.as_ref())
            });
            let row = speed.as_ref().map(|s| s.row(0));
            let out = StreamOutput {
                frame: frame.number,
                sample: raw.squeeze_dim(0),
                speed: row.map(|r| r.speed),
                sigma: row.and_then(|r| r.sigma),
                lateral: row.and_then(|r| r.lateral),
                lateral_sigma: row.and_then(|r| r.lateral_sigma),
                moving: logits.as_ref().map(|l| {
                    let p = l.softmax(-1, Kind::Float).select(-1, 1).to_device(Device::Cpu);
                    Vec::<f32>::try_from(p.flatten(0, -1)).expect("float32 probabilities")
                }),
                frame_moving,
                logits: logits.map(|l| l.to_device(Device::Cpu)),
            };
            if self.ring.len() == self.interval {
                self.ring.pop_front();
            }
            self.ring.push_back(Entry { number: frame.number, eve, mos });
            out
        })
    }

    /// Forgets every frame: the next one starts the stream over.
    pub fn reset(&mut self) {
        self.ring.clear();
    }

    /// The numbers of the frames in the ring, oldest first.
    pub fn held(&self) -> Vec<u32> {
        self.ring.iter().map(|e| e.number).collect()
    }
}
