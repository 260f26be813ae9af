// Colours from spherical harmonics (degrees 0-3) and their vector-Jacobian product.
//
// colour = max(0, sum_b Y_b(u) coeffs[b] + 0.5) with u = normalise(mean - campos), the real SH
// bases of gsplat (Sloan 2013 signs).  Gaussians go in blocks of BL: their inputs are transposed
// into lane arrays (one Gaussian per lane) and every formula is a loop over the lanes, which the
// compiler turns into vector code; the results are transposed back.  Each Gaussian's result
// depends on it alone, so any thread split gives the same values.

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "common.h"

using namespace rd;

namespace {

constexpr int BL = 16;  // Gaussians per block (lanes)
constexpr float SH_C0 = 0.2820947917738781f;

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

#define LANES for (int l = 0; l < BL; ++l)

// One block of n <= BL Gaussians ids[0..n) (lanes past n repeat the last one and are never
// written back), in lane arrays.
struct Block {
    const int32_t *ids;
    int n;
    alignas(64) float cf[16][3][BL];  // SH coefficients [band][channel][lane]
    alignas(64) float mx[BL], my[BL], mz[BL];
    alignas(64) float x[BL], y[BL], z[BL], inv[BL];  // unit direction from the camera, 1 / distance
    alignas(64) float vis[BL];                       // 1 if visible in the camera, else 0
    alignas(64) float Y[16][BL];

    int lane_g(int l) const { return ids[std::min(l, n - 1)]; }

    template <int NB>
    void load(const float *means, int K0, int K1, const float *dc, const float *rest) {
        LANES {
            const size_t g = size_t(lane_g(l));
            mx[l] = means[3 * g];
            my[l] = means[3 * g + 1];
            mz[l] = means[3 * g + 2];
        }
        for (int l = 0; l < BL; ++l) {
            const size_t g = size_t(lane_g(l));
            for (int b = 0; b < NB; ++b)
                for (int k = 0; k < 3; ++k)
                    cf[b][k][l] = b < K0 ? dc[(g * K0 + b) * 3 + k] : rest[(g * K1 + (b - K0)) * 3 + k];
        }
    }

    // direction from camera `ci`, visibility and the bases
    template <int DEG>
    void view(const float *campos, const int32_t *radii, int N, int ci) {
        LANES {
            const size_t o = size_t(ci) * N + lane_g(l);
            vis[l] = (radii && radii[2 * o] <= 0 && radii[2 * o + 1] <= 0) ? 0.0f : 1.0f;
        }
        LANES {
            const float dx = mx[l] - campos[0], dy = my[l] - campos[1], dz = mz[l] - campos[2];
            const float iv = 1.0f / std::max(std::sqrt(dx * dx + dy * dy + dz * dz), 1e-12f);
            inv[l] = iv;
            x[l] = dx * iv;
            y[l] = dy * iv;
            z[l] = dz * iv;
        }
        LANES Y[0][l] = SH_C0;
        if (DEG < 1) return;
        constexpr float a = -0.48860251190292f;
        LANES {
            Y[1][l] = a * y[l];
            Y[2][l] = -a * z[l];
            Y[3][l] = a * x[l];
        }
        if (DEG < 2) return;
        constexpr float b0 = -1.092548430592079f, A2 = 0.5462742152960395f, P2 = 0.9461746957575601f;
        LANES {
            const float z2 = z[l] * z[l], fC1 = x[l] * x[l] - y[l] * y[l], fS1 = 2.0f * x[l] * y[l];
            Y[4][l] = A2 * fS1;
            Y[5][l] = b0 * z[l] * y[l];
            Y[6][l] = P2 * z2 - 0.3153915652525201f;
            Y[7][l] = b0 * z[l] * x[l];
            Y[8][l] = A2 * fC1;
        }
        if (DEG < 3) return;
        constexpr float K = 1.445305721320277f, a3 = -0.5900435899266435f;
        constexpr float P3 = 1.865881662950577f, Q3 = 1.119528997770346f;
        LANES {
            const float z2 = z[l] * z[l], fC1 = x[l] * x[l] - y[l] * y[l], fS1 = 2.0f * x[l] * y[l];
            const float c = -2.285228997322329f * z2 + 0.4570457994644658f;
            const float fC2 = x[l] * fC1 - y[l] * fS1, fS2 = x[l] * fS1 + y[l] * fC1;
            Y[9][l] = a3 * fS2;
            Y[10][l] = K * z[l] * fS1;
            Y[11][l] = c * y[l];
            Y[12][l] = z[l] * (P3 * z2 - Q3);
            Y[13][l] = c * x[l];
            Y[14][l] = K * z[l] * fC1;
            Y[15][l] = a3 * fC2;
        }
    }

    // s[k] = sum_b Y_b cf[b][k] (+ 0.5: the colour before the clamp)
    template <int NB>
    void colour(float (*s)[BL]) const {
        for (int k = 0; k < 3; ++k) {
            LANES s[k][l] = 0.5f;
            for (int b = 0; b < NB; ++b) LANES s[k][l] += Y[b][l] * cf[b][k][l];
        }
    }
};

// vu += sum_b vb[b] dY_b/du (u = (x, y, z), the unit direction), in lane arrays
template <int DEG>
void dir_grad(const Block &B, const float (*vb)[BL], float *vx, float *vy, float *vz) {
    LANES vx[l] = vy[l] = vz[l] = 0.0f;
    if (DEG < 1) return;
    constexpr float a = -0.48860251190292f;
    LANES {
        vy[l] += a * vb[1][l];
        vz[l] -= a * vb[2][l];
        vx[l] += a * vb[3][l];
    }
    if (DEG < 2) return;
    constexpr float b0 = -1.092548430592079f, A2 = 0.5462742152960395f, P2 = 0.9461746957575601f;
    LANES {
        const float x = B.x[l], y = B.y[l], z = B.z[l];
        vx[l] += vb[4][l] * (2 * A2 * y) + vb[7][l] * (b0 * z) + vb[8][l] * (2 * A2 * x);
        vy[l] += vb[4][l] * (2 * A2 * x) + vb[5][l] * (b0 * z) + vb[8][l] * (-2 * A2 * y);
        vz[l] += vb[5][l] * (b0 * y) + vb[6][l] * (2 * P2 * z) + vb[7][l] * (b0 * x);
    }
    if (DEG < 3) return;
    constexpr float K = 1.445305721320277f, a3 = -0.5900435899266435f;
    constexpr float P3 = 1.865881662950577f, Q3 = 1.119528997770346f;
    LANES {
        const float x = B.x[l], y = B.y[l], z = B.z[l];
        const float z2 = z * z, fC1 = x * x - y * y;
        const float c = -2.285228997322329f * z2 + 0.4570457994644658f, dc = -4.570457994644658f * z;
        vx[l] += vb[9][l] * (a3 * 6 * x * y) + vb[10][l] * (2 * K * z * y) + vb[13][l] * c +
                 vb[14][l] * (2 * K * z * x) + vb[15][l] * (a3 * 3 * fC1);
        vy[l] += vb[9][l] * (a3 * 3 * fC1) + vb[10][l] * (2 * K * z * x) + vb[11][l] * c +
                 vb[14][l] * (-2 * K * z * y) + vb[15][l] * (-a3 * 6 * x * y);
        vz[l] += vb[10][l] * (2 * K * x * y) + vb[11][l] * (dc * y) + vb[12][l] * (3 * P3 * z2 - Q3) +
                 vb[13][l] * (dc * x) + vb[14][l] * (K * fC1);
    }
}

// The Gaussians visible in at least one camera (radii == null: all), ascending.
std::vector<int32_t> visible_ids(int C, int N, const int32_t *radii) {
    std::vector<int32_t> ids;
    ids.reserve(size_t(N));
    for (int g = 0; g < N; ++g) {
        bool vis = radii == nullptr;
        for (int ci = 0; ci < C && !vis; ++ci) {
            const size_t o = size_t(ci) * N + g;
            vis = radii[2 * o] > 0 || radii[2 * o + 1] > 0;
        }
        if (vis) ids.push_back(g);
    }
    return ids;
}

template <int DEG>
void sh_fwd(int C, int N, int K0, int K1, const float *means, const float *campos, const float *dc,
            const float *rest, const int32_t *radii, float *colors) {
    constexpr int NB = (DEG + 1) * (DEG + 1);
    // culled Gaussians get colour 0 (the compositor never reads them)
    std::fill(colors, colors + size_t(C) * N * 3, 0.0f);
    const std::vector<int32_t> ids = visible_ids(C, N, radii);
    const int nv = int(ids.size()), n_blocks = (nv + BL - 1) / BL;
#pragma omp parallel for num_threads(threads_for(nv)) schedule(static)
    for (int bi = 0; bi < n_blocks; ++bi) {
        Block B;
        B.ids = ids.data() + bi * BL;
        B.n = std::min(BL, nv - bi * BL);
        B.load<NB>(means, K0, K1, dc, rest);
        for (int ci = 0; ci < C; ++ci) {
            B.view<DEG>(campos + 3 * ci, radii, N, ci);
            alignas(64) float s[3][BL];
            B.colour<NB>(s);
            for (int k = 0; k < 3; ++k) LANES s[k][l] = B.vis[l] * std::max(s[k][l], 0.0f);
            for (int l = 0; l < B.n; ++l)
                for (int k = 0; k < 3; ++k) colors[(size_t(ci) * N + B.ids[l]) * 3 + k] = s[k][l];
        }
    }
}

template <int DEG>
void sh_bwd(int C, int N, int K0, int K1, const float *means, const float *campos, const float *dc,
            const float *rest, const int32_t *radii, const float *v_colors, float *v_dc, float *v_rest,
            float *v_means) {
    constexpr int NB = (DEG + 1) * (DEG + 1);
    const std::vector<int32_t> ids = visible_ids(C, N, radii);
    const int nv = int(ids.size()), n_blocks = (nv + BL - 1) / BL;
    // Gaussians culled in every camera get zero gradients (written here), the others theirs below
    std::vector<uint8_t> listed(static_cast<size_t>(N), 0);
    for (int32_t g : ids) listed[g] = 1;
#pragma omp parallel num_threads(threads_for(N))
    {
#pragma omp for schedule(static) nowait
        for (int g = 0; g < N; ++g) {
            if (listed[g]) continue;
            std::fill(v_dc + size_t(g) * K0 * 3, v_dc + size_t(g + 1) * K0 * 3, 0.0f);
            if (v_rest) std::fill(v_rest + size_t(g) * K1 * 3, v_rest + size_t(g + 1) * K1 * 3, 0.0f);
            v_means[3 * size_t(g)] = v_means[3 * size_t(g) + 1] = v_means[3 * size_t(g) + 2] = 0.0f;
        }
#pragma omp for schedule(static)
        for (int bi = 0; bi < n_blocks; ++bi) {
            Block B;
            B.ids = ids.data() + bi * BL;
            B.n = std::min(BL, nv - bi * BL);
            B.load<NB>(means, K0, K1, dc, rest);
            alignas(64) float vcf[16][3][BL] = {};  // dL/dcoeffs, summed over cameras in order
            alignas(64) float vm[3][BL] = {};
            for (int ci = 0; ci < C; ++ci) {
                B.view<DEG>(campos + 3 * ci, radii, N, ci);
                alignas(64) float s[3][BL], vk[3][BL], vb[16][BL], vu[3][BL];
                B.colour<NB>(s);
                for (int k = 0; k < 3; ++k)
                    LANES {
                        const float vc = v_colors[(size_t(ci) * N + B.lane_g(l)) * 3 + k];
                        vk[k][l] = (s[k][l] >= 0.0f ? vc : 0.0f) * B.vis[l];  // clamp_min(., 0) passes where >= 0
                    }
                for (int b = 0; b < NB; ++b) {
                    for (int k = 0; k < 3; ++k) LANES vcf[b][k][l] += B.Y[b][l] * vk[k][l];
                    LANES vb[b][l] = vk[0][l] * B.cf[b][0][l] + vk[1][l] * B.cf[b][1][l] + vk[2][l] * B.cf[b][2][l];
                }
                dir_grad<DEG>(B, vb, vu[0], vu[1], vu[2]);
                LANES {
                    const float dot = vu[0][l] * B.x[l] + vu[1][l] * B.y[l] + vu[2][l] * B.z[l];
                    vm[0][l] += (vu[0][l] - B.x[l] * dot) * B.inv[l];
                    vm[1][l] += (vu[1][l] - B.y[l] * dot) * B.inv[l];
                    vm[2][l] += (vu[2][l] - B.z[l] * dot) * B.inv[l];
                }
            }
            for (int l = 0; l < B.n; ++l) {  // (bands above the degree get 0)
                const size_t g = size_t(B.ids[l]);
                for (int b = 0; b < K0; ++b)
                    for (int k = 0; k < 3; ++k) v_dc[(g * K0 + b) * 3 + k] = b < NB ? vcf[b][k][l] : 0.0f;
                if (v_rest)
                    for (int b = 0; b < K1; ++b)
                        for (int k = 0; k < 3; ++k)
                            v_rest[(g * K1 + b) * 3 + k] = K0 + b < NB ? vcf[K0 + b][k][l] : 0.0f;
                for (int i = 0; i < 3; ++i) v_means[3 * g + i] = vm[i][l];
            }
        }
    }
}

#undef LANES

}  // namespace

extern "C" {

// Colours of the Gaussians from SH coefficients split in two arrays (so the trainer's DC and
// higher bands need no concatenation): band b of Gaussian g is dc[g, b] for b < K0 and
// rest[g, b - K0] otherwise (rest may be null when K1 = 0).  Only Gaussians visible in a
// camera (radii[c, g] != 0; radii may be null = all) get a colour; the others get 0, which the
// compositor never reads (it skips culled Gaussians).
// colors [C,N,3] = clamp_min(sum_b Y_b(normalise(mean - campos)) coeff_b + 0.5, 0), campos the
// centres of the cameras viewmats [C, 16]
void rd_sh_fwd(int C, int N, int K0, int K1, int degree, const float *means, const float *viewmats,
               const float *dc, const float *rest, const int32_t *radii, float *colors) {
    const std::vector<float> cams = camera_centres(C, viewmats);
    const float *cp = cams.data();
    switch (degree) {
        case 0: sh_fwd<0>(C, N, K0, K1, means, cp, dc, rest, radii, colors); break;
        case 1: sh_fwd<1>(C, N, K0, K1, means, cp, dc, rest, radii, colors); break;
        case 2: sh_fwd<2>(C, N, K0, K1, means, cp, dc, rest, radii, colors); break;
        default: sh_fwd<3>(C, N, K0, K1, means, cp, dc, rest, radii, colors); break;
    }
}

// The Gaussians seen by at least one of C cameras (radii [C,N,2], both radii above zero: gsplat's
// test; the projection zeroes the two together), ascending, into rows [N]; returns how many.
int rd_visible_rows(int C, int N, const int32_t *radii, int32_t *rows) {
    int n = 0;
    for (int g = 0; g < N; ++g) {
        bool seen = false;
        for (int ci = 0; ci < C && !seen; ++ci) {
            const size_t o = size_t(ci) * N + g;
            seen = radii[2 * o] > 0 && radii[2 * o + 1] > 0;
        }
        if (seen) rows[n++] = g;
    }
    return n;
}

// v_colors [C,N,3] -> v_dc [N,K0,3], v_rest [N,K1,3] (if rest), v_means [N,3]; all
// overwritten (zero where not visible or above the degree); cameras summed in order.
void rd_sh_bwd(int C, int N, int K0, int K1, int degree, const float *means, const float *viewmats,
               const float *dc, const float *rest, const int32_t *radii, const float *v_colors, float *v_dc,
               float *v_rest, float *v_means) {
    const std::vector<float> cams = camera_centres(C, viewmats);
    const float *cp = cams.data();
    switch (degree) {
        case 0: sh_bwd<0>(C, N, K0, K1, means, cp, dc, rest, radii, v_colors, v_dc, v_rest, v_means); break;
        case 1: sh_bwd<1>(C, N, K0, K1, means, cp, dc, rest, radii, v_colors, v_dc, v_rest, v_means); break;
        case 2: sh_bwd<2>(C, N, K0, K1, means, cp, dc, rest, radii, v_colors, v_dc, v_rest, v_means); break;
        default: sh_bwd<3>(C, N, K0, K1, means, cp, dc, rest, radii, v_colors, v_dc, v_rest, v_means); break;
    }
}

}  // extern "C"
