//! Linear, BatchNorm and MLP layers with PyTorch's parameter names, PyTorch's default
//! initialisation, and a BatchNorm momentum that the trainer can change per epoch.

use crate::config::Precision;
use crate::distributed::Group;
use crate::ops::untracked_view;
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use tch::nn::{Init, Path};
use tch::{Kind, Tensor};

/// What the layers need to know about the current forward pass.
#[derive(Debug, Clone, Copy)]
pub struct Mode {
    pub train: bool,
    /// Dropout probability used when training.
    pub dropout: f64,
    /// Whether fused kernels may stand in for libtorch's ops (`ops`).
    pub fused: bool,
}

impl Mode {
    pub fn eval() -> Self {
        Mode { train: false, dropout: 0.0, fused: true }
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
    /// The bf16 weight and bias of the last pass that did not record gradients for them,
    /// for as long as neither has changed.
    bf16: Mutex<Option<Bf16Params>>,
}

/// A Linear's weight (2-D) and bias in bf16, and what they were cast from.
#[derive(Debug)]
struct Bf16Params {
    source: Vec<(usize, i64)>,
    weight: Tensor,
    bias: Option<Tensor>,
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
        Linear { weight, bias, bf16: Mutex::new(None) }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        // As rows of a 2-D matrix, libtorch fuses the bias into the product (addmm); on
        // 4-D inputs it adds it in a separate pass over the largest tensors.
        let shape = x.size();
        let rows = x.reshape([-1, *shape.last().unwrap()]);
        let y = if BF16.with(Cell::get) {
            let (w, b) = self.bf16_params();
            rows.to_kind(Kind::BFloat16).linear(&w, b.as_ref())
        } else {
            rows.linear(&self.matrix(), self.bias.as_ref())
        };
        let mut out_shape = shape;
        *out_shape.last_mut().unwrap() = y.size()[1];
        untracked_view(&y, &out_shape)
    }

    /// The weight as a `c_out × c_in` matrix.
    fn matrix(&self) -> Tensor {
        if self.weight.dim() == 2 {
            self.weight.shallow_clone()
        } else {
            self.weight.flatten(1, -1)
        }
    }

    /// The weight matrix and bias in bf16. Where this pass records no gradient for them
    /// (inference, validation, frozen deployed models), the cast is kept and reused until a
    /// write changes either (their version counters, or their storage): every frame of a
    /// stream would otherwise cast every weight again. Training casts each pass, through
    /// autograd.
    fn bf16_params(&self) -> (Tensor, Option<Tensor>) {
        let cast = || (self.matrix().to_kind(Kind::BFloat16), self.bias.as_ref().map(|b| b.to_kind(Kind::BFloat16)));
        let params = || std::iter::once(&self.weight).chain(&self.bias);
        if crate::ops::grad_enabled().unwrap_or(true) && params().any(Tensor::requires_grad) {
            return cast();
        }
        // What the cast depends on: each parameter's storage and version.
        let source: Option<Vec<(usize, i64)>> =
            params().map(|t| Some((t.data_ptr() as usize, crate::ops::version(t)?))).collect();
        let Some(source) = source else { return cast() };
        let mut cache = self.bf16.lock().expect("bf16 weight cache");
        if cache.as_ref().is_none_or(|c| c.source != source) {
            let (weight, bias) = tch::no_grad(cast);
            *cache = Some(Bf16Params { source, weight, bias });
        }
        let c = cache.as_ref().expect("filled above");
        (c.weight.shallow_clone(), c.bias.as_ref().map(Tensor::shallow_clone))
    }
}

/// What every BatchNorm of a model shares: the momentum, which the trainer decays per
/// epoch, and in synchronised distributed training the group whose ranks pool their
/// batch statistics.
#[derive(Clone)]
pub struct BnSettings(Arc<BnShared>);

struct BnShared {
    momentum: AtomicU64,
    sync: RwLock<Option<Arc<Group>>>,
    /// Why a synchronised pass fell back to this rank's statistics.
    failure: Mutex<Option<String>>,
}

impl std::fmt::Debug for BnSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "BnSettings(momentum {}, synchronised {})", self.get(), self.sync().is_some())
    }
}

impl BnSettings {
    pub fn new(m: f64) -> Self {
        BnSettings(Arc::new(BnShared {
            momentum: AtomicU64::new(m.to_bits()),
            sync: RwLock::new(None),
            failure: Mutex::new(None),
        }))
    }
    pub fn get(&self) -> f64 {
        f64::from_bits(self.0.momentum.load(Ordering::Relaxed))
    }
    pub fn set(&self, m: f64) {
        self.0.momentum.store(m.to_bits(), Ordering::Relaxed)
    }
    /// Training-mode statistics over every rank of `group` (None: this process's batch).
    pub fn set_sync(&self, group: Option<Arc<Group>>) {
        *self.0.sync.write().expect("BatchNorm settings") = group;
    }
    /// The failure of a synchronised pass since the last call: the step that saw it must
    /// not go on.
    pub fn take_failure(&self) -> Option<String> {
        self.0.failure.lock().expect("BatchNorm settings").take()
    }
    fn sync(&self) -> Option<Arc<Group>> {
        self.0.sync.read().expect("BatchNorm settings").clone()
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
    settings: BnSettings,
}

const BN_EPS: f64 = 1e-5;

impl BatchNorm {
    pub fn new(p: &Path, c: i64, settings: &BnSettings) -> Self {
        let num_batches_tracked = p.add("num_batches_tracked", Tensor::zeros([], (Kind::Int64, p.device())), false);
        BatchNorm {
            weight: p.var("weight", &[c], Init::Const(1.0)),
            bias: p.var("bias", &[c], Init::Const(0.0)),
            running_mean: p.zeros_no_train("running_mean", &[c]),
            running_var: p.ones_no_train("running_var", &[c]),
            num_batches_tracked,
            settings: settings.clone(),
        }
    }

    pub fn forward(&self, x: &Tensor, mode: Mode) -> Tensor {
        let shape = x.size();
        let c = *shape.last().unwrap();
        let flat = full_precision(x).reshape([-1, c]);
        let pooled = self.settings.sync().filter(|_| mode.train).and_then(|g| self.synchronised(&flat, &g));
        let y = match pooled {
            Some(y) => y,
            None => flat.batch_norm(
                Some(&self.weight),
                Some(&self.bias),
                Some(&self.running_mean),
                Some(&self.running_var),
                mode.train,
                self.settings.get(),
                BN_EPS,
                true,
            ),
        };
        if mode.train {
            tch::no_grad(|| {
                let mut n = self.num_batches_tracked.shallow_clone();
                let _ = n.g_add_scalar_(1);
            });
        }
        untracked_view(&y, &shape)
    }

    /// Training-mode BatchNorm with the mean and variance of the rows of every rank. Each
    /// rank's (count, mean, biased variance) are gathered with autograd, so the backward
    /// pass carries every rank's share of the gradient as SyncBatchNorm's does. The pooled
    /// variance adds the spread of the ranks' means to their variances, which stays exact
    /// where sum-of-squares formulas cancel. None when the gather fails, with the failure
    /// kept for `BnSettings::take_failure`: the forward pass cannot return it.
    fn synchronised(&self, flat: &Tensor, group: &Group) -> Option<Tensor> {
        let rows = flat.size()[0] as f64;
        let mean = flat.mean_dim([0i64].as_slice(), false, Kind::Float);
        let var = flat.var_correction([0i64].as_slice(), 0, false);
        let count = Tensor::full([1], rows, (Kind::Float, flat.device()));
        let stats = Tensor::cat(&[count, mean, var], 0);
        let all = match group.all_gather(&stats) {
            Ok(all) => all,
            Err(e) => {
                *self.settings.0.failure.lock().expect("BatchNorm settings") = Some(format!("{e:#}"));
                return None;
            }
        };
        let c = flat.size()[1];
        let counts = all.narrow(1, 0, 1);
        let total = counts.sum(Kind::Float);
        let means = all.narrow(1, 1, c);
        let vars = all.narrow(1, 1 + c, c);
        let g_mean = (&means * &counts).sum_dim_intlist([0i64].as_slice(), false, Kind::Float) / &total;
        let spread = (&means - &g_mean).square();
        let g_var = ((vars + spread) * &counts).sum_dim_intlist([0i64].as_slice(), false, Kind::Float) / &total;
        tch::no_grad(|| {
            let n = total.double_value(&[]);
            let m = self.settings.get();
            let unbiased = &g_var * (n / (n - 1.0).max(1.0));
            let _ = self.running_mean.shallow_clone().lerp_(&g_mean.detach(), m);
            let _ = self.running_var.shallow_clone().lerp_(&unbiased.detach(), m);
        });
        Some((flat - g_mean) / (g_var + BN_EPS).sqrt() * &self.weight + &self.bias)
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
