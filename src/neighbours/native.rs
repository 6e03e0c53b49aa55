//! Safe wrappers over the C++ kernels of `ffi/neighbours.cpp`.

use super::Columns;

/// Whether the build script compiled the C++ kernels.
pub const AVAILABLE: bool = cfg!(native_kernels);

/// A kernel's status: its only failure is a failed allocation, which ends the process's
/// work as libtorch's own out-of-memory errors do.
#[cfg(native_kernels)]
fn check(kernel: &str, status: std::ffi::c_int) {
    if status != 0 {
        panic!("native {kernel} failed: {}", crate::ffi::last_error(ffi::rmn_last_error));
    }
}

#[cfg(native_kernels)]
use crate::ffi::neighbours as ffi;

#[cfg(native_kernels)]
pub fn sorted_columns(queries: &[f32], points: &[f32], cols: Columns, out: &mut [i64]) {
    let (nq, m) = ((queries.len() / 3) as i64, (points.len() / 3) as i64);
    assert_eq!(out.len() as i64, nq * cols.width(m));
    // SAFETY: the slices hold nq and m xyz triples and `out` nq rows of the kernel's width.
    let status = unsafe {
        ffi::rmn_sorted_columns(queries.as_ptr(), nq, points.as_ptr(), m, cols.limit, cols.step, out.as_mut_ptr())
    };
    check("sorted columns", status);
}

#[cfg(native_kernels)]
pub fn ball_query(queries: &[f32], points: &[f32], r2: f32, k: usize, out: &mut [i64]) {
    let (nq, m) = ((queries.len() / 3) as i64, (points.len() / 3) as i64);
    assert_eq!(out.len(), nq as usize * k);
    // SAFETY: the slices hold nq and m xyz triples and `out` nq rows of k indices.
    let status =
        unsafe { ffi::rmn_ball_query(queries.as_ptr(), nq, points.as_ptr(), m, r2, k as i64, out.as_mut_ptr()) };
    check("ball query", status);
}

#[cfg(native_kernels)]
pub fn fps(cloud: &[f32], start: i64, picks: &mut [i64]) {
    let n = (cloud.len() / 3) as i64;
    assert!((0..n).contains(&start) && picks.len() as i64 <= n);
    // SAFETY: `cloud` holds n triples, `start` is one of them and `picks` has s slots.
    let status = unsafe { ffi::rmn_fps(cloud.as_ptr(), n, picks.len() as i64, start, picks.as_mut_ptr()) };
    check("farthest point sampling", status);
}

#[cfg(not(native_kernels))]
pub fn sorted_columns(_: &[f32], _: &[f32], _: Columns, _: &mut [i64]) {
    unreachable!("the native backend falls back to rust when the kernels are not built")
}

#[cfg(not(native_kernels))]
pub fn ball_query(_: &[f32], _: &[f32], _: f32, _: usize, _: &mut [i64]) {
    unreachable!("the native backend falls back to rust when the kernels are not built")
}

#[cfg(not(native_kernels))]
pub fn fps(_: &[f32], _: i64, _: &mut [i64]) {
    unreachable!("the native backend falls back to rust when the kernels are not built")
}
