//! Tensor operations shared by the model and the neighbour search: the attention's fused
//! softmax and weighted sum (`ffi/ops.cpp`, with libtorch's ops wherever it does not apply),
//! and what tch does not expose of a tensor's autograd state.

use tch::Tensor;

/// `x` (fresh and contiguous) in `shape`, as a tensor of its own to autograd rather than a
/// view of `x`: an in-place op on a view makes autograd rebuild the base's gradient
/// through `CopySlices` (a clone, a zero fill and a strided copy of the largest tensors
/// per op), a tenth of a training step. As `torch.matmul` reshapes its output.
pub fn untracked_view(x: &Tensor, shape: &[i64]) -> Tensor {
    x.internal_unsafe_view(shape)
}

/// Whether the fused kernels were built.
pub const FUSED: bool = cfg!(fused_ops);

/// The attention's last step over `B×N×K×D` logits and values: the weights
/// `a = softmax_K(logits / temperature)` and the weighted sum `r = Σ_K a · values`
/// (`B×N×D`), returned as (r, a). The fused CPU kernel reads each query's K×D block once
/// forward and once backward; elsewhere (CUDA, other dtypes, `fused: false`, and while
/// tracing, so that exported graphs are plain libtorch ops) the same as libtorch's ops,
/// which scale the fresh `logits` in place.
pub fn softmax_weighted_sum(logits: Tensor, values: &Tensor, temperature: f64, fused: bool) -> (Tensor, Tensor) {
    if fused && FUSED && sys::applies(&logits, values) {
        return sys::softmax_weighted_sum(&logits, values, 1.0 / temperature);
    }
    let mut a = logits;
    let _ = a.g_div_scalar_(temperature);
    // libtorch's CPU and CUDA softmax kernels accumulate bf16 in float32 and round the
    // output once: the float32 softmax, rounded, without converting the B×N×K×D map to
    // float32 and back.
    let a = a.softmax(-2, a.kind());
    let r = (&a * values).sum_dim_intlist(2, false, a.kind());
    (r, a)
}

/// A tensor's version counter, which every in-place write advances; None without the shim.
pub fn version(t: &Tensor) -> Option<i64> {
    FUSED.then(|| sys::version(t))
}

/// Whether autograd records operations on this thread; None without the shim.
pub fn grad_enabled() -> Option<bool> {
    FUSED.then(sys::grad_enabled)
}

#[cfg(fused_ops)]
mod sys {
    use std::ffi::c_void;
    use tch::Tensor;

    extern "C" {
        fn rmo_softmax_weighted_sum_applies(l: *const c_void, v: *const c_void) -> bool;
        fn rmo_softmax_weighted_sum(
            l: *const c_void,
            v: *const c_void,
            scale: f64,
            r: *mut *mut c_void,
            a: *mut *mut c_void,
        ) -> bool;
        fn rmo_version(t: *const c_void) -> i64;
        fn rmo_grad_enabled() -> bool;
        fn rmo_last_error() -> *const std::ffi::c_char;
    }

    pub fn applies(l: &Tensor, v: &Tensor) -> bool {
        // SAFETY: tch's handles point at live at::Tensors for the duration of the call.
        unsafe { rmo_softmax_weighted_sum_applies(l.as_ptr() as *const c_void, v.as_ptr() as *const c_void) }
    }

    pub fn softmax_weighted_sum(l: &Tensor, v: &Tensor, scale: f64) -> (Tensor, Tensor) {
        let (mut r, mut a) = (std::ptr::null_mut(), std::ptr::null_mut());
        // SAFETY: as above; on success the shim hands over two new at::Tensors, which tch
        // then owns and frees.
        unsafe {
            if !rmo_softmax_weighted_sum(
                l.as_ptr() as *const c_void,
                v.as_ptr() as *const c_void,
                scale,
                &mut r,
                &mut a,
            ) {
                // Only an allocation failure gets here: the shapes and dtypes were checked.
                let why = std::ffi::CStr::from_ptr(rmo_last_error()).to_string_lossy();
                panic!("fused softmax and weighted sum failed: {why}");
            }
            (Tensor::from_ptr(r as *mut _), Tensor::from_ptr(a as *mut _))
        }
    }

    pub fn version(t: &Tensor) -> i64 {
        // SAFETY: as above.
        unsafe { rmo_version(t.as_ptr() as *const c_void) }
    }

    pub fn grad_enabled() -> bool {
        // SAFETY: reads a thread-local flag.
        unsafe { rmo_grad_enabled() }
    }
}

#[cfg(not(fused_ops))]
mod sys {
    use tch::Tensor;

    pub fn applies(_: &Tensor, _: &Tensor) -> bool {
        false
    }
    pub fn softmax_weighted_sum(_: &Tensor, _: &Tensor, _: f64) -> (Tensor, Tensor) {
        unreachable!("the fused kernels are used only where they were built")
    }
    pub fn version(_: &Tensor) -> i64 {
        unreachable!("only asked where the shim was built")
    }
    pub fn grad_enabled() -> bool {
        unreachable!("only asked where the shim was built")
    }
}
