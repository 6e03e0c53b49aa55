//! `radarmoseve info`.

use anyhow::Result;

/// The build and the machine: versions, threads, CUDA and which C++ shims were built.
pub fn print() -> Result<()> {
    println!("radarmoseve {}", env!("CARGO_PKG_VERSION"));
    println!("tch {}, libtorch {}", env!("RADARMOSEVE_TCH_VERSION"), env!("RADARMOSEVE_LIBTORCH_VERSION"));
    println!("libtorch lib: {}", env!("RADARMOSEVE_LIBTORCH_LIB"));
    println!("threads: {} (libtorch intra-op)", tch::get_num_threads());
    println!("python (reads .pth checkpoints, assembles exports): {}", crate::python::Python::find().describe());
    let n = tch::Cuda::device_count();
    println!("cuda: {} ({n} devices, cudnn {})", tch::Cuda::is_available(), tch::Cuda::cudnn_is_available());
    println!(
        "native neighbour kernels (ffi/): {}",
        if crate::neighbours::NATIVE_AVAILABLE { "built" } else { "not built, `native` uses `rust`" }
    );
    let backends = if crate::distributed::Group::has_nccl() { "Gloo (CPU) and NCCL (CUDA)" } else { "Gloo (CPU)" };
    println!(
        "distributed training (c10d): {}",
        if crate::distributed::AVAILABLE { backends } else { "not built (Gloo's headers were missing)" }
    );
    Ok(())
}
