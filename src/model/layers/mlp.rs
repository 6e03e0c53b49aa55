//! The reference's `nn.Sequential` of Linear layers and ReLUs.

use super::linear::Linear;
use tch::nn::Path;
use tch::Tensor;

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

    /// Zeroes the last layer: the MLP then adds nothing until training moves it.
    pub fn zero_last(&self) {
        let last = self.layers.last().expect("an MLP has a layer");
        tch::no_grad(|| {
            let _ = last.weight.shallow_clone().zero_();
            if let Some(b) = &last.bias {
                let _ = b.shallow_clone().zero_();
            }
        });
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let last = self.layers.len() - 1;
        let mut x = x.shallow_clone();
        for (i, l) in self.layers.iter().enumerate() {
            x = if i < last || self.trailing_relu { l.forward_relu(&x) } else { l.forward(&x) };
        }
        x
    }
}
