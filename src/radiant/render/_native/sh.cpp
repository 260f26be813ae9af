// Colours from spherical harmonics (degrees 0-3) and their vector-Jacobian product.
#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "common.h"

using namespace rd;

// colour = max(0, sum_b Y_b(u) coeffs[b] + 0.5) with u = normalise(mean - campos),
// the real SH bases of gsplat (Sloan 2013 signs), degree 0..3.

namespace {

constexpr float SH_C0 = 0.2820947917738781f;

// Whether entry o of radii [C*N, 2] is culled (both radii 0); radii == null: nothing is.
inline bool culled(const int32_t *radii, size_t o) { return radii && radii[2 * o] <= 0 && radii[2 * o + 1] <= 0; }

// Bases Y [16] and, when dY != null, their derivatives with respect to (x, y, z) [16][3].
inline void sh_bases(int degree, float x, float y, float z, float *Y, float (*dY)[3]) {
    Y[0] = SH_C0;
    if (dY) dY[0][0] = dY[0][1] = dY[0][2] = 0.0f;
    if (degree < 1) return;
    const float a = -0.48860251190292f;
    Y[1] = a * y;
    Y[2] = -a * z;
    Y[3] = a * x;
    if (dY) {
        const float d[3][3] = {{0, a, 0}, {0, 0, -a}, {a, 0, 0}};
        for (int b = 0; b < 3; ++b)
            for (int i = 0; i < 3; ++i) dY[1 + b][i] = d[b][i];
    }
    if (degree < 2) return;
    const float b0 = -1.092548430592079f, A2 = 0.5462742152960395f, P2 = 0.9461746957575601f;
    const float z2 = z * z, fC1 = x * x - y * y, fS1 = 2.0f * x * y;
    Y[4] = A2 * fS1;
    Y[5] = b0 * z * y;
    Y[6] = P2 * z2 - 0.3153915652525201f;
    Y[7] = b0 * z * x;
    Y[8] = A2 * fC1;
    if (dY) {
        const float d[5][3] = {{2 * A2 * y, 2 * A2 * x, 0},
                               {0, b0 * z, b0 * y},
                               {0, 0, 2 * P2 * z},
                               {b0 * z, 0, b0 * x},
                               {2 * A2 * x, -2 * A2 * y, 0}};
        for (int b = 0; b < 5; ++b)
            for (int i = 0; i < 3; ++i) dY[4 + b][i] = d[b][i];
    }
    if (degree < 3) return;
    const float c = -2.285228997322329f * z2 + 0.4570457994644658f, dc = -4.570457994644658f * z;
    const float K = 1.445305721320277f, a3 = -0.5900435899266435f;
    const float P3 = 1.865881662950577f, Q3 = 1.119528997770346f;
    const float fC2 = x * fC1 - y * fS1, fS2 = x * fS1 + y * fC1;
    Y[9] = a3 * fS2;
    Y[10] = K * z * fS1;
    Y[11] = c * y;
    Y[12] = z * (P3 * z2 - Q3);
    Y[13] = c * x;
    Y[14] = K * z * fC1;
    Y[15] = a3 * fC2;
    if (dY) {
        const float d[7][3] = {{a3 * 6 * x * y, a3 * 3 * (x * x - y * y), 0},
                               {2 * K * z * y, 2 * K * z * x, 2 * K * x * y},
                               {0, c, dc * y},
                               {0, 0, 3 * P3 * z2 - Q3},
                               {c, 0, dc * x},
                               {2 * K * z * x, -2 * K * z * y, K * fC1},
                               {a3 * 3 * (x * x - y * y), -a3 * 6 * x * y, 0}};
        for (int b = 0; b < 7; ++b)
            for (int i = 0; i < 3; ++i) dY[9 + b][i] = d[b][i];
    }
}

// The first nb SH bands of one Gaussian, [nb, 3], from its two arrays: band b is dc[b] for
// b < K0 and rest[b - K0] otherwise.
// Camera centres from world-to-camera matrices [C, 16] (row-major, affine): -R^-1 t, which is
// inverse(viewmat)[:3, 3] (the reference computes it with torch.linalg.inv).  In double.
std::vector<float> camera_centres(int C, const float *viewmats) {
    std::vector<float> out(3 * size_t(C));
    for (int ci = 0; ci < C; ++ci) {
        const float *m = viewmats + 16 * ci;
        const double a = m[0], b = m[1], c = m[2], d = m[4], e = m[5], f = m[6], g = m[8], h = m[9], k = m[10];
        const double A = e * k - f * h, B = -(d * k - f * g), Cc = d * h - e * g;
        const double det = a * A + b * B + c * Cc;
        // rows of R^-1 = adj(R) / det
        const double inv[9] = {A / det, -(b * k - c * h) / det, (b * f - c * e) / det,
                               B / det, (a * k - c * g) / det, -(a * f - c * d) / det,
                               Cc / det, -(a * h - b * g) / det, (a * e - b * d) / det};
        for (int i = 0; i < 3; ++i)
            out[3 * ci + i] = float(-(inv[3 * i] * m[3] + inv[3 * i + 1] * m[7] + inv[3 * i + 2] * m[11]));
    }
    return out;
}

inline void gather_bands(int nb, int K0, const float *dc, const float *rest, float *cf) {
    for (int b = 0; b < nb; ++b)
        for (int k = 0; k < 3; ++k) cf[3 * b + k] = b < K0 ? dc[3 * b + k] : rest[3 * (b - K0) + k];
}

}  // namespace

extern "C" {

// Colours of the Gaussians from SH coefficients split in two arrays (so the trainer's DC and
// higher bands need no concatenation): band b of Gaussian g is dc[g, b] for b < K0 and
// rest[g, b - K0] otherwise (rest may be null when K1 = 0).  Only Gaussians visible in a
// camera (radii[c, g] != 0; radii may be null = all) are evaluated; the others get colour 0,
// which the compositor never reads (it skips culled Gaussians).
// colors [C,N,3] = clamp_min(sum_b Y_b(normalise(mean - campos)) coeff_b + 0.5, 0), campos the
// centres of the cameras viewmats [C, 16]
void rd_sh_fwd(int C, int N, int K0, int K1, int degree, const float *means, const float *viewmats,
               const float *dc, const float *rest, const int32_t *radii, float *colors) {
    const int nb = (degree + 1) * (degree + 1);
    const std::vector<float> cams = camera_centres(C, viewmats);
    const float *campos = cams.data();
#pragma omp parallel for num_threads(threads_for(N)) schedule(static)
    for (int g = 0; g < N; ++g) {
        const float *c0 = dc + size_t(g) * K0 * 3;
        const float *c1 = rest ? rest + size_t(g) * K1 * 3 : nullptr;
        for (int ci = 0; ci < C; ++ci) {
            const size_t o = size_t(ci) * N + g;
            float *out = colors + o * 3;
            if (culled(radii, o)) {
                out[0] = out[1] = out[2] = 0.0f;
                continue;
            }
            float d[3];
            for (int i = 0; i < 3; ++i) d[i] = means[3 * size_t(g) + i] - campos[3 * ci + i];
            const float n = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
            const float inv = 1.0f / std::max(n, 1e-12f);
            float Y[16], cf[16 * 3];
            gather_bands(nb, K0, c0, c1, cf);
            sh_bases(degree, d[0] * inv, d[1] * inv, d[2] * inv, Y, nullptr);
            for (int k = 0; k < 3; ++k) {
                float s = 0.0f;
                for (int b = 0; b < nb; ++b) s += Y[b] * cf[3 * b + k];
                out[k] = std::max(s + 0.5f, 0.0f);
            }
        }
    }
}

// v_colors [C,N,3] -> v_dc [N,K0,3], v_rest [N,K1,3] (if rest), v_means [N,3]; all
// overwritten (zero where not visible or above the degree); cameras summed in order.
void rd_sh_bwd(int C, int N, int K0, int K1, int degree, const float *means, const float *viewmats,
               const float *dc, const float *rest, const int32_t *radii, const float *v_colors, float *v_dc,
               float *v_rest, float *v_means) {
    const int nb = (degree + 1) * (degree + 1);
    const std::vector<float> cams = camera_centres(C, viewmats);
    const float *campos = cams.data();
#pragma omp parallel for num_threads(threads_for(N)) schedule(static)
    for (int g = 0; g < N; ++g) {
        const float *c0 = dc + size_t(g) * K0 * 3;
        const float *c1 = rest ? rest + size_t(g) * K1 * 3 : nullptr;
        float *v0 = v_dc + size_t(g) * K0 * 3;
        float *v1 = rest ? v_rest + size_t(g) * K1 * 3 : nullptr;
        for (int q = 0; q < K0 * 3; ++q) v0[q] = 0.0f;
        if (v1)
            for (int q = 0; q < K1 * 3; ++q) v1[q] = 0.0f;
        float vm[3] = {0, 0, 0};
        for (int ci = 0; ci < C; ++ci) {
            const size_t o = size_t(ci) * N + g;
            if (culled(radii, o)) continue;
            float d[3];
            for (int i = 0; i < 3; ++i) d[i] = means[3 * size_t(g) + i] - campos[3 * ci + i];
            const float n = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
            const float inv = 1.0f / std::max(n, 1e-12f);
            const float u[3] = {d[0] * inv, d[1] * inv, d[2] * inv};
            float Y[16], dY[16][3], cf[16 * 3];
            gather_bands(nb, K0, c0, c1, cf);
            sh_bases(degree, u[0], u[1], u[2], Y, dY);
            const float *vc = v_colors + o * 3;
            float vk[3];
            for (int k = 0; k < 3; ++k) {
                float s = 0.0f;
                for (int b = 0; b < nb; ++b) s += Y[b] * cf[3 * b + k];
                vk[k] = (s + 0.5f >= 0.0f) ? vc[k] : 0.0f;  // clamp_min(., 0) passes where >= 0
            }
            float vu[3] = {0, 0, 0};
            for (int b = 0; b < nb; ++b) {
                const float vb = vk[0] * cf[3 * b] + vk[1] * cf[3 * b + 1] + vk[2] * cf[3 * b + 2];
                float *vcf = b < K0 ? v0 + 3 * b : v1 + 3 * (b - K0);
                for (int k = 0; k < 3; ++k) vcf[k] += Y[b] * vk[k];
                for (int i = 0; i < 3; ++i) vu[i] += vb * dY[b][i];
            }
            const float dot = vu[0] * u[0] + vu[1] * u[1] + vu[2] * u[2];
            for (int i = 0; i < 3; ++i) vm[i] += (vu[i] - u[i] * dot) * inv;
        }
        for (int i = 0; i < 3; ++i) v_means[3 * size_t(g) + i] = vm[i];
    }
}

}  // extern "C"