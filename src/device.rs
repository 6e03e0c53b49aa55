//! The `device` config key: `auto`, `cpu`, `cuda` or `cuda:N`.

use anyhow::{bail, Result};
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
    pub allocator_cache: bool,
    pub seed: i64,
}

/// Applies threads, allocator and seed to libtorch and returns the device to run on.
pub fn init_runtime(rt: &Runtime, local_rank: usize) -> Result<Device> {
    if rt.num_threads > 0 {
        tch::set_num_threads(rt.num_threads as i32);
    }
    if rt.allocator_cache {
        tune_allocator();
    }
    tch::manual_seed(rt.seed);
    resolve(&rt.device, local_rank)
}

/// Keeps freed large blocks in the heap instead of returning them to the kernel: libtorch
/// allocates and frees tensors of tens of megabytes per layer, and with glibc's defaults
/// each one is a fresh mmap whose pages fault in again on first touch. Faster training,
/// at the price of a higher peak resident memory (numbers in BENCHMARKS.md).
pub fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const M_TRIM_THRESHOLD: i32 = -1;
        const M_MMAP_THRESHOLD: i32 = -3;
        extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        // SAFETY: mallopt only adjusts glibc's allocator parameters.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 1 << 30);
            mallopt(M_TRIM_THRESHOLD, i32::MAX);
        }
    }
}
