//! Links the binaries so that they run without LD_LIBRARY_PATH, and builds the native
//! neighbour kernels in `ffi/`.

use std::env;
use std::path::Path;

fn main() {
    link_libtorch();
    build_native_kernels();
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
    println!("cargo:rerun-if-changed=ffi/neighbours.cpp");
    println!("cargo:rerun-if-changed=ffi/neighbours.h");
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
