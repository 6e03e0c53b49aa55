// A bounded cache of large CPU blocks in front of libtorch's CPU allocator.
//
// A training step allocates and frees the same tens-of-megabyte tensors every step. With
// libtorch's default each is a fresh mmap whose pages the kernel faults in and zeroes again
// on first touch: a quarter of a paper-size step. glibc can be told to keep all freed memory
// (`allocator_cache: true`), which saves that time but lets the resident memory grow without
// bound. Here freed blocks of at least 1 MiB are kept, up to a limit in bytes, and handed to
// the next request of the same size class: a step repeats the previous one's sizes, so most
// requests are served from the cache while the memory held beyond the live tensors never
// exceeds the limit. Every block comes from and goes back to c10's own alloc_cpu / free_cpu,
// as with libtorch's default CPU allocator (which also reports to the memory profiler: this
// one does not).

#include <c10/core/Allocator.h>
#include <c10/core/CPUAllocator.h>
#include <c10/core/impl/alloc_cpu.h>

#include "allocator.h"
#include "guard.h"

#include <cstdint>
#include <map>
#include <mutex>
#include <unordered_map>

namespace {

constexpr size_t kSmallest = 1 << 20;  // smaller blocks are never cached
constexpr size_t kGranule = 1 << 16;   // cached sizes are rounded up to 64 KiB

// Every pointer it hands out is its own context, as libtorch's raw_allocate and
// raw_deallocate (used inside oneDNN's bf16 paths) require.
class BlockCache final : public c10::Allocator {
 public:
  explicit BlockCache(size_t limit) : limit_(limit) {}

  c10::DataPtr allocate(size_t n) override {
    void *ptr = n < kSmallest ? c10::alloc_cpu(n) : take(n);
    return {ptr, ptr, &BlockCache::release, c10::Device(c10::DeviceType::CPU)};
  }

  c10::DeleterFnPtr raw_deleter() const override { return &BlockCache::release; }

  void copy_data(void *dest, const void *src, std::size_t count) const override {
    default_copy_data(dest, src, count);
  }

  void stats(int64_t *hits, int64_t *misses, int64_t *held) {
    std::lock_guard<std::mutex> lock(mutex_);
    *hits = hits_;
    *misses = misses_;
    *held = static_cast<int64_t>(held_);
  }

  static BlockCache *instance;

 private:
  // The smallest cached block that fits with at most an eighth to spare, or a new one.
  void *take(size_t n) {
    const size_t size = (n + kGranule - 1) / kGranule * kGranule;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      auto it = free_.lower_bound(size);
      if (it != free_.end() && it->first <= size + size / 8) {
        void *ptr = it->second;
        live_.emplace(ptr, it->first);
        held_ -= it->first;
        free_.erase(it);
        ++hits_;
        return ptr;
      }
      ++misses_;
    }
    void *ptr = c10::alloc_cpu(size);
    std::lock_guard<std::mutex> lock(mutex_);
    live_.emplace(ptr, size);
    return ptr;
  }

  static void release(void *ptr) { instance->put(ptr); }

  // Keeps a large block if it fits under the limit, evicting the largest cached blocks
  // first; small blocks (and any made before the cache was installed) are freed.
  void put(void *ptr) {
    std::unique_lock<std::mutex> lock(mutex_);
    auto it = live_.find(ptr);
    if (it == live_.end()) {
      lock.unlock();
      c10::free_cpu(ptr);
      return;
    }
    const size_t size = it->second;
    live_.erase(it);
    if (size > limit_) {
      lock.unlock();
      c10::free_cpu(ptr);
      return;
    }
    while (held_ + size > limit_) {
      auto largest = std::prev(free_.end());
      held_ -= largest->first;
      c10::free_cpu(largest->second);
      free_.erase(largest);
    }
    free_.emplace(size, ptr);
    held_ += size;
  }

  const size_t limit_;
  std::mutex mutex_;
  std::multimap<size_t, void *> free_;
  std::unordered_map<void *, size_t> live_;
  size_t held_ = 0;
  int64_t hits_ = 0, misses_ = 0;
};

BlockCache *BlockCache::instance = nullptr;

}  // namespace

// Puts the cache in front of libtorch's CPU allocator, holding at most `limit` bytes of
// freed blocks. Once per process: later calls change nothing and return 0. The cache
// lives as long as the process, as tensors made through it may.
extern "C" int rma_install_block_cache(size_t limit) {
  return rm::guarded(-1, [&] {
    static std::mutex once;
    std::lock_guard<std::mutex> lock(once);
    if (BlockCache::instance) return 0;
    BlockCache::instance = new BlockCache(limit);
    c10::SetCPUAllocator(BlockCache::instance, /*priority=*/1);
    return 1;
  });
}

// Requests served from the cache and from fresh memory, and the bytes it holds now.
extern "C" void rma_block_cache_stats(int64_t *hits, int64_t *misses, int64_t *held) {
  *hits = *misses = *held = 0;
  rm::guarded(0, [&] {
    if (BlockCache::instance) BlockCache::instance->stats(hits, misses, held);
    return 0;
  });
}

extern "C" const char *rma_last_error(void) { return rm::last_error().c_str(); }
