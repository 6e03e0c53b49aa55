//! The bounded CPU block cache (`allocator_cache: N`), in a process of its own: it is
//! installed once per process.

use radarmoseve::device::{block_cache_stats, init_runtime, AllocatorCache, Runtime, BLOCK_CACHE};
use tch::{Device, Kind, Tensor};

#[test]
fn freed_blocks_serve_the_next_request_and_the_cache_stays_under_its_bound() {
    let rt =
        Runtime { device: "cpu".into(), num_threads: 1, allocator_cache: AllocatorCache::Bounded { mib: 8 }, seed: 1 };
    init_runtime(&rt, 0).unwrap();
    if !BLOCK_CACHE {
        eprintln!("skipped: the block cache shim was not built (see the build warnings)");
        return;
    }
    let mib = |n: i64| Tensor::full([n << 18], n as f64, (Kind::Float, Device::Cpu)); // n MiB of float32
    let (h1, m1, _) = block_cache_stats();
    drop(mib(3));
    let again = mib(3);
    let (h2, m2, held) = block_cache_stats();
    assert_eq!((h2 - h1, m2 - m1), (1, 1), "the second 3 MiB tensor reuses the first's block");
    assert_eq!(held, 0, "the block is in use again");
    // The reused block holds what the new tensor wrote, not the old contents.
    assert_eq!(again.double_value(&[12345]), 3.0);
    drop(again);
    // More freed than the bound: the cache evicts, and a block larger than the bound is
    // never kept.
    let many: Vec<Tensor> = (0..4).map(|_| mib(3)).collect();
    drop(many);
    assert!(block_cache_stats().2 <= 8 << 20, "held {} bytes", block_cache_stats().2);
    drop(mib(20));
    assert!(block_cache_stats().2 <= 8 << 20, "held {} bytes", block_cache_stats().2);
    // Small tensors go to libtorch's allocator.
    let (h3, m3, _) = block_cache_stats();
    drop(Tensor::zeros([1000], (Kind::Float, Device::Cpu)));
    assert_eq!(block_cache_stats().0 + block_cache_stats().1, h3 + m3);
}
