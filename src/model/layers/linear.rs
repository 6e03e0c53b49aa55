//! Linear with PyTorch's parameter names and default initialisation, in the products'
//! precision.

use super::precision::bf16_products;
use crate::ops::untracked_view;
use std::sync::Mutex;
use tch::nn::{Init, Path};
use tch::{Kind, Tensor};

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
        let y = if bf16_products() {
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
