#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include "common.h"

using namespace rd;

namespace {
#if defined(__AVX512F__)
constexpr int LW = 16;
#else
constexpr int LW = 8;
#endif
typedef float vf __attribute__((vector_size(4 * LW)));
inline vf splat(float x) { return vf{} + x; }
}  // namespace

// ------------------------------------------------------------ separable blur
// out = Gy * (Gx * in) per plane, zero padding, odd symmetric taps [2R+1]:
// the same as conv2d with the outer-product kernel and padding R.  With symmetric taps
// the operator is self-adjoint, so its backward is the same blur of the gradient.
extern "C" void rd_blur_sep(int planes, int H, int W, int R, const float *taps, const float *in, float *out) {
#pragma omp parallel num_threads(n_threads())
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

// ------------------------------------------------------------ fused SSIM
// Mean SSIM (Wang et al. 2004, population covariances) of channel-last images
// x, y [B, H, W, C] with a separable window `taps` [2R+1] (symmetric), zero padding:
//   mu = G*x, e11 = G*(x x), ... (G = the separable blur above),
//   m = (2 mu1 mu2 + c1)(2 s12 + c2) / ((mu1^2 + mu2^2 + c1)(s11 + s22 + c2)),
//   ssim[b] = mean of m over the pixels [crop, H - crop) x [crop, W - crop) and all channels.
// crop = 0 is the 'same' (zero padded) SSIM of 3DGS; crop = R is the 'valid' one of
// scikit-image (interior pixels are unaffected by the padding).  One plane per task, the
// per-plane sums added in plane order in double: identical for any thread count.
namespace {

// out = G * in for one [H, W] plane (horizontal then vertical pass, zero padding), LW
// output pixels at a time held in one vector across all the taps (one load and one FMA
// per tap, one store).  tmp: [H, Wp] with Wp = W rounded up to LW; row: Wp + 2R + LW.
inline size_t blur_stride(int W) { return size_t((W + LW - 1) / LW) * LW; }

void blur_plane(int H, int W, int R, const float *taps, const float *in, float *out, float *tmp, float *row) {
    const size_t Wp = blur_stride(W);
    const int n_taps = 2 * R + 1;
    for (int y = 0; y < H; ++y) {
        std::fill(row, row + R, 0.0f);
        std::copy(in + size_t(y) * W, in + size_t(y + 1) * W, row + R);
        std::fill(row + R + W, row + Wp + 2 * R + LW, 0.0f);
        float *t = tmp + size_t(y) * Wp;
        for (size_t x0 = 0; x0 < Wp; x0 += LW) {
            vf acc = splat(0.0f);
            for (int k = 0; k < n_taps; ++k) {
                vf v;
                std::memcpy(&v, row + x0 + k, sizeof(vf));
                acc += taps[k] * v;
            }
            std::memcpy(t + x0, &acc, sizeof(vf));
        }
    }
    for (int y = 0; y < H; ++y) {
        const int k0 = std::max(-R, -y), k1 = std::min(R, H - 1 - y);
        float *d = out + size_t(y) * W;
        for (size_t x0 = 0; x0 < Wp; x0 += LW) {
            vf acc = splat(0.0f);
            for (int k = k0; k <= k1; ++k) {
                vf v;
                std::memcpy(&v, tmp + size_t(y + k) * Wp + x0, sizeof(vf));
                acc += taps[k + R] * v;
            }
            const size_t n = std::min(size_t(LW), size_t(W) - x0);
            std::memcpy(d + x0, &acc, n * sizeof(float));
        }
    }
}

}  // namespace

extern "C" {

// x, y [B,H,W,C] -> ssim [B]; saved [B*C, 5, H, W] (mu1, mu2, e11 - mu1^2, e22 - mu2^2,
// e12 - mu1 mu2) when not null, for rd_ssim_bwd.
void rd_ssim_fwd(int B, int H, int W, int C, int R, const float *taps, const float *x, const float *y,
                 float c1, float c2, int crop, float *ssim_out, float *saved) {
    const int P = B * C;
    const size_t HW = size_t(H) * W;
    std::vector<double> plane_sum(P, 0.0);
#pragma omp parallel num_threads(n_threads())
    {
        std::vector<float> in(5 * HW), bl(5 * HW), tmp(std::max(size_t(H) * blur_stride(W), size_t(W)));
        std::vector<float> row(blur_stride(W) + 2 * R + LW);
#pragma omp for schedule(static)
        for (int p = 0; p < P; ++p) {
            const int b = p / C, c = p % C;
            const float *xs = x + size_t(b) * HW * C + c, *ys = y + size_t(b) * HW * C + c;
            for (size_t i = 0; i < HW; ++i) {
                const float a = xs[i * C], e = ys[i * C];
                in[i] = a;
                in[HW + i] = e;
                in[2 * HW + i] = a * a;
                in[3 * HW + i] = e * e;
                in[4 * HW + i] = a * e;
            }
            for (int q = 0; q < 5; ++q)
                blur_plane(H, W, R, taps, in.data() + q * HW, bl.data() + q * HW, tmp.data(), row.data());
            float *sv = saved ? saved + size_t(p) * 5 * HW : nullptr;
            double total = 0.0;
            for (int yy = 0; yy < H; ++yy) {
                const size_t o = size_t(yy) * W;
                const float *__restrict m1r = bl.data() + o, *__restrict m2r = m1r + HW;
                const float *__restrict e11 = m1r + 2 * HW, *__restrict e22 = m1r + 3 * HW;
                const float *__restrict e12 = m1r + 4 * HW;
                float *__restrict mr = tmp.data();  // this row's SSIM map (tmp is free here)
                for (int xx = 0; xx < W; ++xx) {
                    const float m1 = m1r[xx], m2 = m2r[xx];
                    const float s11 = e11[xx] - m1 * m1, s22 = e22[xx] - m2 * m2, s12 = e12[xx] - m1 * m2;
                    mr[xx] = ((2.0f * m1 * m2 + c1) * (2.0f * s12 + c2)) /
                             ((m1 * m1 + m2 * m2 + c1) * (s11 + s22 + c2));
                }
                if (sv) {
                    float *__restrict s0 = sv + o;
                    for (int xx = 0; xx < W; ++xx) {
                        const float m1 = m1r[xx], m2 = m2r[xx];
                        s0[xx] = m1;
                        s0[HW + xx] = m2;
                        s0[2 * HW + xx] = e11[xx] - m1 * m1;
                        s0[3 * HW + xx] = e22[xx] - m2 * m2;
                        s0[4 * HW + xx] = e12[xx] - m1 * m2;
                    }
                }
                if (yy < crop || yy >= H - crop) continue;
                float rs = 0.0f;
                for (int xx = crop; xx < W - crop; ++xx) rs += mr[xx];
                total += rs;
            }
            plane_sum[p] = total;
        }
    }
    const double n = double(H - 2 * crop) * double(W - 2 * crop) * C;
    for (int b = 0; b < B; ++b) {
        double s = 0.0;
        for (int c = 0; c < C; ++c) s += plane_sum[size_t(b) * C + c];
        ssim_out[b] = float(s / n);
    }
}

// Gradient of rd_ssim_fwd with respect to x: v_ssim [B] -> v_x [B,H,W,C] (overwritten).
// With g = v_ssim / n inside the crop (0 outside) and A1 = 2 mu1 mu2 + c1, A2 = 2 s12 + c2,
// B1 = mu1^2 + mu2^2 + c1, B2 = s11 + s22 + c2, m = A1 A2 / (B1 B2):
//   dm/dmu1 = (2 mu2 (A2 - A1) - 2 mu1 m (B2 - B1)) / (B1 B2), dm/de11 = -m / B2,
//   dm/de12 = 2 A1 / (B1 B2)
// and v_x = G*(g dm/dmu1) + 2 x G*(g dm/de11) + y G*(g dm/de12) (G is self-adjoint).
void rd_ssim_bwd(int B, int H, int W, int C, int R, const float *taps, const float *x, const float *y,
                 float c1, float c2, int crop, const float *saved, const float *v_ssim, float *v_x) {
    const int P = B * C;
    const size_t HW = size_t(H) * W;
    const double n = double(H - 2 * crop) * double(W - 2 * crop) * C;
#pragma omp parallel num_threads(n_threads())
    {
        std::vector<float> dm(3 * HW), bl(3 * HW), tmp(size_t(H) * blur_stride(W));
        std::vector<float> row(blur_stride(W) + 2 * R + LW);
#pragma omp for schedule(static)
        for (int p = 0; p < P; ++p) {
            const int b = p / C, c = p % C;
            const float g = float(double(v_ssim[b]) / n);
            const float *sv = saved + size_t(p) * 5 * HW;
            for (int yy = 0; yy < H; ++yy) {
                const bool row_in = yy >= crop && yy < H - crop;
                for (int xx = 0; xx < W; ++xx) {
                    const size_t i = size_t(yy) * W + xx;
                    const float m1 = sv[i], m2 = sv[HW + i], s11 = sv[2 * HW + i], s22 = sv[3 * HW + i];
                    const float s12 = sv[4 * HW + i];
                    const float A1 = 2.0f * m1 * m2 + c1, A2 = 2.0f * s12 + c2;
                    const float B1 = m1 * m1 + m2 * m2 + c1, B2 = s11 + s22 + c2;
                    const float inv = 1.0f / (B1 * B2);
                    const float m = A1 * A2 * inv;
                    const float gi = (row_in && xx >= crop && xx < W - crop) ? g : 0.0f;
                    dm[i] = gi * (2.0f * m2 * (A2 - A1) - 2.0f * m1 * m * (B2 - B1)) * inv;
                    dm[HW + i] = gi * (-m / B2);
                    dm[2 * HW + i] = gi * 2.0f * A1 * inv;
                }
            }
            for (int q = 0; q < 3; ++q)
                blur_plane(H, W, R, taps, dm.data() + q * HW, bl.data() + q * HW, tmp.data(), row.data());
            const float *xs = x + size_t(b) * HW * C + c, *ys = y + size_t(b) * HW * C + c;
            float *vx = v_x + size_t(b) * HW * C + c;
            for (size_t i = 0; i < HW; ++i)
                vx[i * C] = bl[i] + 2.0f * xs[i * C] * bl[HW + i] + ys[i * C] * bl[2 * HW + i];
        }
    }
}

}  // extern "C"