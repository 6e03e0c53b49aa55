// The bounded cache of large CPU blocks in front of libtorch's CPU allocator
// (`allocator_cache: N`), for `src/device.rs`. No call lets a C++ exception out.
#pragma once

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

// Installs the cache, holding at most `limit` bytes of freed blocks. Once per process:
// 1 where it was installed, 0 where it already was, -1 on failure (rma_last_error).
int rma_install_block_cache(size_t limit);
// Requests served from the cache and from fresh memory, and the bytes it holds now.
void rma_block_cache_stats(int64_t *hits, int64_t *misses, int64_t *held);
const char *rma_last_error(void);

#ifdef __cplusplus
}
#endif
