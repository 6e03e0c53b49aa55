//! `radarmoseve view`: the stream over a recording, one frame at a time as `infer` runs it,
//! each frame served live to Foxglove over its WebSocket protocol (`live`), at the
//! recording's own rate or as fast as the stream runs.

use super::infer::{LimitArgs, Outcome, Prepared, RunAndData};
use crate::live::{parse_address, LiveFrame, Predicted, Server, Status, DEFAULT_ADDRESS};
use crate::predict::Flag;
use crate::train::StopSignal;
use anyhow::Result;
use std::collections::VecDeque;
use std::io::Write as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// `radarmoseve view`: a recording, a folder of frames or a bag through the stream, every
/// frame's points, moving objects, ego velocity and status served live to Foxglove.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    from: RunAndData,
    /// Where Foxglove connects: HOST:PORT (port 0: any free port, printed at the start).
    #[arg(long, default_value = DEFAULT_ADDRESS)]
    listen: String,
    /// Playback speed: 1 plays at the recording's own rate, 2 twice as fast, 0 as fast as
    /// the stream runs.
    #[arg(long, default_value_t = 1.0, value_parser = playback_rate)]
    rate: f64,
    /// Start over at the end, until Ctrl-C.
    #[arg(long = "loop")]
    repeat: bool,
    /// Wait for this many viewers (clients subscribed to the status channel) before the
    /// first frame, so that they see the recording from its start.
    #[arg(long, default_value_t = 0)]
    wait_clients: usize,
    /// Moving points within this distance (m) of each other are one object, drawn as one
    /// box.
    #[arg(long, default_value_t = 1.0)]
    object_radius: f64,
    /// Also write every message served into this new MCAP file (Foxglove's schemas, each
    /// message at its frame's stamp), to open in Foxglove afterwards; a Ctrl-C keeps the
    /// frames written.
    #[arg(long, conflicts_with = "repeat")]
    record: Option<PathBuf>,
    #[command(flatten)]
    limits: LimitArgs,
    /// Overrides of the run's config for this data, as for `infer`.
    overrides: Vec<String>,
}

/// A playback rate: 0 (as fast as it runs) or a positive, finite factor.
fn playback_rate(text: &str) -> std::result::Result<f64, String> {
    let v: f64 = text.parse().map_err(|e| format!("{text:?}: {e}"))?;
    if v >= 0.0 && v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{text}: must be 0 (as fast as the stream runs) or a positive playback speed"))
    }
}

/// How long the server stays up after the last frame of the last pass, for the clients'
/// queues to empty: closing it drops what they still hold.
const DRAIN: Duration = Duration::from_secs(1);

/// The frames the status's rate is measured over.
const RATE_WINDOW: usize = 10;

/// What a view did.
#[derive(Debug, Default)]
struct Played {
    published: u64,
    passes: u64,
    late: u64,
    recent: VecDeque<Instant>,
    /// Frames predicted, and the seconds the passes took (as `infer` counts its rate).
    predicted: usize,
    secs: f64,
}

impl Played {
    /// Frames per second over the last `RATE_WINDOW` frames published.
    fn rate_hz(&self) -> f64 {
        match (self.recent.front(), self.recent.back()) {
            (Some(a), Some(b)) if self.recent.len() > 1 => {
                (self.recent.len() - 1) as f64 / b.duration_since(*a).as_secs_f64().max(1e-9)
            }
            _ => 0.0,
        }
    }

    fn count(&mut self, at: Instant) {
        self.published += 1;
        if self.recent.len() == RATE_WINDOW {
            self.recent.pop_front();
        }
        self.recent.push_back(at);
    }
}

/// Why a pass ended early: Ctrl-C.
#[derive(Debug)]
struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("interrupted")
    }
}

impl std::error::Error for Interrupted {}

impl Args {
    pub fn run(self, stop: &StopSignal) -> Result<()> {
        if let Some(out) = &self.record {
            crate::fsutil::ensure_outside(out, &self.from.data, "view")?;
            crate::fsutil::ensure_new(out)?;
        }
        // The address is checked and bound before the models and frames load.
        let mut server = Server::start(parse_address(&self.listen)?, "radarmoseve")?;
        let url = format!("ws://{}", server.address());
        println!("view: serving {url} (in Foxglove: Open connection, Foxglove WebSocket, {url})");
        std::io::stdout().flush()?;
        match &self.record {
            None => self.play(&server, stop),
            Some(out) => crate::fsutil::replace_atomic(out, |tmp| {
                server.record(tmp)?;
                let played = self.play(&server, stop);
                server.finish_recording()?;
                played?;
                println!("view: wrote {}", out.display());
                Ok(())
            }),
        }
    }

    /// Every pass, then the summary line.
    fn play(&self, server: &Server, stop: &StopSignal) -> Result<()> {
        let p = Prepared::open(&self.from.run, &self.from.input(), &self.overrides)?;
        let period = 1.0 / p.rec.rate_hz.unwrap_or(p.cfg.data.frame_rate_hz);
        if self.wait_clients > 0 {
            println!("view: waiting for {} viewer(s)", self.wait_clients);
            while server.watchers() < self.wait_clients && !stop.is_set() {
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        let mut played = Played::default();
        loop {
            played.passes += 1;
            match self.pass(&p, server, stop, period, &mut played) {
                Err(e) if e.is::<Interrupted>() => break,
                Err(e) => return Err(e),
                Ok(()) if !self.repeat => break,
                Ok(()) => {}
            }
        }
        if !stop.is_set() {
            // Closing drops what the clients' queues still hold: the last frames.
            std::thread::sleep(DRAIN);
        }
        let per_s = |n: f64| n / played.secs.max(1e-9);
        println!(
            "view: {} frames published in {} pass(es), {} late (more than one frame's time behind the recording at --rate {}), {:.2} frames/s published; predicted: {:.2} frames/s (as infer counts its rate)",
            played.published,
            played.passes,
            played.late,
            self.rate,
            per_s(played.published as f64),
            per_s(played.predicted as f64)
        );
        Ok(())
    }

    /// One pass over the recording: each frame published once it is predicted and its
    /// time (at the playback rate) has come.
    fn pass(&self, p: &Prepared, server: &Server, stop: &StopSignal, period: f64, played: &mut Played) -> Result<()> {
        let mut job = p.job(super::infer::InferMode::Stream, self.limits.limits());
        let start = Instant::now();
        let first = p.rec.frames.first().map(|f| p.header(f).stamp_ns);
        let result = job.run(|f, outcome| {
            if stop.is_set() {
                return Err(Interrupted.into());
            }
            let header = p.header(f);
            let (predicted, state) = match outcome {
                Outcome::Predicted { estimate, flag, rows } => {
                    let tail = p.net.sigma_tail() as f32;
                    (
                        Some(Predicted::new(
                            estimate,
                            tail,
                            flag.map(Flag::name),
                            rows,
                            self.object_radius,
                            p.cfg.data.doppler,
                        )),
                        "ok".to_string(),
                    )
                }
                Outcome::NoHistory(why) => (None, why.to_string()),
            };
            if self.rate > 0.0 {
                let since_first = (header.stamp_ns - first.unwrap_or(header.stamp_ns)).max(0) as f64 * 1e-9;
                let due = start + Duration::from_secs_f64(since_first / self.rate);
                let now = Instant::now();
                if now < due {
                    std::thread::sleep(due - now);
                } else if (now - due).as_secs_f64() > period / self.rate {
                    played.late += 1;
                }
            }
            played.count(Instant::now());
            let frame =
                LiveFrame { number: f.number, stamp_ns: header.stamp_ns, frame_id: &header.frame_id, predicted };
            let status = Status {
                frame: f.number,
                time: header.stamp_ns as f64 * 1e-9,
                published: played.published,
                pass: played.passes,
                state,
                rate_hz: played.rate_hz(),
                late: played.late,
                clients: server.clients(),
            };
            server.publish(&frame, &status)
        });
        played.predicted += job.done.predicted;
        played.secs += start.elapsed().as_secs_f64();
        result.map(|_| ())
    }
}
