//! A progress bar over an epoch's batches with speed and ETA; plain lines when stdout is
//! not a terminal (CI logs).

use std::io::{IsTerminal, Write};
use std::time::Instant;

pub struct Progress {
    label: String,
    total: usize,
    done: usize,
    samples: usize,
    start: Instant,
    tty: bool,
    next_line: usize,
}

impl Progress {
    pub fn new(label: String, total: usize) -> Self {
        Progress {
            label,
            total,
            done: 0,
            samples: 0,
            start: Instant::now(),
            tty: std::io::stdout().is_terminal(),
            next_line: 0,
        }
    }

    pub fn tick(&mut self, samples: usize, loss: f64) {
        self.done += 1;
        self.samples += samples;
        let elapsed = self.start.elapsed().as_secs_f64();
        let rate = self.samples as f64 / elapsed.max(1e-9);
        let eta = elapsed / self.done as f64 * (self.total - self.done) as f64;
        if self.tty {
            let width = 30;
            let filled = width * self.done / self.total.max(1);
            print!(
                "\r{} [{}{}] {}/{} loss {loss:.4} {rate:.1} samples/s ETA {eta:.0}s ",
                self.label,
                "#".repeat(filled),
                ".".repeat(width - filled),
                self.done,
                self.total
            );
            let _ = std::io::stdout().flush();
        } else if self.done >= self.next_line || self.done == self.total {
            // About four lines an epoch in logs.
            println!(
                "{} batch {}/{} loss {loss:.4} {rate:.1} samples/s ETA {eta:.0}s",
                self.label, self.done, self.total
            );
            self.next_line = self.done + self.total.div_ceil(4);
        }
    }

    pub fn finish(&self) {
        if self.tty {
            print!("\r{}\r", " ".repeat(100));
            let _ = std::io::stdout().flush();
        }
    }
}
