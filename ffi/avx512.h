// The AVX-512 path of ops.cpp's kernels, for CPUs with AVX512-BF16 (bf16 conversions in
// one instruction, `vcvtneps2bf16`): chosen at run time (`rmo_kernel_path`), so that one
// binary runs everywhere. Included by ops.cpp only.
//
// The softmax's block is walked 16 channels at a time with every neighbour's logit of
// those channels held in registers: the max, the exponentials, their sum, the weights and
// the weighted sum are one pass over the block's K×16 inputs, where the portable path
// makes four passes through a K×D scratch buffer. Arithmetic is float32 throughout, as
// the portable path's; results differ from it in the last bits (fused multiply-adds, and
// the bf16 instruction flushes inputs below 2^-126 to zero, which only the tiniest softmax
// weights ever reach).
#pragma once

#if defined(__x86_64__) && defined(__GNUC__)
#define RMO_HAVE_AVX512_PATH 1

#include <c10/util/BFloat16.h>
#include <immintrin.h>

#include <cstdint>

#define RMO_AVX512 __attribute__((target("avx512f,avx512bw,avx512vl,avx512bf16")))

namespace rmo_avx512 {

// The largest K the register path takes; larger neighbourhoods use the portable path.
constexpr int64_t kMaxNeighbours = 64;

// Whether this CPU runs the path: AVX-512 F, BW, VL and BF16.
inline bool supported() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
         __builtin_cpu_supports("avx512vl") && __builtin_cpu_supports("avx512bf16");
}

// The first `n` (at most 16) lanes.
RMO_AVX512 inline __mmask16 lanes(int64_t n) {
  return n >= 16 ? static_cast<__mmask16>(0xFFFF) : static_cast<__mmask16>((1u << n) - 1u);
}

// Masked loads and stores only for a row's last, partial chunk: a masked store ran the
// bias kernel at two thirds of the portable loop's speed on an AMD EPYC.
constexpr __mmask16 kAll = 0xFFFF;

RMO_AVX512 inline __m512 load16(const float *p, __mmask16 m) {
  return m == kAll ? _mm512_loadu_ps(p) : _mm512_maskz_loadu_ps(m, p);
}
RMO_AVX512 inline __m512 load16(const c10::BFloat16 *p, __mmask16 m) {
  const __m256i h = m == kAll ? _mm256_loadu_si256(reinterpret_cast<const __m256i *>(p))
                              : _mm256_maskz_loadu_epi16(m, p);
  return _mm512_castsi512_ps(_mm512_slli_epi32(_mm512_cvtepu16_epi32(h), 16));
}
RMO_AVX512 inline void store16(float *p, __m512 x, __mmask16 m) {
  if (m == kAll)
    _mm512_storeu_ps(p, x);
  else
    _mm512_mask_storeu_ps(p, m, x);
}
RMO_AVX512 inline void store16(c10::BFloat16 *p, __m512 x, __mmask16 m) {
  const __m256bh h = _mm512_cvtneps_pbh(x);
  __m256i bits;
  __builtin_memcpy(&bits, &h, sizeof bits);
  if (m == kAll)
    _mm256_storeu_si256(reinterpret_cast<__m256i *>(p), bits);
  else
    _mm256_mask_storeu_epi16(p, m, bits);
}

// exp(x) for x <= 0, as ops.cpp's exp_nonpositive: x = n ln2 + r, exp(r) by its Taylor
// series to r^7, and 2^n by `scalef`.
RMO_AVX512 inline __m512 exp_nonpositive(__m512 x) {
  x = _mm512_max_ps(x, _mm512_set1_ps(-87.0f));
  const __m512 n = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.4426950408889634f)),
                                        _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693145751953125f), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(1.4286068203094172e-06f), r);
  __m512 p = _mm512_set1_ps(1.0f / 5040.0f);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 720.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 120.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 24.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 6.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(0.5f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  return _mm512_scalef_ps(p, n);
}

// One query's K×D block of ops.cpp's forward_block (K <= kMaxNeighbours): the weights
// into A where A is not null, the weighted sum into R.
template <typename T>
RMO_AVX512 void forward_block(const T *__restrict__ L, const T *__restrict__ V, T *__restrict__ A,
                              T *__restrict__ R, int64_t K, int64_t D, float scale) {
  __m512 e[kMaxNeighbours];
  const __m512 s = _mm512_set1_ps(scale);
  for (int64_t d = 0; d < D; d += 16) {
    const __mmask16 m = lanes(D - d);
    __m512 mx = load16(L + d, m);
    for (int64_t k = 1; k < K; ++k) mx = _mm512_max_ps(mx, load16(L + k * D + d, m));
    __m512 sum = _mm512_setzero_ps();
    for (int64_t k = 0; k < K; ++k) {
      e[k] = exp_nonpositive(_mm512_mul_ps(s, _mm512_sub_ps(load16(L + k * D + d, m), mx)));
      sum = _mm512_add_ps(sum, e[k]);
    }
    // Masked-off lanes hold exp(0) = 1 in every e[k], so their sum is K, never zero.
    const __m512 inv = _mm512_div_ps(_mm512_set1_ps(1.0f), sum);
    __m512 acc = _mm512_setzero_ps();
    for (int64_t k = 0; k < K; ++k) {
      const __m512 a = _mm512_mul_ps(e[k], inv);
      if (A) store16(A + k * D + d, a, m);
      acc = _mm512_fmadd_ps(a, load16(V + k * D + d, m), acc);
    }
    store16(R + d, acc, m);
  }
}

// ops.cpp's relative_block: (q - K[j]) + pos and V[j] + pos for one query's K neighbours.
template <typename T>
RMO_AVX512 void relative_block(const T *__restrict__ q, const T *__restrict__ Kf,
                               const T *__restrict__ Vf, const int64_t *__restrict__ j,
                               const T *__restrict__ P, T *__restrict__ QK, T *__restrict__ VP,
                               int64_t K, int64_t D) {
  for (int64_t k = 0; k < K; ++k) {
    const T *kr = Kf + j[k] * D, *vr = Vf + j[k] * D;
    for (int64_t d = 0; d < D; d += 16) {
      const __mmask16 m = lanes(D - d);
      const __m512 p = load16(P + k * D + d, m);
      store16(QK + k * D + d, _mm512_add_ps(_mm512_sub_ps(load16(q + d, m), load16(kr + d, m)), p), m);
      store16(VP + k * D + d, _mm512_add_ps(load16(vr + d, m), p), m);
    }
  }
}

// ops.cpp's bias_act_rows: y += b over `rows` rows of C, then ReLU where RELU (NaNs pass,
// as max(0, NaN) keeps its second operand).
template <typename T, bool RELU>
RMO_AVX512 void bias_act_rows(T *__restrict__ y, const T *__restrict__ b, int64_t rows, int64_t C) {
  for (int64_t i = 0; i < rows; ++i)
    for (int64_t c = 0; c < C; c += 16) {
      const __mmask16 m = lanes(C - c);
      __m512 v = _mm512_add_ps(load16(y + i * C + c, m), load16(b + c, m));
      if (RELU) v = _mm512_max_ps(_mm512_setzero_ps(), v);
      store16(y + i * C + c, v, m);
    }
}

}  // namespace rmo_avx512

#endif
