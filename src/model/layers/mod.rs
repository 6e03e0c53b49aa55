//! Linear, BatchNorm and MLP layers with PyTorch's parameter names, PyTorch's default
//! initialisation, and a BatchNorm momentum that the trainer can change per epoch.

mod batch_norm;
mod linear;
mod mlp;
mod mode;
mod precision;

pub use batch_norm::{BatchNorm, BnSettings};
pub use linear::Linear;
pub use mlp::Mlp;
pub use mode::Mode;
pub use precision::{full_precision, products_kind, with_precision};
