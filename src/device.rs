//! The `device` config key (`auto`, `cpu`, `cuda` or `cuda:N`) and the rest of libtorch's
//! set-up for a command: threads, the CPU allocator's cache, the seed.

use anyhow::{bail, Result};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use tch::Device;

/// What the user asked for, before looking at the machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceChoice {
    Auto,
    Cpu,
    Cuda(usize),
}

pub fn parse(s: &str) -> Result<DeviceChoice> {
    Ok(match s {
        "auto" => DeviceChoice::Auto,
        "cpu" => DeviceChoice::Cpu,
        "cuda" => DeviceChoice::Cuda(0),
        _ => match s.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(n)) => DeviceChoice::Cuda(n),
            _ => bail!("`{s}` is not a device: allowed are auto, cpu, cuda, cuda:N"),
        },
    })
}

/// Resolves the choice on this machine; asking for CUDA where there is none is an error
/// rather than a silent fallback to the CPU. `auto` takes GPU `local_rank`: each rank of a
/// distributed launch its own (0 in a single process).
pub fn resolve(s: &str, local_rank: usize) -> Result<Device> {
    let n = tch::Cuda::device_count() as usize;
    Ok(match parse(s)? {
        DeviceChoice::Auto if n > local_rank => Device::Cuda(local_rank),
        DeviceChoice::Auto if n > 0 => {
            bail!("device `auto`: LOCAL_RANK is {local_rank} but this machine has {n} CUDA devices")
        }
        DeviceChoice::Auto | DeviceChoice::Cpu => Device::Cpu,
        DeviceChoice::Cuda(i) if i < n => Device::Cuda(i),
        DeviceChoice::Cuda(i) => bail!("device `{s}`: CUDA device {i} requested, {n} available"),
    })
}

/// The config keys that set up libtorch for a command.
#[derive(Debug, Clone, PartialEq)]
pub struct Runtime {
    /// `auto`, `cpu`, `cuda` or `cuda:N`.
    pub device: String,
    /// libtorch intra-op threads; 0 keeps libtorch's default.
    pub num_threads: i64,
    pub allocator_cache: AllocatorCache,
    pub kernels: KernelPath,
    pub seed: i64,
}

/// Which path of the fused CPU kernels runs (`ffi/ops.cpp`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema, Default)]
#[serde(rename_all = "snake_case")]
pub enum KernelPath {
    /// The fastest this CPU runs: `avx512_bf16` where it has AVX512-BF16, else `portable`.
    #[default]
    Auto,
    /// Plain C++ loops, compiled for AVX-512, AVX2 and baseline x86-64.
    Portable,
    /// AVX-512 intrinsics with the bf16 conversion instructions.
    Avx512Bf16,
}

impl KernelPath {
    pub fn is_auto(&self) -> bool {
        *self == KernelPath::Auto
    }
}

/// The `allocator_cache` key: what happens to freed CPU tensors of a megabyte and more.
/// libtorch returns each to the kernel, and the next tensor of that size faults its pages
/// in and zeroes them again (a quarter of a paper-size training step).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AllocatorCache {
    /// `false`: libtorch's default.
    Off,
    /// `true`: glibc keeps every freed block in the process. Fastest, and the resident
    /// memory grows to the most the process has ever used.
    Unbounded,
    /// A size in MiB: freed blocks are kept for the next request of their size, up to this
    /// much in all (`ffi/allocator.cpp`).
    Bounded { mib: u64 },
}

impl std::fmt::Display for AllocatorCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            AllocatorCache::Off => f.write_str("off"),
            AllocatorCache::Unbounded => f.write_str("every freed block kept"),
            AllocatorCache::Bounded { mib } => write!(f, "up to {mib} MiB kept"),
        }
    }
}

/// `cpu`, `cuda:0`: a device as the `device` key writes it.
pub fn device_name(d: tch::Device) -> String {
    match d {
        tch::Device::Cpu => "cpu".into(),
        tch::Device::Cuda(i) => format!("cuda:{i}"),
        other => format!("{other:?}").to_lowercase(),
    }
}

/// The default bound, in MiB: at the paper's size a 1 GiB cache serves most of a training
/// step's large tensors, and the peak resident memory stays below libtorch's default
/// (docs/benchmarks-log.md).
pub const DEFAULT_BLOCK_CACHE_MIB: u64 = 1024;

impl Default for AllocatorCache {
    fn default() -> Self {
        AllocatorCache::Bounded { mib: DEFAULT_BLOCK_CACHE_MIB }
    }
}

/// As a config key: `false`, `true` or a size in MiB (`Serialize` below).
impl schemars::JsonSchema for AllocatorCache {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "AllocatorCache".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({ "type": ["boolean", "integer"], "minimum": 0 })
    }
}

impl Serialize for AllocatorCache {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            AllocatorCache::Off => s.serialize_bool(false),
            AllocatorCache::Unbounded => s.serialize_bool(true),
            AllocatorCache::Bounded { mib } => s.serialize_u64(*mib),
        }
    }
}

impl<'de> Deserialize<'de> for AllocatorCache {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = AllocatorCache;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("false, true or a size in MiB (a positive integer)")
            }
            fn visit_bool<E>(self, v: bool) -> std::result::Result<AllocatorCache, E> {
                Ok(if v { AllocatorCache::Unbounded } else { AllocatorCache::Off })
            }
            fn visit_u64<E: serde::de::Error>(self, mib: u64) -> std::result::Result<AllocatorCache, E> {
                if mib == 0 {
                    return Err(E::custom("a cache of 0 MiB: write `false` for none"));
                }
                Ok(AllocatorCache::Bounded { mib })
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> std::result::Result<AllocatorCache, E> {
                match u64::try_from(v) {
                    Ok(mib) => self.visit_u64(mib),
                    Err(_) => Err(E::invalid_value(serde::de::Unexpected::Signed(v), &self)),
                }
            }
        }
        d.deserialize_any(Visitor)
    }
}

/// Applies threads, allocator and seed to libtorch and returns the device to run on.
pub fn init_runtime(rt: &Runtime, local_rank: usize) -> Result<Device> {
    if rt.num_threads > 0 {
        tch::set_num_threads(rt.num_threads as i32);
    }
    match rt.allocator_cache {
        AllocatorCache::Off => {}
        AllocatorCache::Unbounded => tune_allocator(),
        AllocatorCache::Bounded { mib } => install_block_cache(mib)?,
    }
    select_kernels(rt.kernels)?;
    tch::manual_seed(rt.seed);
    resolve(&rt.device, local_rank)
}

/// Switches the fused kernels to the `kernels` key's path; `auto` keeps the one chosen for
/// this CPU when the library loaded.
fn select_kernels(path: KernelPath) -> Result<()> {
    let name = match path {
        KernelPath::Auto => return Ok(()),
        KernelPath::Portable => "portable",
        KernelPath::Avx512Bf16 => "avx512_bf16",
    };
    if !crate::ops::set_kernel_path(name) {
        bail!(
            "kernels: {name}: {}",
            if crate::ops::FUSED {
                "this CPU lacks AVX512-BF16 (see `radarmoseve info`)"
            } else {
                "the fused kernels were not built"
            }
        );
    }
    Ok(())
}

/// Keeps freed large blocks in the heap instead of returning them to the kernel: libtorch
/// allocates and frees tensors of tens of megabytes per layer, and with glibc's defaults
/// each one is a fresh mmap whose pages fault in again on first touch. Faster training,
/// at the price of a higher peak resident memory (numbers in docs/benchmarks-log.md).
fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only adjusts glibc's allocator parameters.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}

/// Whether the block cache shim was built.
pub const BLOCK_CACHE: bool = cfg!(block_cache);

/// Puts the bounded block cache of `ffi/allocator.cpp` in front of libtorch's CPU
/// allocator (once per process; where the shim was not built, libtorch's default stays,
/// with a warning).
fn install_block_cache(mib: u64) -> Result<()> {
    #[cfg(block_cache)]
    {
        use crate::ffi::allocator as ffi;
        // SAFETY: installs an allocator object that lives for the rest of the process.
        if unsafe { ffi::rma_install_block_cache((mib as usize).saturating_mul(1 << 20)) } < 0 {
            bail!(
                "allocator_cache: {mib}: cannot install the block cache: {}",
                crate::ffi::last_error(ffi::rma_last_error)
            );
        }
    }
    #[cfg(not(block_cache))]
    eprintln!("warning: allocator_cache: {mib} (MiB) needs the block cache shim, which was not built; using libtorch's allocator");
    Ok(())
}

/// Requests the block cache served from its blocks and from fresh memory, and the bytes
/// it holds now (zeros where it is not installed).
pub fn block_cache_stats() -> (i64, i64, i64) {
    #[cfg(block_cache)]
    {
        let (mut h, mut m, mut b) = (0, 0, 0);
        // SAFETY: writes three integers.
        unsafe { crate::ffi::allocator::rma_block_cache_stats(&mut h, &mut m, &mut b) };
        (h, m, b)
    }
    #[cfg(not(block_cache))]
    (0, 0, 0)
}
