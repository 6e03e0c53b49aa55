//! The precision of the matrix products, per thread, as torch.autocast sets it.

use crate::config::Precision;
use std::cell::Cell;
use tch::{Kind, Tensor};

thread_local! {
    /// The precision of this thread's matrix products, as torch.autocast sets it.
    static PRODUCTS: Cell<Precision> = const { Cell::new(Precision::F32) };
}

/// Runs `f` with the matrix products of every Linear in `precision`; the previous setting
/// is restored afterwards.
pub fn with_precision<T>(precision: Precision, f: impl FnOnce() -> T) -> T {
    let before = PRODUCTS.with(|c| c.replace(precision));
    let out = f();
    PRODUCTS.with(|c| c.set(before));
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

/// Whether the matrix products run in bf16 on this thread (`with_precision`).
pub(super) fn bf16_products() -> bool {
    PRODUCTS.with(Cell::get) == Precision::Bf16
}

/// Whether the Linear layers of this thread's passes without gradients run in int8
/// (`with_precision`); everything else then computes in float32.
pub(super) fn int8_products() -> bool {
    PRODUCTS.with(Cell::get) == Precision::Int8
}

/// The dtype in which this thread's products take their inputs: what the layers feed a
/// product is made in it where it is made, rather than converted on the way in.
pub fn products_kind() -> Kind {
    if bf16_products() {
        Kind::BFloat16
    } else {
        Kind::Float
    }
}
