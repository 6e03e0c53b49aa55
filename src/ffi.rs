//! Every C function of the C++ shims in `ffi/`, declared once as their headers declare
//! them, each module only where `build.rs` built its shim. The safe wrappers live with
//! their users: `ops` (fused kernels), `neighbours::native`, `device` (block cache),
//! `bench` (profiler), `commands::export` (module bytes) and `distributed::group` (c10d).
//! libc's own functions come from the `libc` crate.
//!
//! No shim lets a C++ exception unwind into Rust: every entry point runs behind
//! `ffi/guard.h`, which catches everything and leaves the reason for [`last_error`].

#![allow(dead_code)] // each module is used only in the builds that have its shim

use std::ffi::{c_char, CStr};

/// The reason a shim gave for its last failed call on this thread.
///
/// `read` is one of the shims' `*_last_error` functions below.
pub fn last_error(read: unsafe extern "C" fn() -> *const c_char) -> String {
    // SAFETY: every `*_last_error` returns a NUL-terminated thread-local string that lives
    // until the next failing call on this thread, and it is copied out at once.
    unsafe { CStr::from_ptr(read()) }.to_string_lossy().into_owned()
}

/// A c10d process group, opaque to Rust (`rmd_group` in `ffi/distributed.h`).
#[repr(C)]
pub struct RawGroup {
    _private: [u8; 0],
}

/// `ffi/neighbours.h`: 0, or -1 with the reason in `rmn_last_error`.
#[cfg(native_kernels)]
pub mod neighbours {
    use std::ffi::{c_char, c_int};

    extern "C" {
        pub fn rmn_sorted_columns(
            q: *const f32,
            nq: i64,
            p: *const f32,
            np: i64,
            limit: i64,
            step: i64,
            out: *mut i64,
        ) -> c_int;
        pub fn rmn_ball_query(q: *const f32, nq: i64, p: *const f32, np: i64, r2: f32, k: i64, out: *mut i64) -> c_int;
        pub fn rmn_fps(p: *const f32, n: i64, s: i64, start: i64, out: *mut i64) -> c_int;
        pub fn rmn_last_error() -> *const c_char;
    }
}

/// `ffi/ops.h`. Tensors are tch's handles (`Tensor::as_ptr`), outputs new handles.
#[cfg(fused_ops)]
pub mod ops {
    use std::ffi::{c_char, c_void};

    pub type Handle = *const c_void;
    pub type Out = *mut *mut c_void;

    extern "C" {
        pub fn rmo_softmax_weighted_sum_applies(l: Handle, v: Handle) -> bool;
        pub fn rmo_softmax_weighted_sum(l: Handle, v: Handle, scale: f64, map: bool, r: Out, a: Out) -> bool;
        pub fn rmo_relative_applies(q: Handle, k: Handle, v: Handle, idx: Handle, p: Handle) -> bool;
        pub fn rmo_relative_features(q: Handle, k: Handle, v: Handle, idx: Handle, p: Handle, qk: Out, vp: Out)
            -> bool;
        pub fn rmo_bias_act_applies(x: Handle, b: Handle) -> bool;
        pub fn rmo_bias_act(y: *mut c_void, b: Handle, relu: bool) -> bool;
        pub fn rmo_offsets_applies(q: Handle, p: Handle, idx: Handle) -> bool;
        pub fn rmo_offsets(q: Handle, p: Handle, idx: Handle, bf16: bool, query_first: bool, out: Out) -> bool;
        pub fn rmo_int8_prepack(w: Handle, b: Handle) -> *mut c_void;
        pub fn rmo_int8_linear_forward(l: *const c_void, x: Handle, relu: bool, out: Out) -> bool;
        pub fn rmo_int8_free(l: *mut c_void);
        pub fn rmo_parallel_for(
            n: i64,
            grain: i64,
            body: extern "C" fn(ctx: *mut c_void, begin: i64, end: i64),
            ctx: *mut c_void,
        ) -> bool;
        pub fn rmo_version(t: Handle) -> i64;
        pub fn rmo_grad_enabled() -> bool;
        pub fn rmo_kernel_path() -> *const c_char;
        pub fn rmo_set_kernel_path(name: *const c_char) -> bool;
        pub fn rmo_last_error() -> *const c_char;
    }
}

/// `ffi/allocator.h`.
#[cfg(block_cache)]
pub mod allocator {
    use std::ffi::{c_char, c_int};

    extern "C" {
        pub fn rma_install_block_cache(limit: usize) -> c_int;
        pub fn rma_block_cache_stats(hits: *mut i64, misses: *mut i64, held: *mut i64);
        pub fn rma_last_error() -> *const c_char;
    }
}

/// `ffi/profile.h`.
#[cfg(torch_profiler)]
pub mod profile {
    use std::ffi::{c_char, c_int, c_void};

    extern "C" {
        pub fn rmp_profile_begin(path: *const c_char) -> *mut c_void;
        pub fn rmp_profile_end(profile: *mut c_void) -> c_int;
        pub fn rmp_last_error() -> *const c_char;
    }
}

/// `ffi/module.h`: 0, or -1 with the reason in `rmm_last_error`.
#[cfg(module_bytes)]
pub mod module {
    use std::ffi::{c_char, c_int, c_void};

    extern "C" {
        pub fn rmm_module_bytes(module: *const c_void, bytes: *mut *mut u8, len: *mut usize) -> c_int;
        pub fn rmm_free(bytes: *mut u8);
        pub fn rmm_last_error() -> *const c_char;
    }
}

/// `ffi/distributed.h`: 0, or -1 (NULL) with the reason in `rmd_last_error`.
#[cfg(c10d)]
pub mod distributed {
    use super::RawGroup;
    use std::ffi::{c_char, c_int, c_void};

    extern "C" {
        pub fn rmd_group_new(
            host: *const c_char,
            port: c_int,
            rank: c_int,
            world: c_int,
            agent_store: c_int,
            prefix: *const c_char,
            timeout_ms: i64,
        ) -> *mut RawGroup;
        pub fn rmd_group_free(g: *mut RawGroup);
        pub fn rmd_has_nccl() -> c_int;
        pub fn rmd_all_reduce_sum(g: *mut RawGroup, t: *mut c_void) -> c_int;
        pub fn rmd_broadcast(g: *mut RawGroup, t: *mut c_void, root: c_int) -> c_int;
        pub fn rmd_barrier(g: *mut RawGroup) -> c_int;
        pub fn rmd_all_gather_autograd(g: *mut RawGroup, t: *mut c_void) -> *mut c_void;
        pub fn rmd_last_error() -> *const c_char;
    }
}
