// One Adam step over several float32 tensors in one call: the update of torch.optim.Adam
// (its fused CPU kernel; no weight decay, amsgrad or maximize), elementwise, so any thread
// split gives the same result.  Each tensor's step count (torch's float32 `step` state) is
// incremented here first; then with s the new count:
//   m = m + (1 - beta1) (g - m),  v = beta2 v + (1 - beta2) g^2,
//   p -= lr / (1 - beta1^s) * m / (sqrt(v) / sqrt(1 - beta2^s) + eps).
// rd_adam_step_masked takes the gradient of the rows a mask leaves out as zero (the Gaussians an
// aggregation keeps frozen: from a zero state m = v = 0 and p -= 0, so they keep their values).
// rd_adam_step_rows updates only the rows it lists and leaves every other row's parameter and
// moments untouched (gsplat's SelectiveAdam: the Gaussians a view does not see keep their state,
// where the dense update would decay their moments and move them by their momentum).

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "common.h"

using namespace rd;

namespace {

struct AdamCoeffs {
    float b2, ep, g1, g2, step_size, bc2_sqrt;
};

AdamCoeffs coeffs(double lr, double beta1, double beta2, double eps, double step) {
    return {float(beta2), float(eps), float(1.0 - beta1), float(1.0 - beta2),
            float(lr / (1.0 - std::pow(beta1, step))), float(std::sqrt(1.0 - std::pow(beta2, step)))};
}

// elements [lo, hi) of one tensor; with KEEP, the gradient taken as zero where keep[i - lo] is 0
template <bool KEEP>
inline void adam_span(const AdamCoeffs &k, float *__restrict p, const float *__restrict g, float *__restrict m,
                      float *__restrict v, const uint8_t *__restrict keep, int64_t lo, int64_t hi) {
#pragma omp simd
    for (int64_t i = lo; i < hi; ++i) {
        const float gi = (!KEEP || keep[i - lo]) ? g[i] : 0.0f;
        const float mi = m[i] + k.g1 * (gi - m[i]);
        const float vi = k.b2 * v[i] + k.g2 * gi * gi;
        m[i] = mi;
        v[i] = vi;
        p[i] -= k.step_size * mi / (std::sqrt(vi) / k.bc2_sqrt + k.ep);
    }
}

// keep[(r - lo) * w + j] = mask[r] for the rows [lo, hi) of w elements (W = 0: w known at run time)
template <int W>
void spread_mask(const uint8_t *__restrict mask, int64_t lo, int64_t hi, int64_t width, uint8_t *__restrict keep) {
    const int64_t w = W > 0 ? W : width;
    for (int64_t r = lo; r < hi; ++r) {
        const uint8_t b = mask[r];
        uint8_t *out = keep + (r - lo) * w;
        for (int64_t j = 0; j < w; ++j) out[j] = b;
    }
}

// Work items in whole rows: runs of about 16K elements of one tensor over its first n_listed rows
// (tensor t holds n_total rows of sizes[t] / n_total elements); total: the elements they cover.
struct RowItems {
    std::vector<int> t;
    std::vector<int64_t> lo, hi;  // rows [lo, hi) of the listed ones
    int64_t total = 0;
};

RowItems row_items(int n, const int64_t *sizes, int64_t n_total, int64_t n_listed) {
    RowItems items;
    for (int t = 0; t < n; ++t) {
        const int64_t width = sizes[t] / n_total;
        const int64_t per = std::max<int64_t>(1, 16384 / std::max<int64_t>(width, 1));
        for (int64_t lo = 0; lo < n_listed && width > 0; lo += per) {
            items.t.push_back(t);
            items.lo.push_back(lo);
            items.hi.push_back(std::min(n_listed, lo + per));
        }
        items.total += n_listed * width;
    }
    return items;
}

// body(t, width, lo, hi, k) for every work item of row_items(n, sizes, n_total, n_listed), split over
// the kernel's threads: tensor t's rows [lo, hi) of the listed ones, its row width and its Adam
// coefficients at its step step[t].
template <typename Body>
void for_row_items(int n, const int64_t *sizes, int64_t n_total, int64_t n_listed, const double *lrs, double beta1,
                   double beta2, double eps, const std::vector<double> &step, Body &&body) {
    const RowItems items = row_items(n, sizes, n_total, n_listed);
    const int n_items = int(items.t.size());
#pragma omp parallel for num_threads(threads_for(items.total / 8)) schedule(static)
    for (int c = 0; c < n_items; ++c) {
        const int t = items.t[c];
        body(t, sizes[t] / n_total, items.lo[c], items.hi[c], coeffs(lrs[t], beta1, beta2, eps, step[t]));
    }
}

std::vector<double> count_steps(int n, float *const *steps) {
    std::vector<double> step(n);
    for (int t = 0; t < n; ++t) {
        *steps[t] += 1.0f;
        step[t] = double(*steps[t]);
    }
    return step;
}

}  // namespace

extern "C" {

void rd_adam_step(int n, float *const *params, const float *const *grads, float *const *exp_avg,
                  float *const *exp_avg_sq, float *const *steps, const int64_t *sizes, const double *lrs,
                  double beta1, double beta2, double eps) {
    const std::vector<double> step = count_steps(n, steps);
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
        adam_span<false>(coeffs(lrs[t], beta1, beta2, eps, step[t]), params[t], grads[t], exp_avg[t], exp_avg_sq[t],
                         nullptr, lo, hi);
    }
}

// The same update with the gradient of the rows whose mask byte is 0 taken as zero (exactly what
// zeroing them before rd_adam_step gives, without writing them): tensor t holds n_total rows of
// sizes[t] / n_total elements each.
void rd_adam_step_masked(int n, float *const *params, const float *const *grads, float *const *exp_avg,
                         float *const *exp_avg_sq, float *const *steps, const int64_t *sizes, const double *lrs,
                         double beta1, double beta2, double eps, int64_t n_total, const uint8_t *mask) {
    const std::vector<double> step = count_steps(n, steps);
    if (n_total <= 0) return;
    for_row_items(n, sizes, n_total, n_total, lrs, beta1, beta2, eps, step,
                  [&](int t, int64_t width, int64_t lo, int64_t hi, const AdamCoeffs &k) {
        // the rows' mask bytes spread over their elements (one flat, vectorised pass over them)
        thread_local std::vector<uint8_t> keep;
        keep.resize(size_t((hi - lo) * width));
        switch (width) {  // the trainer's widths unrolled (1: opacities, 3: means, scales, sh0, 4: quats)
            case 1: spread_mask<1>(mask, lo, hi, 1, keep.data()); break;
            case 3: spread_mask<3>(mask, lo, hi, 3, keep.data()); break;
            case 4: spread_mask<4>(mask, lo, hi, 4, keep.data()); break;
            default: spread_mask<0>(mask, lo, hi, width, keep.data());
        }
        adam_span<true>(k, params[t], grads[t], exp_avg[t], exp_avg_sq[t], keep.data(), lo * width, hi * width);
    });
}

// Only the rows listed (rows [n_rows], ascending, each in [0, n_total)) are updated; the others'
// p, m and v are neither read nor written.  Every tensor's step count still advances.
void rd_adam_step_rows(int n, float *const *params, const float *const *grads, float *const *exp_avg,
                       float *const *exp_avg_sq, float *const *steps, const int64_t *sizes, const double *lrs,
                       double beta1, double beta2, double eps, int64_t n_total, int64_t n_rows,
                       const int32_t *rows) {
    const std::vector<double> step = count_steps(n, steps);
    if (n_total <= 0 || n_rows <= 0) return;
    for_row_items(n, sizes, n_total, n_rows, lrs, beta1, beta2, eps, step,
                  [&](int t, int64_t width, int64_t lo, int64_t hi, const AdamCoeffs &k) {
        for (int64_t i = lo; i < hi; ++i) {
            // a run of consecutive rows is one span (the Morton-ordered visible rows come in runs)
            int64_t j = i;
            while (j + 1 < hi && rows[j + 1] == rows[j] + 1) ++j;
            const int64_t a = int64_t(rows[i]) * width, b = (int64_t(rows[j]) + 1) * width;
            adam_span<false>(k, params[t], grads[t], exp_avg[t], exp_avg_sq[t], nullptr, a, b);
            i = j;
        }
    });
}

}  // extern "C"
