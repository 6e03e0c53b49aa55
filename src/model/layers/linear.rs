//! Linear with PyTorch's parameter names and default initialisation, in the products'
//! precision.

use super::batch_norm::BatchNorm;
use super::mode::Mode;
use super::precision::{bf16_products, int8_products};
use crate::ops::{self, reshaped, untracked_view, Int8Linear};
use std::sync::{Arc, Mutex};
use tch::nn::{Init, Path};
use tch::{Kind, Tensor};

/// PyTorch's default for Linear and Conv weights and biases: U(-1/sqrt(fan_in), 1/sqrt(fan_in))
/// (kaiming_uniform with a = sqrt(5) gives the same bound for the weights).
fn pytorch_uniform(p: &Path, name: &str, dims: &[i64], fan_in: i64) -> Tensor {
    let bound = 1.0 / (fan_in as f64).sqrt();
    p.var(name, dims, Init::Uniform { lo: -bound, up: bound })
}

/// ReLU over a freshly computed activation, in place: the ops that produce it (products and
/// BatchNorm) keep their inputs for backward, not their outputs, so autograd is
/// unaffected, and the largest tensors are not allocated twice.
fn relu_in_place(mut x: Tensor) -> Tensor {
    let _ = x.relu_();
    x
}

#[derive(Debug)]
pub struct Linear {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    /// The products' parameters of the last pass that did not record gradients for them,
    /// for as long as neither has changed.
    frozen: Mutex<Option<Frozen>>,
    /// The same for int8 products.
    packed: Mutex<Option<Packed>>,
}

/// What a frozen cast or packing was made from: each parameter's storage and version.
type Source = Vec<(usize, i64)>;

/// A Linear's int8 packed weight, with what it was made from.
type Packed = (Source, Arc<Int8Linear>);

/// A Linear's parameters as a pass without gradients multiplies by them: the weight
/// transposed (`c_in × c_out`: a view in float32, a cast in bf16) and the bias, in the
/// products' dtype, with what they were made from.
#[derive(Debug)]
struct Frozen {
    source: Source,
    kind: Kind,
    weight_t: Tensor,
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
        Linear { weight, bias, frozen: Mutex::new(None), packed: Mutex::new(None) }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.apply(x, false, None)
    }

    /// ReLU(linear(x)). Without gradients, the bias and the ReLU are one pass over the
    /// product's output (`ops::bias_act`).
    pub fn forward_relu(&self, x: &Tensor) -> Tensor {
        self.apply(x, true, None)
    }

    /// ReLU(bn(linear(x))), the reference's Conv–BatchNorm–ReLU. Outside training and
    /// without gradients the BatchNorm is an affine map of fixed statistics, folded into
    /// this layer's weight and bias: one product and one pass, in the products' dtype.
    pub fn forward_bn_relu(&self, x: &Tensor, bn: &BatchNorm, mode: Mode) -> Tensor {
        self.apply(x, true, Some((bn, mode)))
    }

    /// The product over the last axis, then the bias, `bn` where given, and the ReLU
    /// where `relu`.
    fn apply(&self, x: &Tensor, relu: bool, bn: Option<(&BatchNorm, Mode)>) -> Tensor {
        let activate = |y: Tensor| if relu { relu_in_place(y) } else { y };
        let shape = x.size();
        let rows = if shape.len() == 2 { x.shallow_clone() } else { reshaped(x, &[-1, *shape.last().unwrap()]) };
        let kind = if bf16_products() { Kind::BFloat16 } else { rows.kind() };
        // In bf16 only the network's inputs and the results kept in float32 (training's
        // BatchNorm, the EVE head's pooled mean) arrive here in float32: everywhere else
        // the products' inputs are made in their dtype.
        let rows = if rows.kind() == kind { rows } else { rows.to_kind(kind) };
        // What a frozen product folds in: nothing, or `bn` outside training; None where
        // training's BatchNorm (the batch's statistics) rules a frozen product out.
        let fold = match bn {
            Some((_, mode)) if mode.train => None,
            Some((bn, _)) => Some(Some(bn)),
            None => Some(None),
        };
        if let Some(packed) = fold.and_then(|fold| self.int8(&rows, fold)) {
            return restore_shape(packed.forward(&rows, relu), shape);
        }
        let y = match fold.and_then(|fold| self.frozen(kind, fold)) {
            // The kernel `linear` runs (a product with the transposed weight), without its
            // transpose and dispatch ops on every call, and with the bias and ReLU in one
            // pass where the kernel applies (addmm would copy the bias in first).
            Some((w_t, Some(b))) if ops::bias_act_applies(&rows, &b) => ops::bias_act(rows.mm(&w_t), &b, relu),
            Some((w_t, Some(b))) => activate(b.addmm(&rows, &w_t)),
            Some((w_t, None)) => activate(rows.mm(&w_t)),
            None => {
                let (w, b) = self.cast(kind);
                let y = rows.linear(&w, b.as_ref());
                activate(match bn {
                    Some((bn, mode)) => bn.forward(&y, mode),
                    None => y,
                })
            }
        };
        restore_shape(y, shape)
    }

    /// The int8 packed weight (with `fold`'s BatchNorm folded in) where this thread's
    /// products are int8 and this pass records no gradient for the layer, on the CPU;
    /// packed once and kept until a write changes a parameter, as `frozen` keeps its cast.
    fn int8(&self, rows: &Tensor, fold: Option<&BatchNorm>) -> Option<Arc<Int8Linear>> {
        if !int8_products() || rows.device() != tch::Device::Cpu || self.records_gradients(fold) {
            return None;
        }
        let source = self.source(fold)?;
        let mut cache = self.packed.lock().expect("packed int8 Linear");
        if cache.as_ref().is_none_or(|(s, _)| *s != source) {
            let (w, b) = tch::no_grad(|| match fold {
                Some(bn) => {
                    let (w, b) = self.cast_folded(bn, Kind::Float);
                    (w, Some(b))
                }
                None => self.cast(Kind::Float),
            });
            let packed = Int8Linear::pack(&w, b.as_ref()).unwrap_or_else(|e| panic!("{e:#}"));
            *cache = Some((source, Arc::new(packed)));
        }
        cache.as_ref().map(|(_, p)| p.clone())
    }

    /// What a frozen cast or packing depends on: each parameter's (and statistic's)
    /// storage and version; None without the shim that reads versions.
    fn source(&self, fold: Option<&BatchNorm>) -> Option<Source> {
        self.params(fold).map(|t| Some((t.data_ptr() as usize, crate::ops::version(t)?))).collect()
    }

    /// The weight as a `c_out × c_in` matrix.
    fn matrix(&self) -> Tensor {
        if self.weight.dim() == 2 {
            self.weight.shallow_clone()
        } else {
            self.weight.flatten(1, -1)
        }
    }

    /// The weight matrix and bias in `kind`, through autograd where it records.
    fn cast(&self, kind: Kind) -> (Tensor, Option<Tensor>) {
        let to = |t: Tensor| if t.kind() == kind { t } else { t.to_kind(kind) };
        (to(self.matrix()), self.bias.as_ref().map(|b| to(b.shallow_clone())))
    }

    /// The weight matrix and bias of this layer followed by `bn`'s affine map
    /// (y ↦ scale·y + shift per output channel), computed in float32, then in `kind`.
    fn cast_folded(&self, bn: &BatchNorm, kind: Kind) -> (Tensor, Tensor) {
        let (scale, shift) = bn.affine();
        let weight = self.matrix().to_kind(Kind::Float) * scale.unsqueeze(1);
        let bias = match &self.bias {
            Some(b) => b.to_kind(Kind::Float) * &scale + shift,
            None => shift,
        };
        (weight.to_kind(kind), bias.to_kind(kind))
    }

    /// Whether this pass records gradients for this layer's parameters (or `fold`'s).
    fn records_gradients(&self, fold: Option<&BatchNorm>) -> bool {
        crate::ops::grad_enabled().unwrap_or(true) && self.params(fold).any(Tensor::requires_grad)
    }

    fn params<'a>(&'a self, fold: Option<&'a BatchNorm>) -> impl Iterator<Item = &'a Tensor> {
        std::iter::once(&self.weight).chain(&self.bias).chain(fold.into_iter().flat_map(BatchNorm::parameters))
    }

    /// The transposed weight and the bias in `kind`, where this pass records no gradient
    /// for them (inference, validation, frozen deployed models): kept and reused until a
    /// write changes either (their version counters, or their storage), since every frame
    /// of a stream would otherwise cast (bf16) or transpose every weight again. `None`
    /// where the pass trains them, or without the shim that reads the version counters.
    fn frozen(&self, kind: Kind, fold: Option<&BatchNorm>) -> Option<(Tensor, Option<Tensor>)> {
        if self.records_gradients(fold) {
            return None;
        }
        let source = self.source(fold)?;
        let mut cache = self.frozen.lock().expect("frozen Linear parameters");
        if cache.as_ref().is_none_or(|c| c.source != source || c.kind != kind) {
            let (weight, bias) = tch::no_grad(|| match fold {
                Some(bn) => {
                    let (w, b) = self.cast_folded(bn, kind);
                    (w, Some(b))
                }
                None => self.cast(kind),
            });
            *cache = Some(Frozen { source, kind, weight_t: weight.tr(), bias });
        }
        let c = cache.as_ref().expect("filled above");
        Some((c.weight_t.shallow_clone(), c.bias.as_ref().map(Tensor::shallow_clone)))
    }
}

/// `y` (`rows × c_out`) in the shape of the input it came from (`… × c_in`).
fn restore_shape(y: Tensor, mut shape: Vec<i64>) -> Tensor {
    if shape.len() == 2 {
        return y;
    }
    *shape.last_mut().unwrap() = y.size()[1];
    untracked_view(&y, &shape)
}
