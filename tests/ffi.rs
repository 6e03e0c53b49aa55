//! No C++ exception escapes a shim: each kind of shim is made to throw inside its C
//! entry point, and the call returns its failure value with the reason, instead of
//! aborting the process (an exception unwinding into Rust is undefined behaviour).

mod common;

#[cfg(any(native_kernels, fused_ops, torch_profiler, c10d))]
use radarmoseve::ffi;

#[test]
fn a_neighbour_kernel_that_cannot_allocate_reports_it() {
    if !common::shim_built(
        radarmoseve::neighbours::NATIVE_AVAILABLE,
        "the native neighbour backend (ffi/neighbours.cpp)",
    ) {
        return;
    }
    #[cfg(native_kernels)]
    {
        let huge = i64::MAX / 2; // more candidates than a std::vector can hold: it throws
        let null = std::ptr::null();
        // SAFETY: with no queries the kernels read no point and write no index; they throw
        // when sizing their buffers, before any access.
        let status = unsafe { ffi::neighbours::rmn_sorted_columns(null, 0, null, huge, 16, 1, std::ptr::null_mut()) };
        assert_eq!(status, -1);
        let why = ffi::last_error(ffi::neighbours::rmn_last_error);
        assert!(why.contains("vector"), "{why}");
        // SAFETY: as above; FPS throws sizing its distance buffer.
        let status = unsafe { ffi::neighbours::rmn_fps(null, huge, 0, 0, std::ptr::null_mut()) };
        assert_eq!(status, -1, "{}", ffi::last_error(ffi::neighbours::rmn_last_error));
    }
}

#[test]
fn the_tensor_shim_returns_libtorchs_error_for_an_undefined_tensor() {
    if !common::shim_built(radarmoseve::ops::FUSED, "the fused attention kernels (ffi/ops.cpp)") {
        return;
    }
    #[cfg(fused_ops)]
    {
        use ffi::ops::Handle;
        let undefined = tch::Tensor::new();
        let h = undefined.as_ptr() as Handle;
        let (mut x, mut y) = (std::ptr::null_mut(), std::ptr::null_mut());
        // SAFETY: a live (undefined) tensor handle and two output slots; libtorch throws
        // on the undefined tensor inside the call.
        let ok = unsafe { ffi::ops::rmo_softmax_weighted_sum(h, h, 1.0, true, &mut x, &mut y) };
        assert!(!ok && x.is_null() && y.is_null());
        let why = ffi::last_error(ffi::ops::rmo_last_error);
        assert!(why.contains("undefined"), "{why}");
        // SAFETY: as above.
        let ok = unsafe { ffi::ops::rmo_relative_features(h, h, h, h, h, &mut x, &mut y) };
        assert!(!ok && x.is_null() && y.is_null());
        // A check that throws answers "does not apply", and libtorch's own ops then raise.
        // SAFETY: as above.
        assert!(!unsafe { ffi::ops::rmo_relative_applies(h, h, h, h, h) });
        // SAFETY: as above.
        assert!(!unsafe { ffi::ops::rmo_softmax_weighted_sum_applies(h, h) });
    }
}

#[test]
fn a_second_profiler_on_a_thread_is_refused_with_the_reason() {
    if !common::shim_built(radarmoseve::commands::bench::PROFILER, "the profiler shim (ffi/profile.cpp)") {
        return;
    }
    #[cfg(torch_profiler)]
    {
        let dir = common::tmpdir("ffi-profile");
        let path = std::ffi::CString::new(dir.join("trace.json").to_string_lossy().as_bytes()).unwrap();
        // SAFETY: a NUL-terminated path that outlives the calls.
        let first = unsafe { ffi::profile::rmp_profile_begin(path.as_ptr()) };
        assert!(!first.is_null(), "{}", ffi::last_error(ffi::profile::rmp_last_error));
        // libtorch throws: the profiler already runs on this thread.
        // SAFETY: as above.
        let second = unsafe { ffi::profile::rmp_profile_begin(path.as_ptr()) };
        assert!(second.is_null());
        let why = ffi::last_error(ffi::profile::rmp_last_error);
        assert!(why.to_lowercase().contains("profiler"), "{why}");
        let a = tch::Tensor::ones([8, 8], (tch::Kind::Float, tch::Device::Cpu));
        let _ = a.mm(&a).relu();
        // SAFETY: the first handle, ended once.
        assert_eq!(unsafe { ffi::profile::rmp_profile_end(first) }, 0);
        // The summary reads what libtorch wrote: the product and the ReLU are in it.
        let summary = radarmoseve::commands::bench::TraceSummary::read(&dir.join("trace.json")).unwrap();
        assert_eq!(summary.per_op.get("aten::mm").map(|c| c.0), Some(1), "{:?}", summary.per_op);
        assert!(summary.per_op.contains_key("aten::relu"), "{:?}", summary.per_op);
        assert!(summary.products_ms > 0.0 && summary.products_ms <= summary.span_ms);
    }
}

#[test]
fn a_process_group_that_cannot_connect_returns_c10ds_error() {
    if !common::shim_built(
        radarmoseve::distributed::AVAILABLE,
        "the c10d shim (ffi/distributed.cpp, needs libgloo-dev)",
    ) {
        return;
    }
    #[cfg(c10d)]
    {
        // A client rank of a store nobody hosts: c10d's TCPStore throws after the timeout.
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let host = std::ffi::CString::new("127.0.0.1").unwrap();
        let prefix = std::ffi::CString::new("ffi-test/").unwrap();
        // SAFETY: NUL-terminated strings that outlive the call.
        let group =
            unsafe { ffi::distributed::rmd_group_new(host.as_ptr(), port as i32, 1, 2, 0, prefix.as_ptr(), 300) };
        assert!(group.is_null());
        let why = ffi::last_error(ffi::distributed::rmd_last_error);
        assert!(!why.is_empty() && !why.contains("Exception raised from"), "c10d's message without its stack: {why}");
    }
}
