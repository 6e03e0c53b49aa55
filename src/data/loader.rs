//! Batches for one epoch, drawn and collated on a background thread so that the trainer
//! never waits on data. Everything random derives from (seed, epoch, position), so a
//! resumed epoch sees the same batches as an uninterrupted one.
//!
//! In a distributed run every batch of the plan is a global batch of `batch_size × world`
//! pairs, and each rank draws its own slice of `batch_size`, as `DistributedSampler`
//! shards: the ranks' samples are disjoint, and a pair is drawn with the same random
//! numbers whatever the number of ranks.

use super::sampling::{collate, draw, Batch, SampleSpec};
use super::Dataset;
use crate::rng::Rng;
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;

/// Batches prepared ahead of the one being trained on.
const PREFETCH: usize = 4;

/// How one pass over a split is cut into batches.
#[derive(Debug, Clone)]
pub struct EpochPlan {
    pub pairs: Vec<(u32, u32)>,
    pub batch_size: usize,
    /// Training drops the last incomplete batch; evaluation keeps it.
    pub drop_last: bool,
    pub shuffle: bool,
    pub seed: u64,
    pub epoch: u64,
    pub shard: Shard,
}

/// Which slice of every global batch this process draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub rank: usize,
    pub world: usize,
}

impl Shard {
    pub const WHOLE: Shard = Shard { rank: 0, world: 1 };
}

/// The sample stream of evaluation: the same points every epoch, so that epochs compare.
const EVAL_EPOCH: u64 = u64::MAX;

impl EpochPlan {
    /// One pass in order, keeping the last batch, with the same samples every time.
    pub fn evaluation(pairs: Vec<(u32, u32)>, batch_size: usize, seed: u64, shard: Shard) -> Self {
        EpochPlan { pairs, batch_size, drop_last: false, shuffle: false, seed, epoch: EVAL_EPOCH, shard }
    }

    fn global_batch(&self) -> usize {
        self.batch_size * self.shard.world
    }

    fn num_global_batches(&self) -> usize {
        if self.drop_last {
            self.pairs.len() / self.global_batch()
        } else {
            self.pairs.len().div_ceil(self.global_batch())
        }
    }

    /// Where this rank's slice of global batch `k` lies in the epoch's order; empty where
    /// the last, incomplete batch ends before it.
    fn slice(&self, k: usize) -> std::ops::Range<usize> {
        let start = (k * self.global_batch() + self.shard.rank * self.batch_size).min(self.pairs.len());
        start..(start + self.batch_size).min(self.pairs.len())
    }

    /// The batches this rank draws.
    pub fn num_batches(&self) -> usize {
        (0..self.num_global_batches()).filter(|&k| !self.slice(k).is_empty()).count()
    }

    fn order(&self) -> Vec<(u32, u32)> {
        let mut pairs = self.pairs.clone();
        if self.shuffle {
            Rng::derive(self.seed, &[self.epoch, 0x5348_5546]).shuffle(&mut pairs);
        }
        pairs
    }
}

/// An iterator over an epoch's batches, fed by a background thread.
pub struct Batches {
    rx: Receiver<Batch>,
    len: usize,
}

impl Iterator for Batches {
    type Item = Batch;
    fn next(&mut self) -> Option<Batch> {
        self.rx.recv().ok()
    }
}

impl Batches {
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

pub fn batches(ds: Arc<Dataset>, spec: SampleSpec, plan: EpochPlan) -> Batches {
    let len = plan.num_batches();
    let (tx, rx) = sync_channel(PREFETCH);
    std::thread::spawn(move || {
        let order = plan.order();
        for k in 0..plan.num_global_batches() {
            let slice = plan.slice(k);
            if slice.is_empty() {
                continue;
            }
            let offset = slice.start - k * plan.global_batch();
            let samples: Vec<_> = order[slice]
                .iter()
                .enumerate()
                .map(|(i, &pair)| {
                    let mut rng = Rng::derive(plan.seed, &[plan.epoch, k as u64, (offset + i) as u64]);
                    draw(&ds, pair, &spec, &mut rng)
                })
                .collect();
            // The receiver is gone when the trainer stops early: end quietly.
            if tx.send(collate(&samples, &spec)).is_err() {
                return;
            }
        }
    });
    Batches { rx, len }
}
