// Fused CPU kernels for the point attention, and the tensor facts tch does not expose.
//
// The attention ends in softmax over the K neighbours of each query, channel by channel,
// then the sum over the neighbours of the weights times the values:
//   a[k, d] = softmax_k(scale * L[k, d]),   r[d] = sum_k a[k, d] * V[k, d]
// for every query of a B×N×K×D block. Written as libtorch ops, that is a scaling, the
// softmax, a product and a sum, each a pass over B×N×K×D tensors in memory, with as many
// again in the backward pass. Here each query's K×D block (32 KiB at the paper's size) is
// read once and stays in cache: forward reads L and V and writes a and r; backward reads
// a, V and the incoming gradients and writes the gradients of L and V.
//
// Before it, the inputs of each neighbour: q - K[idx] + pos (to the logits' MLP) and
// V[idx] + pos (the values), where libtorch's ops would first write the gathered K and V
// as B×N×K×D tensors of their own; here the rows are read where they lie.
//
// Float32 and bf16 (computed in float32, rounded once on output), CPU only; the Rust side
// uses libtorch's ops elsewhere, and while tracing, so that exported graphs are plain ops.

#include <ATen/ATen.h>
#include <ATen/core/dispatch/Dispatcher.h>
#include <ATen/Parallel.h>
#include <ATen/record_function.h>
#include <c10/util/BFloat16.h>
#include <torch/csrc/autograd/custom_function.h>
#include <torch/csrc/jit/frontend/tracer.h>

#include "avx512.h"
#include "guard.h"
#include "ops.h"

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <cstring>
#include <exception>
#include <string>
#include <tuple>
#include <type_traits>
#include <vector>

// AVX-512, AVX2 and baseline versions of each kernel on x86-64, picked when the library
// loads, so that one binary runs on any x86-64 machine.
#if defined(__x86_64__) && defined(__GNUC__)
#define RMO_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define RMO_CLONES
#endif

namespace {

// The kernels' path: the AVX-512 one where the CPU has AVX512-BF16, else the portable
// one (itself cloned for AVX-512, AVX2 and baseline x86-64 above). Tests switch it.
enum class Path { Portable, Avx512Bf16 };

bool avx512_supported() {
#ifdef RMO_HAVE_AVX512_PATH
  static const bool yes = rmo_avx512::supported();
  return yes;
#else
  return false;
#endif
}

std::atomic<Path> &path() {
  static std::atomic<Path> p{avx512_supported() ? Path::Avx512Bf16 : Path::Portable};
  return p;
}

inline float load(float x) { return x; }
// bf16 is float32's upper half. Both conversions are branch-free, unlike c10::BFloat16's,
// so that the loops vectorise; the rounding is to nearest even, as c10's, for every value
// but NaNs with the largest payloads (not produced by arithmetic, which makes 0x7FC00000).
inline float load(c10::BFloat16 x) {
  const uint32_t bits = static_cast<uint32_t>(x.x) << 16;
  float f;
  std::memcpy(&f, &bits, sizeof f);
  return f;
}
template <typename T>
inline T store(float x);
template <>
inline float store<float>(float x) {
  return x;
}
template <>
inline c10::BFloat16 store<c10::BFloat16>(float x) {
  uint32_t bits;
  std::memcpy(&bits, &x, sizeof bits);
  bits += 0x7FFFu + ((bits >> 16) & 1u);
  return c10::BFloat16(static_cast<uint16_t>(bits >> 16), c10::BFloat16::from_bits());
}

// exp(x) for x <= 0 (softmax arguments after the max is subtracted): x = n ln2 + r with
// |r| <= ln2/2, exp(r) by its Taylor series to r^7 (truncation below 6e-9 relative), and
// 2^n built in the exponent bits. Branch-free, so that the loops below vectorise (given
// -fno-trapping-math, which build.rs sets: without it GCC keeps the clamp a branch).
inline float exp_nonpositive(float x) {
  x = std::max(x, -87.0f);  // exp(-87) ~ 1.6e-38: still a normal float, and 0 next to 1
  const float magic = 12582912.0f;  // 1.5 * 2^23: adding it rounds to an integer
  const float n = (x * 1.4426950408889634f + magic) - magic;
  const float r = (x - n * 0.693145751953125f) - n * 1.4286068203094172e-06f;
  float p = 1.0f / 5040.0f;
  p = p * r + 1.0f / 720.0f;
  p = p * r + 1.0f / 120.0f;
  p = p * r + 1.0f / 24.0f;
  p = p * r + 1.0f / 6.0f;
  p = p * r + 0.5f;
  p = p * r + 1.0f;
  p = p * r + 1.0f;
  const int32_t bits = (static_cast<int32_t>(n) + 127) << 23;
  float two_n;
  std::memcpy(&two_n, &bits, sizeof two_n);
  return p * two_n;
}

// One query's K×D block. `e` is a K×D scratch, `m`, `s` D-long ones.
template <typename T>
RMO_CLONES void forward_block(const T *__restrict__ L, const T *__restrict__ V, T *__restrict__ A,
                              T *__restrict__ R, int64_t K, int64_t D, float scale,
                              float *__restrict__ e, float *__restrict__ m, float *__restrict__ s) {
  for (int64_t d = 0; d < D; ++d) m[d] = load(L[d]);
  for (int64_t k = 1; k < K; ++k)
    for (int64_t d = 0; d < D; ++d) m[d] = std::max(m[d], load(L[k * D + d]));
  for (int64_t d = 0; d < D; ++d) s[d] = 0.0f;
  for (int64_t k = 0; k < K; ++k)
    for (int64_t d = 0; d < D; ++d) {
      const float x = exp_nonpositive(scale * (load(L[k * D + d]) - m[d]));
      e[k * D + d] = x;
      s[d] += x;
    }
  for (int64_t d = 0; d < D; ++d) {
    s[d] = 1.0f / s[d];
    m[d] = 0.0f;  // now the weighted sum
  }
  for (int64_t k = 0; k < K; ++k)
    for (int64_t d = 0; d < D; ++d) {
      const float a = e[k * D + d] * s[d];
      if (A) A[k * D + d] = store<T>(a);
      m[d] += a * load(V[k * D + d]);
    }
  for (int64_t d = 0; d < D; ++d) R[d] = store<T>(m[d]);
}

// The gradients of one block: with t = g V + gA, dL = scale a (t - sum_k a t), dV = a g.
// `g` is the gradient of r (zeros where r had none); `GA` that of a, read only when
// `WITH_GA` (the map is rarely part of a loss).
template <typename T, bool WITH_GA>
RMO_CLONES void backward_block(const T *__restrict__ A, const T *__restrict__ V,
                               const float *__restrict__ g, const T *__restrict__ GA,
                               T *__restrict__ GL, T *__restrict__ GV, int64_t K, int64_t D,
                               float scale, float *__restrict__ t, float *__restrict__ c) {
  for (int64_t d = 0; d < D; ++d) c[d] = 0.0f;
  for (int64_t k = 0; k < K; ++k)
    for (int64_t d = 0; d < D; ++d) {
      float x = g[d] * load(V[k * D + d]);
      if (WITH_GA) x += load(GA[k * D + d]);
      t[k * D + d] = x;
      c[d] += load(A[k * D + d]) * x;
    }
  for (int64_t k = 0; k < K; ++k)
    for (int64_t d = 0; d < D; ++d) {
      const float a = load(A[k * D + d]);
      GL[k * D + d] = store<T>(scale * a * (t[k * D + d] - c[d]));
      GV[k * D + d] = store<T>(a * g[d]);
    }
}

// The relative features of one query: its K neighbours' rows `j` of `Kf` and `Vf` (D
// wide), in the order of libtorch's ops: (q - k) + pos, and v + pos.
template <typename T>
RMO_CLONES void relative_block(const T *__restrict__ q, const T *__restrict__ Kf,
                               const T *__restrict__ Vf, const int64_t *__restrict__ j,
                               const T *__restrict__ P, T *__restrict__ QK, T *__restrict__ VP,
                               int64_t K, int64_t D) {
  for (int64_t k = 0; k < K; ++k) {
    const T *kr = Kf + j[k] * D, *vr = Vf + j[k] * D;
    for (int64_t d = 0; d < D; ++d) {
      const float p = load(P[k * D + d]);
      QK[k * D + d] = store<T>((load(q[d]) - load(kr[d])) + p);
      VP[k * D + d] = store<T>(load(vr[d]) + p);
    }
  }
}

// y[i, c] = y[i, c] + b[c] over rows of C, then max(·, 0) where RELU: the bias and ReLU
// of a product, in one pass over its output rather than libtorch's two (addmm copies the
// bias into the output before the product, and the ReLU reads and writes it again after).
// NaNs pass through the ReLU, as libtorch's.
template <typename T, bool RELU>
RMO_CLONES void bias_act_rows(T *__restrict__ y, const T *__restrict__ b, int64_t rows, int64_t C) {
  for (int64_t i = 0; i < rows; ++i)
    for (int64_t c = 0; c < C; ++c) {
      float v = load(y[i * C + c]) + load(b[c]);
      if (RELU) v = v < 0.0f ? 0.0f : v;
      y[i * C + c] = store<T>(v);
    }
}

// The offsets between one query and its K neighbours' positions (3 wide), in the output's
// dtype: p[j] - q, or q - p[j] where QUERY_FIRST, each difference rounded once, as
// libtorch's float32 subtraction then a cast would. False where an index is outside the
// M points (libtorch's gather would raise).
template <typename T, bool QUERY_FIRST>
RMO_CLONES bool offsets_row(const float *__restrict__ q, const float *__restrict__ p,
                            const int64_t *__restrict__ j, T *__restrict__ out, int64_t K,
                            int64_t M) {
  for (int64_t k = 0; k < K; ++k) {
    if (j[k] < 0 || j[k] >= M) return false;
    const float *r = p + j[k] * 3;
    for (int64_t c = 0; c < 3; ++c)
      out[k * 3 + c] = store<T>(QUERY_FIRST ? q[c] - r[c] : r[c] - q[c]);
  }
  return true;
}

// Rows of K×D blocks per parallel task: a few hundred KiB of work each.
int64_t grain(int64_t K, int64_t D) { return std::max<int64_t>(1, 65536 / std::max<int64_t>(1, K * D)); }

template <typename T>
void forward_typed(const at::Tensor &L, const at::Tensor &V, at::Tensor &A, at::Tensor &R,
                   float scale) {
  const int64_t K = L.size(2), D = L.size(3), rows = L.size(0) * L.size(1);
  const T *l = L.data_ptr<T>(), *v = V.data_ptr<T>();
  T *a = A.defined() ? A.data_ptr<T>() : nullptr, *r = R.data_ptr<T>();
  // Row i's block of the map, or none where the map is not written.
  const auto map_at = [&](int64_t i) { return a ? a + i * K * D : nullptr; };
#ifdef RMO_HAVE_AVX512_PATH
  // bf16 only: in float32 its strided walk (16 rows of each block at once) ran slower than
  // the portable kernel once the blocks no longer fit the cache (an int8 stream frame's
  // float32 softmax at the paper's size: 12.5–13.0 against 9.0–10.2 ms, 2 threads, on a
  // 2-core AMD EPYC).
  if (std::is_same_v<T, c10::BFloat16> && path().load() == Path::Avx512Bf16 &&
      K <= rmo_avx512::kMaxNeighbours) {
    at::parallel_for(0, rows, grain(K, D), [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i)
        rmo_avx512::forward_block<T>(l + i * K * D, v + i * K * D, map_at(i), r + i * D, K, D,
                                     scale);
    });
    return;
  }
#endif
  at::parallel_for(0, rows, grain(K, D), [&](int64_t begin, int64_t end) {
    std::vector<float> e(K * D), m(D), s(D);
    for (int64_t i = begin; i < end; ++i)
      forward_block<T>(l + i * K * D, v + i * K * D, map_at(i), r + i * D, K, D, scale,
                       e.data(), m.data(), s.data());
  });
}

template <typename T>
void backward_typed(const at::Tensor &A, const at::Tensor &V, const at::Tensor &G,
                    const at::Tensor &GA, at::Tensor &GL, at::Tensor &GV, float scale) {
  const int64_t K = A.size(2), D = A.size(3), rows = A.size(0) * A.size(1);
  const T *a = A.data_ptr<T>(), *v = V.data_ptr<T>();
  const T *g = G.defined() ? G.data_ptr<T>() : nullptr;
  const T *ga = GA.defined() ? GA.data_ptr<T>() : nullptr;
  T *gl = GL.data_ptr<T>(), *gv = GV.data_ptr<T>();
  at::parallel_for(0, rows, grain(K, D), [&](int64_t begin, int64_t end) {
    std::vector<float> t(K * D), gr(D, 0.0f), c(D);
    for (int64_t i = begin; i < end; ++i) {
      if (g)
        for (int64_t d = 0; d < D; ++d) gr[d] = load(g[i * D + d]);
      const int64_t at = i * K * D;
      if (ga)
        backward_block<T, true>(a + at, v + at, gr.data(), ga + at, gl + at, gv + at, K, D, scale,
                                t.data(), c.data());
      else
        backward_block<T, false>(a + at, v + at, gr.data(), nullptr, gl + at, gv + at, K, D,
                                 scale, t.data(), c.data());
    }
  });
}

template <typename T>
void relative_typed(const at::Tensor &Q, const at::Tensor &Kf, const at::Tensor &Vf,
                    const at::Tensor &idx, const at::Tensor &P, at::Tensor &QK, at::Tensor &VP) {
  const int64_t N = P.size(1), K = P.size(2), D = P.size(3), M = Kf.size(1);
  const int64_t rows = P.size(0) * N;
  const T *q = Q.data_ptr<T>(), *kf = Kf.data_ptr<T>(), *vf = Vf.data_ptr<T>(),
          *p = P.data_ptr<T>();
  const int64_t *j = idx.data_ptr<int64_t>();
  T *qk = QK.data_ptr<T>(), *vp = VP.data_ptr<T>();
  [[maybe_unused]] const bool simd = path().load() == Path::Avx512Bf16;
  at::parallel_for(0, rows, grain(K, D), [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) {
      const int64_t batch = i / N;
#ifdef RMO_HAVE_AVX512_PATH
      if (simd) {
        rmo_avx512::relative_block<T>(q + i * D, kf + batch * M * D, vf + batch * M * D, j + i * K,
                                      p + i * K * D, qk + i * K * D, vp + i * K * D, K, D);
        continue;
      }
#endif
      relative_block<T>(q + i * D, kf + batch * M * D, vf + batch * M * D, j + i * K,
                        p + i * K * D, qk + i * K * D, vp + i * K * D, K, D);
    }
  });
}

template <typename T>
void bias_act_typed(at::Tensor &Y, const at::Tensor &b, bool relu) {
  const int64_t C = Y.size(1), rows = Y.size(0);
  T *y = Y.data_ptr<T>();
  const T *bias = b.data_ptr<T>();
  [[maybe_unused]] const bool simd = path().load() == Path::Avx512Bf16;
  at::parallel_for(0, rows, std::max<int64_t>(1, 65536 / std::max<int64_t>(1, C)),
                   [&](int64_t begin, int64_t end) {
                     T *at = y + begin * C;
#ifdef RMO_HAVE_AVX512_PATH
                     if (simd) {
                       if (relu)
                         rmo_avx512::bias_act_rows<T, true>(at, bias, end - begin, C);
                       else
                         rmo_avx512::bias_act_rows<T, false>(at, bias, end - begin, C);
                       return;
                     }
#endif
                     if (relu)
                       bias_act_rows<T, true>(at, bias, end - begin, C);
                     else
                       bias_act_rows<T, false>(at, bias, end - begin, C);
                   });
}

template <typename T, bool QUERY_FIRST>
void offsets_typed(const at::Tensor &Q, const at::Tensor &P, const at::Tensor &idx, at::Tensor &O) {
  const int64_t N = idx.size(1), K = idx.size(2), M = P.size(1), rows = idx.size(0) * N;
  const float *q = Q.data_ptr<float>(), *p = P.data_ptr<float>();
  const int64_t *j = idx.data_ptr<int64_t>();
  T *o = O.data_ptr<T>();
  std::atomic<bool> inside{true};
  at::parallel_for(0, rows, grain(K, 3), [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i)
      if (!offsets_row<T, QUERY_FIRST>(q + i * 3, p + (i / N) * M * 3, j + i * K, o + i * K * 3, K, M))
        inside = false;
  });
  TORCH_CHECK(inside.load(), "neighbour offsets: an index outside the ", M, " points");
}

// (q - K[idx] + pos, V[idx] + pos) of contiguous inputs.
std::pair<at::Tensor, at::Tensor> relative_forward(const at::Tensor &Q, const at::Tensor &Kf,
                                                   const at::Tensor &Vf, const at::Tensor &idx,
                                                   const at::Tensor &P) {
  RECORD_FUNCTION("radarmoseve::relative_features", std::vector<c10::IValue>({Q, Kf, Vf, P}));
  at::Tensor QK = at::empty_like(P), VP = at::empty_like(P);
  if (P.scalar_type() == at::kFloat)
    relative_typed<float>(Q, Kf, Vf, idx, P, QK, VP);
  else
    relative_typed<c10::BFloat16>(Q, Kf, Vf, idx, P, QK, VP);
  return {QK, VP};
}

// The gradients of (qk, vp) with respect to q, K, V and pos: sums over the neighbours and
// index_add over the rows each neighbour was read from, with libtorch's ops.
struct RelativeFeatures : public torch::autograd::Function<RelativeFeatures> {
  static torch::autograd::variable_list forward(torch::autograd::AutogradContext *ctx,
                                                const at::Tensor &Q, const at::Tensor &Kf,
                                                const at::Tensor &Vf, const at::Tensor &idx,
                                                const at::Tensor &P) {
    auto [QK, VP] = relative_forward(Q, Kf, Vf, idx, P);
    ctx->set_materialize_grads(false);
    ctx->save_for_backward({idx});
    ctx->saved_data["rows"] = Kf.size(1);
    return {QK, VP};
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext *ctx,
                                                 torch::autograd::variable_list grads) {
    const at::Tensor idx = ctx->get_saved_variables()[0];
    const int64_t M = ctx->saved_data["rows"].toInt();
    const at::Tensor &G1 = grads[0], &G2 = grads[1];
    if (!G1.defined() && !G2.defined()) return {{}, {}, {}, {}, {}};
    const at::Tensor &any = G1.defined() ? G1 : G2;
    const int64_t B = any.size(0), D = any.size(3);
    // Row b·M + idx of the flattened B·M rows.
    const at::Tensor flat =
        (idx + at::arange(B, idx.options()).view({B, 1, 1}) * M).reshape({-1});
    const auto scatter = [&](const at::Tensor &g, double alpha) {
      return at::zeros({B * M, D}, g.options())
          .index_add_(0, flat, g.reshape({-1, D}), alpha)
          .view({B, M, D});
    };
    at::Tensor gq, gk, gv, gp;
    if (G1.defined()) {
      gq = G1.sum(2);
      gk = scatter(G1, -1.0);
    }
    if (G2.defined()) gv = scatter(G2, 1.0);
    gp = G1.defined() && G2.defined() ? G1 + G2 : any;
    return {gq, gk, gv, at::Tensor(), gp};
  }
};

// (r, a) of contiguous L, V of one dtype; without `map`, a is left undefined and not
// written.
std::pair<at::Tensor, at::Tensor> fused_forward(const at::Tensor &L, const at::Tensor &V,
                                                double scale, bool map = true) {
  RECORD_FUNCTION("radarmoseve::softmax_weighted_sum", std::vector<c10::IValue>({L, V}));
  at::Tensor A = map ? at::empty_like(L) : at::Tensor();
  at::Tensor R = at::empty({L.size(0), L.size(1), L.size(3)}, L.options());
  if (L.scalar_type() == at::kFloat)
    forward_typed<float>(L, V, A, R, static_cast<float>(scale));
  else
    forward_typed<c10::BFloat16>(L, V, A, R, static_cast<float>(scale));
  return {R, A};
}

struct SoftmaxWeightedSum : public torch::autograd::Function<SoftmaxWeightedSum> {
  static torch::autograd::variable_list forward(torch::autograd::AutogradContext *ctx,
                                                const at::Tensor &L, const at::Tensor &V,
                                                double scale) {
    auto [R, A] = fused_forward(L, V, scale);
    // An output without a gradient (usually the map) stays undefined in backward rather
    // than arriving as a B×N×K×D tensor of zeros.
    ctx->set_materialize_grads(false);
    ctx->save_for_backward({A, V});
    ctx->saved_data["scale"] = scale;
    return {R, A};
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext *ctx,
                                                 torch::autograd::variable_list grads) {
    RECORD_FUNCTION("radarmoseve::softmax_weighted_sum_backward", std::vector<c10::IValue>());
    const auto saved = ctx->get_saved_variables();
    const at::Tensor &A = saved[0], &V = saved[1];
    const float scale = static_cast<float>(ctx->saved_data["scale"].toDouble());
    const at::Tensor G = grads[0].defined() ? grads[0].contiguous() : at::Tensor();
    const at::Tensor GA = grads[1].defined() ? grads[1].contiguous() : at::Tensor();
    at::Tensor GL = at::empty_like(A), GV = at::empty_like(A);
    if (A.scalar_type() == at::kFloat)
      backward_typed<float>(A, V, G, GA, GL, GV, scale);
    else
      backward_typed<c10::BFloat16>(A, V, G, GA, GL, GV, scale);
    return {GL, GV, at::Tensor()};
  }
};

}  // namespace

// Runs `compute` (a pair of new tensors) and hands the pair over to the caller through
// `x` and `y`; false, with the reason in rmo_last_error, where it threw.
template <typename F>
static bool hand_over(F compute, rmo_tensor **x, rmo_tensor **y) {
  return rm::guarded(false, [&] {
    auto [X, Y] = compute();
    *x = new at::Tensor(std::move(X));
    *y = new at::Tensor(std::move(Y));
    return true;
  });
}

// Whether the fused kernel takes these inputs: B×N×K×D CPU tensors of one dtype (float32
// or bf16), and no trace is being recorded; false also where a check threw.
extern "C" bool rmo_softmax_weighted_sum_applies(const rmo_tensor *L, const rmo_tensor *V) {
  return rm::guarded(false, [&] {
    return !torch::jit::tracer::isTracing() && L->dim() == 4 && L->sizes() == V->sizes() &&
           L->device().is_cpu() && V->device().is_cpu() && L->scalar_type() == V->scalar_type() &&
           (L->scalar_type() == at::kFloat || L->scalar_type() == at::kBFloat16);
  });
}

// (r B×N×D, a B×N×K×D) into *r and *a (new tensors), with autograd where grad mode is on
// and an input requires grad. Returns false with the reason in rmo_last_error.
extern "C" bool rmo_softmax_weighted_sum(const rmo_tensor *L, const rmo_tensor *V, double scale,
                                         bool map, rmo_tensor **r, rmo_tensor **a) {
  return rm::guarded(false, [&] {
    const at::Tensor l = L->contiguous(), v = V->contiguous();
    at::Tensor R, A;
    if (at::GradMode::is_enabled() && (l.requires_grad() || v.requires_grad())) {
      // Backward needs the map: made whether asked for or not.
      auto out = SoftmaxWeightedSum::apply(l, v, scale);
      R = out[0];
      A = out[1];
    } else {
      std::tie(R, A) = fused_forward(l, v, scale, map);
    }
    *r = new at::Tensor(std::move(R));
    *a = A.defined() ? new at::Tensor(std::move(A)) : nullptr;
    return true;
  });
}

// The checks of rmo_relative_applies, which may throw (an undefined tensor, say).
static bool relative_applies(const rmo_tensor *Q, const rmo_tensor *Kf, const rmo_tensor *Vf,
                             const rmo_tensor *idx, const rmo_tensor *P) {
  if (torch::jit::tracer::isTracing() || P->dim() != 4 || Q->dim() != 3 || Kf->dim() != 3 ||
      idx->dim() != 3 || idx->scalar_type() != at::kLong)
    return false;
  const auto t = P->scalar_type();
  for (const rmo_tensor *x : {Q, Kf, Vf, idx, P})
    if (!x->device().is_cpu()) return false;
  if (t != at::kFloat && t != at::kBFloat16) return false;
  if (Q->scalar_type() != t || Kf->scalar_type() != t || Vf->scalar_type() != t) return false;
  const int64_t B = P->size(0), N = P->size(1), K = P->size(2), D = P->size(3);
  if (Q->sizes() != at::IntArrayRef({B, N, D}) || Kf->sizes() != Vf->sizes() ||
      Kf->size(0) != B || Kf->size(2) != D || idx->sizes() != at::IntArrayRef({B, N, K}))
    return false;
  // An index outside the rows would read other memory: libtorch's gather raises instead.
  return idx->numel() == 0 ||
         (idx->min().item<int64_t>() >= 0 && idx->max().item<int64_t>() < Kf->size(1));
}

// Whether the relative-features kernel takes these inputs: q B×N×D, K and V B×M×D, idx
// B×N×K int64 within M, pos B×N×K×D, on the CPU in one dtype (float32 or bf16), and no
// trace is being recorded; false also where a check threw (libtorch's ops then run and
// raise their own error).
extern "C" bool rmo_relative_applies(const rmo_tensor *Q, const rmo_tensor *Kf,
                                     const rmo_tensor *Vf, const rmo_tensor *idx,
                                     const rmo_tensor *P) {
  return rm::guarded(false, [&] { return relative_applies(Q, Kf, Vf, idx, P); });
}

// (q - K[idx] + pos, V[idx] + pos) into *qk and *vp (new tensors), with autograd where
// grad mode is on and an input requires grad. Returns false with the reason in
// rmo_last_error.
extern "C" bool rmo_relative_features(const rmo_tensor *Q, const rmo_tensor *Kf,
                                      const rmo_tensor *Vf, const rmo_tensor *idx,
                                      const rmo_tensor *P, rmo_tensor **qk, rmo_tensor **vp) {
  return hand_over(
      [&]() -> std::pair<at::Tensor, at::Tensor> {
        const at::Tensor q = Q->contiguous(), kf = Kf->contiguous(), vf = Vf->contiguous(),
                         j = idx->contiguous(), p = P->contiguous();
        if (at::GradMode::is_enabled() &&
            (q.requires_grad() || kf.requires_grad() || vf.requires_grad() || p.requires_grad())) {
          auto out = RelativeFeatures::apply(q, kf, vf, j, p);
          return {out[0], out[1]};
        }
        return relative_forward(q, kf, vf, j, p);
      },
      qk, vp);
}

// Whether the bias kernel takes a product of `x` with bias `b`: both on the CPU in one
// dtype (float32 or bf16), `b` one-dimensional, no gradient recorded for either, and no
// trace being recorded (so that exported graphs are plain ops).
extern "C" bool rmo_bias_act_applies(const rmo_tensor *x, const rmo_tensor *b) {
  return rm::guarded(false, [&] {
    const auto t = x->scalar_type();
    return !torch::jit::tracer::isTracing() && x->device().is_cpu() && b->device().is_cpu() &&
           b->dim() == 1 && b->scalar_type() == t && (t == at::kFloat || t == at::kBFloat16) &&
           !(at::GradMode::is_enabled() && (x->requires_grad() || b->requires_grad()));
  });
}

// y += b over the rows of the contiguous 2-D `y`, then ReLU where `relu`, in place.
extern "C" bool rmo_bias_act(rmo_tensor *y, const rmo_tensor *b, bool relu) {
  return rm::guarded(false, [&] {
    RECORD_FUNCTION(relu ? "radarmoseve::bias_relu" : "radarmoseve::bias",
                    std::vector<c10::IValue>({*y, *b}));
    TORCH_CHECK(y->dim() == 2 && y->is_contiguous() && y->size(1) == b->size(0) &&
                    y->scalar_type() == b->scalar_type(),
                "bias kernel: a contiguous rows×C output and a C-long bias of its dtype");
    const at::Tensor bias = b->contiguous();
    if (y->scalar_type() == at::kFloat)
      bias_act_typed<float>(*y, bias, relu);
    else
      bias_act_typed<c10::BFloat16>(*y, bias, relu);
    return true;
  });
}

// Whether rmo_offsets takes these inputs: q B×N×3 and p B×M×3 float32, idx B×N×K int64,
// on the CPU, no gradient recorded for the positions, and no trace being recorded.
extern "C" bool rmo_offsets_applies(const rmo_tensor *Q, const rmo_tensor *P, const rmo_tensor *idx) {
  return rm::guarded(false, [&] {
    if (torch::jit::tracer::isTracing() || Q->dim() != 3 || P->dim() != 3 || idx->dim() != 3)
      return false;
    for (const rmo_tensor *x : {Q, P, idx})
      if (!x->device().is_cpu()) return false;
    return Q->scalar_type() == at::kFloat && P->scalar_type() == at::kFloat &&
           idx->scalar_type() == at::kLong && Q->size(2) == 3 && P->size(2) == 3 &&
           P->size(0) == Q->size(0) && idx->size(0) == Q->size(0) && idx->size(1) == Q->size(1) &&
           !(at::GradMode::is_enabled() && (Q->requires_grad() || P->requires_grad()));
  });
}

// p[idx] - q (q - p[idx] where query_first), B×N×K×3 in bf16 where `bf16`, else float32,
// as a new tensor in *out.
extern "C" bool rmo_offsets(const rmo_tensor *Q, const rmo_tensor *P, const rmo_tensor *idx,
                            bool bf16, bool query_first, rmo_tensor **out) {
  return rm::guarded(false, [&] {
    RECORD_FUNCTION("radarmoseve::neighbour_offsets", std::vector<c10::IValue>({*Q, *P, *idx}));
    const at::Tensor q = Q->contiguous(), p = P->contiguous(), j = idx->contiguous();
    at::Tensor O = at::empty({j.size(0), j.size(1), j.size(2), 3},
                             q.options().dtype(bf16 ? at::kBFloat16 : at::kFloat));
    if (bf16)
      query_first ? offsets_typed<c10::BFloat16, true>(q, p, j, O)
                  : offsets_typed<c10::BFloat16, false>(q, p, j, O);
    else
      query_first ? offsets_typed<float, true>(q, p, j, O) : offsets_typed<float, false>(q, p, j, O);
    *out = new at::Tensor(std::move(O));
    return true;
  });
}

// A packed int8 Linear: the IValue `quantized::linear_prepack` returns (a
// LinearPackedParamsBase), called through the dispatcher so that no quantized header is
// needed; whether its CPU has VNNI decides `reduce_range` (below).
struct rmo_int8_linear {
  c10::IValue packed;
};

// Dynamic quantization's activations: without VNNI, FBGEMM's u8·s8 products sum pairs in
// 16 bits (vpmaddubsw) and saturate, so activations use 7 bits (`reduce_range`), as
// PyTorch's x86 default does; with VNNI they are summed in 32 bits and keep all 8.
static bool reduce_range() {
#if defined(__x86_64__) && defined(__GNUC__)
  static const bool reduce = !(__builtin_cpu_supports("avx512vnni") || __builtin_cpu_supports("avxvnni"));
  return reduce;
#else
  return false;
#endif
}

// Symmetric per-output-channel qint8 (scale = max |w| / 127 of each row), as PyTorch's
// per-channel weight observer makes it, then packed.
extern "C" rmo_int8_linear *rmo_int8_prepack(const rmo_tensor *W, const rmo_tensor *B) {
  return rm::guarded(static_cast<rmo_int8_linear *>(nullptr), [&] {
    at::NoGradGuard no_grad;
    const at::Tensor w = W->to(at::kFloat).contiguous();
    TORCH_CHECK(w.dim() == 2, "int8 Linear: a c_out × c_in weight");
    const at::Tensor scales = (w.abs().amax({1}).clamp_min(1e-12) / 127.0).to(at::kDouble);
    const at::Tensor zeros = at::zeros({w.size(0)}, w.options().dtype(at::kLong));
    const at::Tensor q = at::quantize_per_channel(w, scales, zeros, 0, at::kQInt8);
    static const auto prepack =
        c10::Dispatcher::singleton().findSchemaOrThrow("quantized::linear_prepack", "");
    std::vector<c10::IValue> stack{q, B ? c10::IValue(B->to(at::kFloat).contiguous()) : c10::IValue()};
    prepack.callBoxed(&stack);
    return new rmo_int8_linear{std::move(stack.at(0))};
  });
}

extern "C" bool rmo_int8_linear_forward(const rmo_int8_linear *l, const rmo_tensor *X, bool relu,
                                        rmo_tensor **out) {
  return rm::guarded(false, [&] {
    static const auto linear =
        c10::Dispatcher::singleton().findSchemaOrThrow("quantized::linear_dynamic", "");
    static const auto linear_relu =
        c10::Dispatcher::singleton().findSchemaOrThrow("quantized::linear_relu_dynamic", "");
    TORCH_CHECK(X->scalar_type() == at::kFloat && X->device().is_cpu(),
                "int8 Linear: float32 CPU inputs");
    std::vector<c10::IValue> stack{X->contiguous(), l->packed, reduce_range()};
    (relu ? linear_relu : linear).callBoxed(&stack);
    *out = new at::Tensor(stack.at(0).toTensor());
    return true;
  });
}

extern "C" void rmo_int8_free(rmo_int8_linear *l) { delete l; }

// `body` must not throw (the Rust side catches its panics), so nothing unwinds through the
// pool.
extern "C" bool rmo_parallel_for(int64_t n, int64_t grain, rmo_range_fn body, void *ctx) {
  return rm::guarded(false, [&] {
    at::parallel_for(0, n, std::max<int64_t>(1, grain),
                     [&](int64_t begin, int64_t end) { body(ctx, begin, end); });
    return true;
  });
}

// The version counter of a tensor's data: it changes with every in-place write.
extern "C" int64_t rmo_version(const rmo_tensor *t) {
  return rm::guarded(int64_t{-1}, [&] { return static_cast<int64_t>(t->_version()); });
}

// Whether autograd records operations on this thread.
extern "C" bool rmo_grad_enabled() {
  return rm::guarded(false, [] { return at::GradMode::is_enabled(); });
}

// The kernels' path now: "avx512_bf16" or "portable".
extern "C" const char *rmo_kernel_path() {
  return path().load() == Path::Avx512Bf16 ? "avx512_bf16" : "portable";
}

// Switches the kernels to `name` ("avx512_bf16" or "portable"); false where this CPU or
// build lacks it.
extern "C" bool rmo_set_kernel_path(const char *name) {
  const std::string n(name);
  if (n == "portable") {
    path().store(Path::Portable);
    return true;
  }
  if (n == "avx512_bf16" && avx512_supported()) {
    path().store(Path::Avx512Bf16);
    return true;
  }
  return false;
}

extern "C" const char *rmo_last_error() { return rm::last_error().c_str(); }
