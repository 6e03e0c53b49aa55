//! The bounded CPU block cache (`allocator_cache: N`), in a process of its own: it is
//! installed once per process.

mod common;

use radarmoseve::device::{block_cache_stats, init_runtime, AllocatorCache, Runtime, BLOCK_CACHE};
use tch::{Device, Kind, Tensor};

#[test]
fn freed_blocks_serve_the_next_request_and_the_cache_stays_under_its_bound() {
    let rt = Runtime {
        device: "cpu".into(),
        num_threads: 1,
        allocator_cache: AllocatorCache::Bounded { mib: 8 },
        kernels: Default::default(),
        seed: 1,
    };
    init_runtime(&rt, 0).unwrap();
    if !common::shim_built(BLOCK_CACHE, "the block cache (ffi/allocator.cpp)") {
        return;
    }
    // n MiB of float32, every element `value`.
    let filled = |n: i64, value: f64| Tensor::full([n << 18], value, (Kind::Float, Device::Cpu));
    let mib = |n: i64| filled(n, n as f64);
    let (h1, m1, _) = block_cache_stats();
    drop(filled(3, 1.0));
    let again = filled(3, 7.0);
    let (h2, m2, held) = block_cache_stats();
    assert_eq!((h2 - h1, m2 - m1), (1, 1), "the second 3 MiB tensor reuses the first's block");
    assert_eq!(held, 0, "the block is in use again");
    // A block in use is never handed out a second time: a third tensor of the size gets
    // fresh memory, and the reused block keeps what its own tensor wrote.
    let third = filled(3, 5.0);
    assert_eq!(block_cache_stats().1 - m2, 1, "the third request is a miss");
    let (lo, hi) = (again.min().double_value(&[]), again.max().double_value(&[]));
    assert_eq!((lo, hi), (7.0, 7.0), "the reused block holds the new tensor's values only");
    drop((again, third));
    // More freed than the bound: the cache evicts, and a block larger than the bound is
    // never kept.
    let many: Vec<Tensor> = (0..4).map(|_| mib(3)).collect();
    drop(many);
    assert!(block_cache_stats().2 <= 8 << 20, "held {} bytes", block_cache_stats().2);
    drop(mib(20));
    assert!(block_cache_stats().2 <= 8 << 20, "held {} bytes", block_cache_stats().2);
    // A request the system cannot serve throws inside the cache, in C++ below libtorch,
    // and reaches Rust as an error rather than an abort.
    let e = Tensor::f_empty([1i64 << 50], (Kind::Float, Device::Cpu)).unwrap_err().to_string();
    assert!(e.contains("memory"), "{e}");
    // Small tensors go to libtorch's allocator.
    let (h3, m3, _) = block_cache_stats();
    drop(Tensor::zeros([1000], (Kind::Float, Device::Cpu)));
    assert_eq!(block_cache_stats().0 + block_cache_stats().1, h3 + m3);
}
