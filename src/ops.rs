//! Tensor helpers shared by the model and the neighbour search.

use tch::Tensor;

/// `x` (fresh and contiguous) in `shape`, as a tensor of its own to autograd rather than a
/// view of `x`: an in-place op on a view makes autograd rebuild the base's gradient
/// through `CopySlices` (a clone, a zero fill and a strided copy of the largest tensors
/// per op), a tenth of a training step. As `torch.matmul` reshapes its output.
pub fn untracked_view(x: &Tensor, shape: &[i64]) -> Tensor {
    x.internal_unsafe_view(shape)
}
