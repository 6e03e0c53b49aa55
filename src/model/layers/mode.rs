//! The forward pass's mode: training or not, and dropout (with the CPU mask drawn on all
//! cores).

use tch::{Kind, Tensor};

/// What the layers need to know about the current forward pass.
#[derive(Debug, Clone, Copy)]
pub struct Mode {
    pub train: bool,
    /// Dropout probability used when training.
    pub dropout: f64,
    /// Whether fused kernels may stand in for libtorch's ops (`ops`).
    pub fused: bool,
    /// Whether the attention maps are wanted (a parity trace records them); without, a
    /// pass that records no gradient skips writing them.
    pub maps: bool,
}

impl Mode {
    pub fn eval() -> Self {
        Mode { train: false, dropout: 0.0, fused: true, maps: false }
    }

    pub fn dropout(&self, x: Tensor) -> Tensor {
        if !(self.train && self.dropout > 0.0) {
            x
        } else if x.device() == tch::Device::Cpu {
            cpu_dropout(&x, self.dropout)
        } else {
            x.dropout(self.dropout, true)
        }
    }
}

/// Inverted dropout with the keep mask drawn by the project's xoshiro generator on all
/// cores: libtorch's CPU Bernoulli sampling was a sixth of the reference's training time.
/// The stream is seeded from torch's generator, so `tch::manual_seed` still replays it.
/// The mask is written straight into a tensor of `x`'s dtype holding 0 or 1/(1 − p), so
/// that dropout is one product forward and one backward, with no boolean-to-float pass.
fn cpu_dropout(x: &Tensor, p: f64) -> Tensor {
    let seed = Tensor::randint(i64::MAX, [1], (Kind::Int64, tch::Device::Cpu)).int64_value(&[0]) as u64;
    // Keep where a 16-bit draw falls below (1 − p)·2^16.
    let threshold = ((1.0 - p) * 65536.0).round() as u64;
    let scale = 1.0 / (1.0 - p);
    let scale32 = scale as f32;
    // bf16 is float32's upper half: exact where the scale's lower half is zero (1.25 for
    // p = 0.2); otherwise the bf16 mask holds ones and the scale follows as a scalar.
    let bf16_exact = scale32.to_bits() & 0xFFFF == 0;
    let mut mask = Tensor::empty(x.size().as_slice(), (x.kind(), tch::Device::Cpu));
    let n = x.numel();
    match x.kind() {
        Kind::Float => fill_mask(&mut mask, n, seed, threshold, scale32.to_bits(), 0u32),
        Kind::BFloat16 => {
            let keep = if bf16_exact { scale32 } else { 1.0 };
            fill_mask(&mut mask, n, seed, threshold, (keep.to_bits() >> 16) as u16, 0u16)
        }
        _ => return x.dropout(p, true),
    }
    if x.kind() == Kind::BFloat16 && !bf16_exact {
        x * mask * scale
    } else {
        x * mask
    }
}

/// Writes `keep` or `drop` (a dtype's bit patterns) into the `n` elements of the fresh,
/// contiguous `mask`, from a keyed stream split over libtorch's threads.
fn fill_mask<T: Copy + Send>(mask: &mut Tensor, n: usize, seed: u64, threshold: u64, keep: T, drop: T) {
    assert_eq!(std::mem::size_of::<T>(), mask.kind().elt_size_in_bytes());
    // SAFETY: `mask` is a fresh contiguous CPU tensor of `n` elements of T's size, and this
    // slice is its only reference until the function returns.
    let out = unsafe { std::slice::from_raw_parts_mut(mask.data_ptr() as *mut T, n) };
    // libtorch's intra-op thread count, so that ranks sharing a machine do not oversubscribe it.
    let threads = tch::get_num_threads().max(1) as usize;
    let chunk = n.div_ceil(threads).next_multiple_of(4).max(4);
    std::thread::scope(|scope| {
        for (i, part) in out.chunks_mut(chunk).enumerate() {
            scope.spawn(move || {
                let mut rng = crate::rng::Rng::derive(seed, &[i as u64]);
                for quad in part.chunks_mut(4) {
                    let r = rng.next_u64();
                    for (j, m) in quad.iter_mut().enumerate() {
                        *m = if ((r >> (16 * j)) & 0xFFFF) < threshold { keep } else { drop };
                    }
                }
            });
        }
    });
}
