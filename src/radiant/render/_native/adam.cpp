// One Adam step over several float32 tensors in one call: the update of torch.optim.Adam
// (its fused CPU kernel; no weight decay, amsgrad or maximize), elementwise, so any thread
// split gives the same result.  Each tensor's step count (torch's float32 `step` state) is
// incremented here first; then with s the new count:
//   m = m + (1 - beta1) (g - m),  v = beta2 v + (1 - beta2) g^2,
//   p -= lr / (1 - beta1^s) * m / (sqrt(v) / sqrt(1 - beta2^s) + eps).

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "common.h"

using namespace rd;

extern "C" {

void rd_adam_step(int n, float *const *params, const float *const *grads, float *const *exp_avg,
                  float *const *exp_avg_sq, float *const *steps, const int64_t *sizes, const double *lrs,
                  double beta1, double beta2, double eps) {
    std::vector<double> step(n);
    for (int t = 0; t < n; ++t) {
        *steps[t] += 1.0f;
        step[t] = double(*steps[t]);
    }
    // work items: chunks of 16K elements across all tensors (a thread takes whole chunks)
    constexpr int64_t CHUNK = 16384;
    std::vector<int> chunk_t;
    std::vector<int64_t> chunk_lo;
    int64_t total = 0;
    for (int t = 0; t < n; ++t) {
        for (int64_t lo = 0; lo < sizes[t]; lo += CHUNK) {
            chunk_t.push_back(t);
            chunk_lo.push_back(lo);
        }
        total += sizes[t];
    }
    const int n_chunks = int(chunk_t.size());
#pragma omp parallel for num_threads(threads_for(total / 8)) schedule(static)
    for (int c = 0; c < n_chunks; ++c) {
        const int t = chunk_t[c];
        const int64_t lo = chunk_lo[c], hi = std::min(sizes[t], lo + CHUNK);
        const float b2 = float(beta2), ep = float(eps);
        const float g1 = float(1.0 - beta1), g2 = float(1.0 - beta2);
        const float step_size = float(lrs[t] / (1.0 - std::pow(beta1, step[t])));
        const float bc2_sqrt = float(std::sqrt(1.0 - std::pow(beta2, step[t])));
        float *__restrict p = params[t];
        const float *__restrict g = grads[t];
        float *__restrict m = exp_avg[t];
        float *__restrict v = exp_avg_sq[t];
#pragma omp simd
        for (int64_t i = lo; i < hi; ++i) {
            const float gi = g[i];
            const float mi = m[i] + g1 * (gi - m[i]);
            const float vi = b2 * v[i] + g2 * gi * gi;
            m[i] = mi;
            v[i] = vi;
            p[i] -= step_size * mi / (std::sqrt(vi) / bc2_sqrt + ep);
        }
    }
}

}  // extern "C"
