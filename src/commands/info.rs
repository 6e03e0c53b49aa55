//! `radarmoseve info`.

use anyhow::Result;

/// The build and the machine: versions, threads, CUDA and which C++ shims were built.
pub fn print() -> Result<()> {
    println!("radarmoseve {}", env!("CARGO_PKG_VERSION"));
    println!("tch {}, libtorch {}", env!("RADARMOSEVE_TCH_VERSION"), env!("RADARMOSEVE_LIBTORCH_VERSION"));
    println!("libtorch lib: {}", env!("RADARMOSEVE_LIBTORCH_LIB"));
    println!("machine: {}", machine());
    println!("threads: {} (libtorch intra-op)", tch::get_num_threads());
    println!("python (reads .pth checkpoints, assembles exports): {}", crate::python::Python::find().describe());
    let n = tch::Cuda::device_count();
    println!("cuda: {} ({n} devices, cudnn {})", tch::Cuda::is_available(), tch::Cuda::cudnn_is_available());
    println!(
        "native neighbour kernels (ffi/): {}",
        if crate::neighbours::NATIVE_AVAILABLE { "built" } else { "not built, `native` uses `rust`" }
    );
    println!(
        "fused attention kernels (ffi/ops.cpp): {}",
        match crate::ops::kernel_path() {
            Some(path) => format!("built, path {path}"),
            None => "not built, libtorch's ops run".into(),
        }
    );
    let backends = if crate::distributed::Group::has_nccl() { "Gloo (CPU) and NCCL (CUDA)" } else { "Gloo (CPU)" };
    println!(
        "distributed training (c10d): {}",
        if crate::distributed::AVAILABLE { backends } else { "not built (Gloo's headers were missing)" }
    );
    Ok(())
}

/// The CPU this runs on, as a benchmark names its machine: the model and the flags that
/// change libtorch's speed (AVX2, AVX-512, AVX512-BF16, AMX), and the cores.
pub fn machine() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        cpuinfo.lines().find_map(|l| l.strip_prefix(name).and_then(|r| r.trim_start().strip_prefix(':')).map(str::trim))
    };
    let model = field("model name").unwrap_or("an unknown CPU");
    let flags: Vec<&str> = field("flags").unwrap_or("").split_whitespace().collect();
    let shown: Vec<&str> = ["avx2", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile"]
        .into_iter()
        .filter(|f| flags.contains(f))
        .collect();
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!("{model} ({cores} cores; {})", if shown.is_empty() { "no AVX2".to_string() } else { shown.join(", ") })
}
