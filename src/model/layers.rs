//! Linear, BatchNorm and MLP layers with PyTorch's parameter names, PyTorch's default
//! initialisation, and a BatchNorm momentum that the trainer can change per epoch.

use crate::config::Precision;
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use tch::nn::{Init, Path};
use tch::{Kind, Tensor};

/// What the layers need to know about the current forward pass.
#[derive(Debug, Clone, Copy)]
pub struct Mode {
    pub train: bool,
    /// Dropout probability used when training.
    pub dropout: f64,
}

impl Mode {
    pub fn eval() -> Self {
        Mode { train: false, dropout: 0.0 }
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
fn cpu_dropout(x: &Tensor, p: f64) -> Tensor {
    let seed = Tensor::randint(i64::MAX, [1], (Kind::Int64, tch::Device::Cpu)).int64_value(&[0]) as u64;
    let n = x.numel();
    // Keep where a 16-bit draw falls below (1 − p)·2^16.
    let threshold = ((1.0 - p) * 65536.0).round() as u32;
    let mut mask = vec![false; n];
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get());
    let chunk = n.div_ceil(threads).next_multiple_of(4).max(4);
    std::thread::scope(|scope| {
        for (i, part) in mask.chunks_mut(chunk).enumerate() {
            scope.spawn(move || {
                let mut rng = crate::rng::Rng::derive(seed, &[i as u64]);
                for quad in part.chunks_mut(4) {
                    let r = rng.next_u64();
                    for (j, m) in quad.iter_mut().enumerate() {
                        *m = ((r >> (16 * j)) & 0xFFFF) < threshold as u64;
                    }
                }
            });
        }
    });
    let keep = Tensor::from_slice(&mask).view(x.size().as_slice());
    x * keep * (1.0 / (1.0 - p))
}

thread_local! {
    /// Whether matrix products run in bf16 on this thread, as torch.autocast does.
    static BF16: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with the matrix products of every Linear in `precision`; the previous setting
/// is restored afterwards.
pub fn with_precision<T>(precision: Precision, f: impl FnOnce() -> T) -> T {
    let before = BF16.with(|c| c.replace(precision == Precision::Bf16));
    let out = f();
    BF16.with(|c| c.set(before));
    out
}

/// The dtype that normalisation and softmax compute in: float32 whatever the products use.
pub fn full_precision(x: &Tensor) -> Tensor {
    if x.kind() == Kind::BFloat16 {
        x.to_kind(Kind::Float)
    } else {
        x.shallow_clone()
    }
}

/// PyTorch's default for Linear and Conv weights and biases: U(-1/sqrt(fan_in), 1/sqrt(fan_in))
/// (kaiming_uniform with a = sqrt(5) gives the same bound for the weights).
fn pytorch_uniform(p: &Path, name: &str, dims: &[i64], fan_in: i64) -> Tensor {
    let bound = 1.0 / (fan_in as f64).sqrt();
    p.var(name, dims, Init::Uniform { lo: -bound, up: bound })
}

#[derive(Debug)]
pub struct Linear {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
}

impl Linear {
    pub fn new(p: &Path, c_in: i64, c_out: i64, bias: bool) -> Self {
        Self::with_weight_shape(p, c_in, &[c_out, c_in], bias)
    }

    /// A 1×1 Conv2d, stored as `[c_out, c_in, 1, 1]` and applied over the last axis.
    pub fn conv1x1(p: &Path, c_in: i64, c_out: i64) -> Self {
        Self::with_weight_shape(p, c_in, &[c_out, c_in, 1, 1], true)
    }

    fn with_weight_shape(p: &Path, c_in: i64, shape: &[i64], bias: bool) -> Self {
        let weight = pytorch_uniform(p, "weight", shape, c_in);
        let bias = bias.then(|| pytorch_uniform(p, "bias", &shape[..1], c_in));
        Linear { weight, bias }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let w = &self.weight;
        let w = if w.dim() == 2 { w.shallow_clone() } else { w.flatten(1, -1) };
        // As rows of a 2-D matrix, libtorch fuses the bias into the product (addmm); on
        // 4-D inputs it adds it in a separate pass over the largest tensors.
        let shape = x.size();
        let rows = x.reshape([-1, *shape.last().unwrap()]);
        let y = if BF16.with(Cell::get) {
            let bf = |t: &Tensor| t.to_kind(Kind::BFloat16);
            rows.to_kind(Kind::BFloat16).linear(&bf(&w), self.bias.as_ref().map(bf))
        } else {
            rows.linear(&w, self.bias.as_ref())
        };
        let mut out_shape = shape;
        *out_shape.last_mut().unwrap() = y.size()[1];
        y.view(out_shape.as_slice())
    }
}

/// A momentum shared by every BatchNorm of a model, so the trainer can decay it per epoch.
#[derive(Debug, Clone)]
pub struct BnMomentum(Arc<AtomicU64>);

impl BnMomentum {
    pub fn new(m: f64) -> Self {
        BnMomentum(Arc::new(AtomicU64::new(m.to_bits())))
    }
    pub fn get(&self) -> f64 {
        f64::from_bits(self.0.load(Ordering::Relaxed))
    }
    pub fn set(&self, m: f64) {
        self.0.store(m.to_bits(), Ordering::Relaxed)
    }
}

/// BatchNorm over the last axis (the channel axis), with statistics over all others:
/// BatchNorm1d/2d of the reference after its axis swaps.
#[derive(Debug)]
pub struct BatchNorm {
    weight: Tensor,
    bias: Tensor,
    running_mean: Tensor,
    running_var: Tensor,
    num_batches_tracked: Tensor,
    momentum: BnMomentum,
}

impl BatchNorm {
    pub fn new(p: &Path, c: i64, momentum: &BnMomentum) -> Self {
        let num_batches_tracked = p.add("num_batches_tracked", Tensor::zeros([], (Kind::Int64, p.device())), false);
        BatchNorm {
            weight: p.var("weight", &[c], Init::Const(1.0)),
            bias: p.var("bias", &[c], Init::Const(0.0)),
            running_mean: p.zeros_no_train("running_mean", &[c]),
            running_var: p.ones_no_train("running_var", &[c]),
            num_batches_tracked,
            momentum: momentum.clone(),
        }
    }

    pub fn forward(&self, x: &Tensor, mode: Mode) -> Tensor {
        let shape = x.size();
        let c = *shape.last().unwrap();
        let flat = full_precision(x).reshape([-1, c]);
        let y = flat.batch_norm(
            Some(&self.weight),
            Some(&self.bias),
            Some(&self.running_mean),
            Some(&self.running_var),
            mode.train,
            self.momentum.get(),
            1e-5,
            true,
        );
        if mode.train {
            tch::no_grad(|| {
                let mut n = self.num_batches_tracked.shallow_clone();
                let _ = n.g_add_scalar_(1);
            });
        }
        y.view(shape.as_slice())
    }
}

/// ReLU over a freshly computed activation, in place: the ops that produce it (products,
/// BatchNorm, dropout) keep their inputs for backward, not their outputs, so autograd is
/// unaffected, and the largest tensors are not allocated twice.
pub fn relu_in_place(mut x: Tensor) -> Tensor {
    let _ = x.relu_();
    x
}

/// Linear layers at Sequential indices 0, 2, 4, … with a ReLU between them (and after the
/// last one when `trailing_relu`), as the reference's `nn.Sequential` blocks are written.
#[derive(Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
    trailing_relu: bool,
}

impl Mlp {
    pub fn new(p: &Path, dims: &[i64], trailing_relu: bool) -> Self {
        let layers = dims.windows(2).enumerate().map(|(i, w)| Linear::new(&(p / (2 * i)), w[0], w[1], true)).collect();
        Mlp { layers, trailing_relu }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let last = self.layers.len() - 1;
        let mut x = x.shallow_clone();
        for (i, l) in self.layers.iter().enumerate() {
            x = l.forward(&x);
            if i < last || self.trailing_relu {
                x = relu_in_place(x);
            }
        }
        x
    }
}
