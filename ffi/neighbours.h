// Native CPU neighbour kernels for radarmoseve. Points are packed xyz float32 triples.
// Every kernel follows the tie rule of the torch and rust backends: ascending squared
// distance, ties broken by the lower index. Squared distances are summed as
// dx*dx + dy*dy + dz*dz, left to right, with no fused multiply-add. Each returns 0, or -1
// (a failed allocation) with the reason in rmn_last_error: no C++ exception gets out.
#pragma once
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

// For each of nq queries: sort the np candidates and write the sorted columns
// 0, step, 2*step, ... below min(np, limit). `out` holds nq * width entries with
// width = ceil(min(np, limit) / step). kNN is (limit K, step 1), dilated kNN (2K, 2).
int rmn_sorted_columns(const float *q, int64_t nq, const float *p, int64_t np,
                       int64_t limit, int64_t step, int64_t *out);

// For each query: the first k candidate indices (ascending) with squared distance <= r2,
// the missing slots filled with the first one found (or 0 when the ball is empty).
int rmn_ball_query(const float *q, int64_t nq, const float *p, int64_t np, float r2,
                   int64_t k, int64_t *out);

// Farthest point sampling of s indices from n points, starting at `start`.
int rmn_fps(const float *p, int64_t n, int64_t s, int64_t start, int64_t *out);

const char *rmn_last_error(void);

#ifdef __cplusplus
}
#endif
