// Separable blur of [H, W] planes (the SSIM window of radiant.render.native_loss.separable_blur).

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include "common.h"

using namespace rd;

// out = Gy * (Gx * in) per plane, zero padding, odd symmetric taps [2R+1]:
// the same as conv2d with the outer-product kernel and padding R.  With symmetric taps
// the operator is self-adjoint, so its backward is the same blur of the gradient.
extern "C" void rd_blur_sep(int planes, int H, int W, int R, const float *taps, const float *in, float *out) {
#pragma omp parallel num_threads(threads_for(int64_t(planes) * H * W / 64))
    {
        std::vector<float> tmp(size_t(H) * W);
        std::vector<float> row(size_t(W) + 2 * R);
#pragma omp for schedule(static)
        for (int p = 0; p < planes; ++p) {
            const float *src = in + size_t(p) * H * W;
            float *dst = out + size_t(p) * H * W;
            for (int y = 0; y < H; ++y) {
                std::fill(row.begin(), row.begin() + R, 0.0f);
                std::copy(src + size_t(y) * W, src + size_t(y + 1) * W, row.begin() + R);
                std::fill(row.begin() + R + W, row.end(), 0.0f);
                float *t = tmp.data() + size_t(y) * W;
                for (int x = 0; x < W; ++x) t[x] = 0.0f;
                for (int k = 0; k <= 2 * R; ++k) {
                    const float w = taps[k];
                    const float *rk = row.data() + k;
                    for (int x = 0; x < W; ++x) t[x] += w * rk[x];
                }
            }
            for (int y = 0; y < H; ++y) {
                float *d = dst + size_t(y) * W;
                for (int x = 0; x < W; ++x) d[x] = 0.0f;
                for (int k = -R; k <= R; ++k) {
                    const int yy = y + k;
                    if (yy < 0 || yy >= H) continue;
                    const float w = taps[k + R];
                    const float *t = tmp.data() + size_t(yy) * W;
                    for (int x = 0; x < W; ++x) d[x] += w * t[x];
                }
            }
        }
    }
}
