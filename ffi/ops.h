// The fused attention kernels and the tensor facts tch does not expose, for
// `src/ops.rs`. Tensors are tch's handles, which point at an `at::Tensor`. No call lets a
// C++ exception out: where one is thrown, a call returns false (or -1) and
// `rmo_last_error` says why.
#pragma once

#include <stdbool.h>
#include <stdint.h>

#ifdef __cplusplus
namespace at {
class Tensor;
}
typedef at::Tensor rmo_tensor;
extern "C" {
#else
typedef struct rmo_tensor rmo_tensor;
#endif

// Whether softmax_weighted_sum's kernel takes these inputs (false also where the check
// threw).
bool rmo_softmax_weighted_sum_applies(const rmo_tensor *logits, const rmo_tensor *values);
// Softmax over K of logits / scale and the weighted sum of values: r B×N×D and the map a
// B×N×K×D, as new tensors in *r and *a; without `map`, where no gradient is recorded, the
// map is not written and *a is null.
bool rmo_softmax_weighted_sum(const rmo_tensor *logits, const rmo_tensor *values, double scale,
                              bool map, rmo_tensor **r, rmo_tensor **a);
// Whether relative_features's kernel takes these inputs (false also where a check threw).
bool rmo_relative_applies(const rmo_tensor *q, const rmo_tensor *k, const rmo_tensor *v,
                          const rmo_tensor *idx, const rmo_tensor *pos);
// q − K[idx] + pos and V[idx] + pos, as new tensors in *qk and *vp.
bool rmo_relative_features(const rmo_tensor *q, const rmo_tensor *k, const rmo_tensor *v,
                           const rmo_tensor *idx, const rmo_tensor *pos, rmo_tensor **qk,
                           rmo_tensor **vp);
// Whether rmo_bias_act takes the product of x with the bias b (false also where a check
// threw).
bool rmo_bias_act_applies(const rmo_tensor *x, const rmo_tensor *b);
// y += b over the rows of the contiguous 2-D y, then ReLU where relu, in place.
bool rmo_bias_act(rmo_tensor *y, const rmo_tensor *b, bool relu);
// Whether rmo_offsets takes these inputs (false also where a check threw).
bool rmo_offsets_applies(const rmo_tensor *q, const rmo_tensor *p, const rmo_tensor *idx);
// p[idx] - q (q - p[idx] where query_first), B×N×K×3 in bf16 or float32, as a new tensor
// in *out.
bool rmo_offsets(const rmo_tensor *q, const rmo_tensor *p, const rmo_tensor *idx, bool bf16,
                 bool query_first, rmo_tensor **out);
// An int8 Linear: its weight quantized per output channel and packed, with its float bias,
// by libtorch's quantized engine (FBGEMM or oneDNN).
typedef struct rmo_int8_linear rmo_int8_linear;
// Packs the float weight `w` (c_out × c_in) and the bias `b` (c_out, or null); null with
// the reason in rmo_last_error where it fails.
rmo_int8_linear *rmo_int8_prepack(const rmo_tensor *w, const rmo_tensor *b);
// x · wᵀ + b (then ReLU where relu) for float32 rows `x` (… × c_in), with `x` quantized per
// call (dynamic quantization), as a new float32 tensor in *out.
bool rmo_int8_linear_forward(const rmo_int8_linear *l, const rmo_tensor *x, bool relu,
                             rmo_tensor **out);
void rmo_int8_free(rmo_int8_linear *l);
// body(ctx, begin, end) over [0, n) on libtorch's intra-op pool, at least `grain` items per
// call: work outside libtorch's ops (the neighbour search) runs on the pool's own threads
// rather than on threads of its own, which the pool's spinning threads would compete with.
typedef void (*rmo_range_fn)(void *ctx, int64_t begin, int64_t end);
bool rmo_parallel_for(int64_t n, int64_t grain, rmo_range_fn body, void *ctx);
// The version counter of a tensor's data (-1 where it cannot be read).
int64_t rmo_version(const rmo_tensor *t);
// Whether autograd records operations on this thread.
bool rmo_grad_enabled(void);
// The kernels' path now: "avx512_bf16" (AVX-512 with bf16 conversions, chosen where the
// CPU has them) or "portable".
const char *rmo_kernel_path(void);
// Switches the kernels to the path `name`; false where this CPU or build lacks it.
bool rmo_set_kernel_path(const char *name);
const char *rmo_last_error(void);

#ifdef __cplusplus
}
#endif
