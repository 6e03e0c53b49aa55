//! Links the binaries so that they run without LD_LIBRARY_PATH, and builds the C++ shims
//! in `ffi/`: the native neighbour kernels, the c10d shim, the profiler, the fused
//! attention kernels, the block cache and in-memory TorchScript saving (each with its
//! header, all behind `ffi/guard.h`).

use std::env;
use std::path::Path;

fn main() {
    // Every shim, header and the shared guard.
    println!("cargo:rerun-if-changed=ffi");
    tch_version();
    link_libtorch();
    build_native_kernels();
    build_distributed();
    build_profiler();
    build_ops();
    build_block_cache();
    build_module_bytes();
}

/// The tch version this build resolved (Cargo.lock), for `radarmoseve info`.
fn tch_version() {
    println!("cargo:rerun-if-changed=Cargo.lock");
    let lock = std::fs::read_to_string("Cargo.lock").unwrap_or_default();
    let version = lock
        .split("[[package]]")
        .find(|p| p.lines().any(|l| l.trim() == "name = \"tch\""))
        .and_then(|p| p.lines().find_map(|l| l.trim().strip_prefix("version = ")))
        .map_or("unknown".to_string(), |v| v.trim_matches('"').to_string());
    println!("cargo:rustc-env=RADARMOSEVE_TCH_VERSION={version}");
}

fn link_libtorch() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    let Ok(lib) = env::var("DEP_TCH_LIBTORCH_LIB") else {
        println!("cargo:warning=DEP_TCH_LIBTORCH_LIB is not set: binaries will need LD_LIBRARY_PATH");
        println!("cargo:rustc-env=RADARMOSEVE_LIBTORCH_LIB=unknown");
        println!("cargo:rustc-env=RADARMOSEVE_LIBTORCH_VERSION=unknown");
        return;
    };
    println!("cargo:rustc-env=RADARMOSEVE_LIBTORCH_LIB={lib}");
    let version_py = Path::new(&lib).join("../version.py");
    let version = std::fs::read_to_string(version_py)
        .ok()
        .and_then(|t| {
            t.lines().find_map(|l| l.strip_prefix("__version__ = ").map(|v| v.trim_matches(['\'', '"']).to_string()))
        })
        .unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=RADARMOSEVE_LIBTORCH_VERSION={version}");
    // An rpath to torch's lib/ so that the binaries find libtorch with no environment set.
    println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    // Nothing references torch_cuda's symbols directly; without --no-as-needed the linker
    // drops it and CUDA silently reports unavailable.
    if Path::new(&lib).join("libtorch_cuda.so").exists() {
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed,-ltorch_cuda,--as-needed");
        println!("cargo:rustc-cfg=torch_cuda_linked");
    }
    println!("cargo::rustc-check-cfg=cfg(torch_cuda_linked)");
}

fn build_native_kernels() {
    // -ffp-contract=off: the kernels must round exactly like the torch and rust backends
    // so that all three return identical indices.
    println!("cargo::rustc-check-cfg=cfg(native_kernels)");
    let built = cc::Build::new()
        .cpp(true)
        .file("ffi/neighbours.cpp")
        .flag_if_supported("-std=c++17")
        .flag_if_supported("-ffp-contract=off")
        .opt_level(3)
        .try_compile("radarmoseve_neighbours");
    match built {
        Ok(()) => println!("cargo:rustc-cfg=native_kernels"),
        // Without a C++ compiler the `native` backend falls back to `rust`.
        Err(e) => println!("cargo:warning=native neighbour kernels not built ({e}); using the rust backend"),
    }
}

/// The c10d shim (`ffi/distributed.cpp`) against the headers of the libtorch tch links.
/// PyTorch's wheel ships c10d's headers but not Gloo's, which ProcessGroupGloo.hpp
/// includes; Debian's libgloo-dev provides them (or GLOO_INCLUDE_DIR). Only declarations
/// come from them: every Gloo object is made and used inside libtorch.
fn build_distributed() {
    println!("cargo:rerun-if-env-changed=GLOO_INCLUDE_DIR");
    println!("cargo::rustc-check-cfg=cfg(c10d)");
    let skip = |why: &str| println!("cargo:warning=distributed training not built: {why}");
    let Ok(lib) = env::var("DEP_TCH_LIBTORCH_LIB") else {
        return skip("DEP_TCH_LIBTORCH_LIB is not set");
    };
    let torch_include = Path::new(&lib).join("../include");
    let gloo_include = env::var("GLOO_INCLUDE_DIR").unwrap_or_else(|_| "/usr/include".into());
    if !Path::new(&gloo_include).join("gloo/context.h").exists() {
        return skip(&format!(
            "no Gloo headers in {gloo_include} (apt-get install libgloo-dev, or set GLOO_INCLUDE_DIR)"
        ));
    }
    let mut build = cc::Build::new();
    build
        .cpp(true)
        .file("ffi/distributed.cpp")
        .flag("-std=c++17")
        .define("USE_C10D_GLOO", None)
        .define("_GLIBCXX_USE_CXX11_ABI", cxx11_abi().as_str())
        .include(&torch_include)
        .include(torch_include.join("torch/csrc/api/include"))
        .include(&gloo_include)
        // libtorch's own headers warn under -Wall; they are not ours to fix.
        .warnings(false)
        .opt_level(2);
    match cuda_includes(&lib) {
        Ok(Some(includes)) => {
            build.define("USE_C10D_NCCL", None).define("RMD_NCCL", None);
            for dir in includes {
                build.include(dir);
            }
            println!("cargo:rustc-link-lib=c10_cuda");
        }
        Ok(None) => {}
        Err(why) => println!("cargo:warning=NCCL not built (Gloo only): {why}"),
    }
    match build.try_compile("radarmoseve_distributed") {
        Ok(()) => println!("cargo:rustc-cfg=c10d"),
        Err(e) => skip(&format!("the c10d shim did not compile ({e})")),
    }
}

/// The shim over libtorch's operator profiler (`ffi/profile.cpp`), for `bench --profile`.
fn build_profiler() {
    build_against_torch("ffi/profile.cpp", "radarmoseve_profile", "torch_profiler", "bench --profile not built", &[]);
}

/// The fused attention kernels and tensor facts of `ffi/ops.cpp`; without them the model
/// runs libtorch's ops alone.
///
/// `-fno-trapping-math`: with floating-point traps assumed observable, GCC keeps the
/// clamp of the softmax's exp as a branch and leaves its loop scalar in the AVX2 and
/// baseline clones (AVX-512's masked instructions need no branch), and the float32 kernel
/// ran at a third of libtorch's softmax (measured on a 2-core AVX2 machine). Traps
/// are never enabled in libtorch's processes, and the results are the same IEEE values.
fn build_ops() {
    build_against_torch(
        "ffi/ops.cpp",
        "radarmoseve_ops",
        "fused_ops",
        "fused attention kernels not built",
        &["-fno-trapping-math"],
    );
}

/// The bounded cache of large CPU blocks (`ffi/allocator.cpp`) for `allocator_cache: N`.
fn build_block_cache() {
    build_against_torch(
        "ffi/allocator.cpp",
        "radarmoseve_allocator",
        "block_cache",
        "the CPU block cache not built",
        &[],
    );
}

/// TorchScript modules serialised into memory (`ffi/module.cpp`), so that export reports
/// a full disk instead of aborting inside libtorch's file writer.
fn build_module_bytes() {
    build_against_torch(
        "ffi/module.cpp",
        "radarmoseve_module",
        "module_bytes",
        "in-memory TorchScript saving not built",
        &[],
    );
}

/// Compiles one C++ file against the headers of the libtorch tch links, setting `cfg` when
/// it compiled and warning with `what` when it did not; `flags` are added to the defaults.
fn build_against_torch(file: &str, lib_name: &str, cfg: &str, what: &str, flags: &[&str]) {
    println!("cargo::rustc-check-cfg=cfg({cfg})");
    let Ok(lib) = env::var("DEP_TCH_LIBTORCH_LIB") else {
        return println!("cargo:warning={what}: DEP_TCH_LIBTORCH_LIB is not set");
    };
    let include = Path::new(&lib).join("../include");
    let mut build = cc::Build::new();
    for flag in flags {
        build.flag(flag);
    }
    let built = build
        .cpp(true)
        .file(file)
        .flag("-std=c++17")
        .define("_GLIBCXX_USE_CXX11_ABI", cxx11_abi().as_str())
        .include(&include)
        .include(include.join("torch/csrc/api/include"))
        // libtorch's own headers warn under -Wall; they are not ours to fix.
        .warnings(false)
        .opt_level(3)
        .try_compile(lib_name);
    match built {
        Ok(()) => println!("cargo:rustc-cfg={cfg}"),
        Err(e) => println!("cargo:warning={what} ({e})"),
    }
}

/// The C++ ABI libtorch was built with, as torch-sys finds it (PyTorch's wheels use 1).
fn cxx11_abi() -> String {
    if let Ok(abi) = env::var("LIBTORCH_CXX11_ABI") {
        return abi;
    }
    std::process::Command::new("python")
        .args(["-c", "import torch; print(int(torch._C._GLIBCXX_USE_CXX11_ABI))"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "1".into())
}

/// The CUDA and NCCL headers for ProcessGroupNCCL where libtorch has CUDA (None where it
/// has not): the wheel's `nvidia/*/include` folders next to `torch/`, or CUDA_HOME. The
/// wheel's CUDA runtime headers include `crt/` and `nv/target`, which it does not ship;
/// `make setup` adds them (nvidia-cuda-crt, nvidia-cuda-cccl).
fn cuda_includes(lib: &str) -> Result<Option<Vec<std::path::PathBuf>>, String> {
    println!("cargo:rerun-if-env-changed=CUDA_HOME");
    if !Path::new(lib).join("libtorch_cuda.so").exists() {
        return Ok(None);
    }
    let nvidia = Path::new(lib).join("../../nvidia");
    let mut dirs: Vec<std::path::PathBuf> = std::fs::read_dir(&nvidia)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path().join("include"))
        .filter(|d| d.is_dir())
        .collect();
    if let Ok(home) = env::var("CUDA_HOME") {
        dirs.push(Path::new(&home).join("include"));
    }
    let cccl: Vec<_> = dirs.iter().map(|d| d.join("cccl")).filter(|d| d.is_dir()).collect();
    dirs.extend(cccl);
    for header in ["cuda_runtime_api.h", "crt/host_config.h", "nv/target", "nccl.h"] {
        if !dirs.iter().any(|d| d.join(header).exists()) {
            return Err(format!("no {header} under {} or CUDA_HOME", nvidia.display()));
        }
    }
    Ok(Some(dirs))
}
