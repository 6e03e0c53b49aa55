#include "neighbours.h"

#include "guard.h"

#include <algorithm>
#include <vector>

namespace {

inline float sq_dist(const float *a, const float *b) {
  const float dx = a[0] - b[0];
  const float dy = a[1] - b[1];
  const float dz = a[2] - b[2];
  return dx * dx + dy * dy + dz * dz;
}

}  // namespace

extern "C" int rmn_sorted_columns(const float *q, int64_t nq, const float *p, int64_t np,
                                  int64_t limit, int64_t step, int64_t *out) {
  return rm::guarded(-1, [&] {
    const int64_t keep = std::min(np, limit);
    const int64_t width = (keep + step - 1) / step;
    std::vector<float> d(np);
    std::vector<int64_t> order(np);
    for (int64_t i = 0; i < nq; ++i) {
      for (int64_t j = 0; j < np; ++j) {
        d[j] = sq_dist(q + 3 * i, p + 3 * j);
        order[j] = j;
      }
      std::partial_sort(order.begin(), order.begin() + keep, order.end(),
                        [&](int64_t a, int64_t b) { return d[a] < d[b] || (d[a] == d[b] && a < b); });
      for (int64_t c = 0; c < width; ++c) out[i * width + c] = order[c * step];
    }
    return 0;
  });
}

extern "C" int rmn_ball_query(const float *q, int64_t nq, const float *p, int64_t np, float r2,
                              int64_t k, int64_t *out) {
  return rm::guarded(-1, [&] {
    for (int64_t i = 0; i < nq; ++i) {
      int64_t *row = out + i * k;
      int64_t found = 0;
      for (int64_t j = 0; j < np && found < k; ++j) {
        if (sq_dist(q + 3 * i, p + 3 * j) <= r2) row[found++] = j;
      }
      const int64_t fill = found > 0 ? row[0] : 0;
      for (int64_t c = found; c < k; ++c) row[c] = fill;
    }
    return 0;
  });
}

extern "C" int rmn_fps(const float *p, int64_t n, int64_t s, int64_t start, int64_t *out) {
  return rm::guarded(-1, [&] {
    std::vector<float> dist(n, 1e10f);
    int64_t far = start;
    for (int64_t i = 0; i < s; ++i) {
      out[i] = far;
      const float *c = p + 3 * far;
      int64_t best = 0;
      float best_d = -1.0f;
      for (int64_t j = 0; j < n; ++j) {
        const float dj = std::min(dist[j], sq_dist(p + 3 * j, c));
        dist[j] = dj;
        if (dj > best_d) {
          best_d = dj;
          best = j;
        }
      }
      far = best;
    }
    return 0;
  });
}

extern "C" const char *rmn_last_error(void) { return rm::last_error().c_str(); }
