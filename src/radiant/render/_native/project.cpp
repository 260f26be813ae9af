// EWA projection of 3D Gaussians into pinhole cameras, and its vector-Jacobian product.
//
// Gaussians go in blocks of BL, one per lane: every formula is a loop over the block's lanes
// (lane arrays), which the compiler turns into vector code.  The forward first runs a cheap
// pass over all Gaussians (camera-space centre, depth, a conservative off-screen bound) and
// takes only the survivors through the covariance; the backward takes only the Gaussians
// visible in some camera.  Each Gaussian's result depends on it alone: any thread split gives
// the same values.

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "common.h"

namespace rd {
namespace {

constexpr int BL = 16;  // Gaussians per block (lanes)
#define LANES for (int l = 0; l < BL; ++l)

struct Cam {
    float R[9], t[3], fx, fy, cx, cy;
    float lxp, lxn, lyp, lyn;  // tangent limits of the Jacobian (1.3x the half field of view)
};

Cam load_cam(const float *viewmat, const float *K, int W, int H) {
    Cam c;
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) c.R[3 * i + j] = viewmat[4 * i + j];
        c.t[i] = viewmat[4 * i + 3];
    }
    c.fx = K[0];
    c.fy = K[4];
    c.cx = K[2];
    c.cy = K[5];
    const float tan_fovx = 0.5f * W / c.fx, tan_fovy = 0.5f * H / c.fy;
    c.lxp = (W - c.cx) / c.fx + 0.3f * tan_fovx;
    c.lxn = c.cx / c.fx + 0.3f * tan_fovx;
    c.lyp = (H - c.cy) / c.fy + 0.3f * tan_fovy;
    c.lyn = c.cy / c.fy + 0.3f * tan_fovy;
    return c;
}

// Ids [0, n) split into one contiguous chunk per thread, flags -> ascending list.
std::vector<int32_t> compact(const std::vector<int32_t> &flag, int nt) {
    const int64_t n = int64_t(flag.size());
    std::vector<int64_t> start(size_t(nt) + 1, 0);
#pragma omp parallel for num_threads(nt) schedule(static, 1)
    for (int c = 0; c < nt; ++c) {
        int64_t k = 0;
        for (int64_t i = n * c / nt; i < n * (c + 1) / nt; ++i) k += flag[i];
        start[c + 1] = k;
    }
    for (int c = 0; c < nt; ++c) start[c + 1] += start[c];
    std::vector<int32_t> ids(size_t(start[nt]));
#pragma omp parallel for num_threads(nt) schedule(static, 1)
    for (int c = 0; c < nt; ++c) {
        int64_t k = start[c];
        for (int64_t i = n * c / nt; i < n * (c + 1) / nt; ++i)
            if (flag[i]) ids[k++] = int32_t(i);
    }
    return ids;
}

// Pass 1 of the forward over Gaussians [g0, g1) of one camera (outputs offset to the camera):
// depth, zeroed outputs, and a conservative early cull before the covariance (most Gaussians
// of a large scene are off-screen): radius <= ceil(3.33 sqrt(lmax(J Sigma J^T) + eps2d)) and
// lmax(J Sigma J^T) <= ||J||_F^2 max(scale)^2.  With a margin for rounding, a Gaussian culled
// here is one the exact test culls too.  (Its own function with restrict pointers and the camera
// by value, so the loop vectorises.)
void early_cull(int g0, int g1, const Cam cam, const float *__restrict means, const float *__restrict scales, int W,
                int H, float eps2d, float near_plane, float far_plane, float *__restrict depths,
                int32_t *__restrict radii, float *__restrict means2d, float *__restrict conics,
                int32_t *__restrict cand) {
    std::fill(radii + 2 * size_t(g0), radii + 2 * size_t(g1), 0);
    std::fill(means2d + 2 * size_t(g0), means2d + 2 * size_t(g1), 0.0f);
    std::fill(conics + 3 * size_t(g0), conics + 3 * size_t(g1), 0.0f);
#pragma omp simd
    for (int g = g0; g < g1; ++g) {
        const float m0 = means[3 * g], m1 = means[3 * g + 1], m2 = means[3 * g + 2];
        const float x = cam.R[0] * m0 + cam.R[1] * m1 + cam.R[2] * m2 + cam.t[0];
        const float y = cam.R[3] * m0 + cam.R[4] * m1 + cam.R[5] * m2 + cam.t[1];
        const float z = cam.R[6] * m0 + cam.R[7] * m1 + cam.R[8] * m2 + cam.t[2];
        depths[g] = z;
        const float rz = 1.0f / z;
        const float ux = std::min(cam.lxp, std::max(-cam.lxn, x * rz));
        const float uy = std::min(cam.lyp, std::max(-cam.lyn, y * rz));
        const float u = cam.fx * x * rz + cam.cx, v = cam.fy * y * rz + cam.cy;
        // max |scale| as std::max computes it, spelled out (std::max returns a reference, which
        // keeps this loop from vectorising)
        const float s0 = std::fabs(scales[3 * g]), s1 = std::fabs(scales[3 * g + 1]), s2 = std::fabs(scales[3 * g + 2]);
        const float s12 = s1 < s2 ? s2 : s1;
        const float smax = s0 < s12 ? s12 : s0;
        const float fxz = cam.fx * rz, fyz = cam.fy * rz;
        const float jf2 = fxz * fxz * (1.0f + ux * ux) + fyz * fyz * (1.0f + uy * uy);
        const float rb = 3.33f * std::sqrt(jf2 * smax * smax + eps2d) * 1.001f + 1.0f;
        const bool in_z = (z >= near_plane) & (z <= far_plane);
        cand[g] = in_z & !((u + rb <= 0) | (u - rb >= W) | (v + rb <= 0) | (v - rb >= H));
    }
}

// The world covariance Sigma = M M^T, M = R(q) diag(s), of a block, in lane arrays.
struct Cov {
    alignas(64) float qn[4][BL], qnorm[BL];  // normalised quaternion (w, x, y, z) and the norm
    alignas(64) float Rq[9][BL], M[9][BL], Sig[9][BL], s[3][BL];

    void compute(const float *quats, const float *scales, const int32_t *ids, int n) {
        LANES {
            const size_t g = size_t(ids[std::min(l, n - 1)]);
            qn[0][l] = quats[4 * g];
            qn[1][l] = quats[4 * g + 1];
            qn[2][l] = quats[4 * g + 2];
            qn[3][l] = quats[4 * g + 3];
            s[0][l] = scales[3 * g];
            s[1][l] = scales[3 * g + 1];
            s[2][l] = scales[3 * g + 2];
        }
        LANES {
            const float q0 = qn[0][l], q1 = qn[1][l], q2 = qn[2][l], q3 = qn[3][l];
            const float nrm = std::sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3);
            const float inv = 1.0f / nrm;
            qnorm[l] = nrm;
            qn[0][l] = q0 * inv;
            qn[1][l] = q1 * inv;
            qn[2][l] = q2 * inv;
            qn[3][l] = q3 * inv;
        }
        LANES {
            const float w = qn[0][l], x = qn[1][l], y = qn[2][l], z = qn[3][l];
            Rq[0][l] = 1.f - 2.f * (y * y + z * z);
            Rq[1][l] = 2.f * (x * y - w * z);
            Rq[2][l] = 2.f * (x * z + w * y);
            Rq[3][l] = 2.f * (x * y + w * z);
            Rq[4][l] = 1.f - 2.f * (x * x + z * z);
            Rq[5][l] = 2.f * (y * z - w * x);
            Rq[6][l] = 2.f * (x * z - w * y);
            Rq[7][l] = 2.f * (y * z + w * x);
            Rq[8][l] = 1.f - 2.f * (x * x + y * y);
        }
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) LANES M[3 * i + j][l] = Rq[3 * i + j][l] * s[j][l];
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j)
                LANES Sig[3 * i + j][l] =
                    M[3 * i][l] * M[3 * j][l] + M[3 * i + 1][l] * M[3 * j + 1][l] + M[3 * i + 2][l] * M[3 * j + 2][l];
    }
};

// Camera-space covariance Sc = R Sig R^T of a block (tmp = R Sig kept for nothing else).
inline void camera_cov(const Cam &cam, const Cov &cv, float (*Sc)[BL]) {
    alignas(64) float tmp[9][BL];
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            LANES tmp[3 * i + j][l] = cam.R[3 * i] * cv.Sig[j][l] + cam.R[3 * i + 1] * cv.Sig[3 + j][l] +
                                      cam.R[3 * i + 2] * cv.Sig[6 + j][l];
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            LANES Sc[3 * i + j][l] = tmp[3 * i][l] * cam.R[3 * j] + tmp[3 * i + 1][l] * cam.R[3 * j + 1] +
                                     tmp[3 * i + 2][l] * cam.R[3 * j + 2];
}

// Image-plane covariance cov2 = J Sc J^T + eps2d I of lane l, with the projection's Jacobian
// J = [[J0, 0, J2], [0, J4, J5]]; returns its entries a = cov2[0][0], b = cov2[0][1], c = cov2[1][1].
// The forward and the backward pass both recompute it (inlined into their vectorised loops).
struct Cov2 {
    float a, b, c;
};
inline __attribute__((always_inline)) Cov2 image_cov(const float (*Sc)[BL], int l, float J0, float J2, float J4,
                                                     float J5, float eps2d) {
    const float JS0 = J0 * Sc[0][l] + J2 * Sc[6][l];
    const float JS1 = J0 * Sc[1][l] + J2 * Sc[7][l];
    const float JS2 = J0 * Sc[2][l] + J2 * Sc[8][l];
    const float JS4 = J4 * Sc[4][l] + J5 * Sc[7][l];
    const float JS5 = J4 * Sc[5][l] + J5 * Sc[8][l];
    return {JS0 * J0 + JS2 * J2 + eps2d, JS1 * J4 + JS2 * J5, JS4 * J4 + JS5 * J5 + eps2d};
}

// Camera-space position R m + t of Gaussian g into lane l of mc.
inline __attribute__((always_inline)) void camera_mean(const Cam &cam, const float *means, size_t g,
                                                       float (*mc)[BL], int l) {
    const float m0 = means[3 * g], m1 = means[3 * g + 1], m2 = means[3 * g + 2];
    mc[0][l] = cam.R[0] * m0 + cam.R[1] * m1 + cam.R[2] * m2 + cam.t[0];
    mc[1][l] = cam.R[3] * m0 + cam.R[4] * m1 + cam.R[5] * m2 + cam.t[1];
    mc[2][l] = cam.R[6] * m0 + cam.R[7] * m1 + cam.R[8] * m2 + cam.t[2];
}

}  // namespace
}  // namespace rd

using namespace rd;

extern "C" {

// means [N,3], quats [N,4], scales [N,3], opac [N], viewmats [C,16], Ks [C,9]
// -> radii [C,N,2] int32, means2d [C,N,2], depths [C,N], conics [C,N,3]
void rd_project_fwd(int C, int N, const float *means, const float *quats, const float *scales,
                    const float *opac, const float *viewmats, const float *Ks, int W, int H, float eps2d,
                    float near_plane, float far_plane, float radius_clip, int32_t *radii, float *means2d,
                    float *depths, float *conics) {
    const int nt = threads_for(N);
    std::vector<int32_t> cand(static_cast<size_t>(N));  // (int, as wide as the floats: the loop vectorises)
    for (int ci = 0; ci < C; ++ci) {
        const Cam cam = load_cam(viewmats + 16 * ci, Ks + 9 * ci, W, H);
        const size_t on = size_t(ci) * N;
        // 1. every Gaussian: depth, zeroed outputs, the early cull
#pragma omp parallel for num_threads(nt) schedule(static, 1)
        for (int c = 0; c < nt; ++c)
            early_cull(int(int64_t(N) * c / nt), int(int64_t(N) * (c + 1) / nt), cam, means, scales, W, H, eps2d,
                       near_plane, far_plane, depths + on, radii + 2 * on, means2d + 2 * on, conics + 3 * on,
                       cand.data());
        // 2. the survivors, in blocks: the exact test and the outputs
        const std::vector<int32_t> ids = compact(cand, nt);
        const int nc = int(ids.size()), n_blocks = (nc + BL - 1) / BL;
#pragma omp parallel for num_threads(threads_for(nc)) schedule(static)
        for (int bi = 0; bi < n_blocks; ++bi) {
            const int32_t *bid = ids.data() + bi * BL;
            const int n = std::min(BL, nc - bi * BL);
            Cov cv;
            cv.compute(quats, scales, bid, n);
            alignas(64) float Sc[9][BL], mc[3][BL], op[BL], lg[BL];
            LANES {
                const size_t g = size_t(bid[std::min(l, n - 1)]);
                camera_mean(cam, means, g, mc, l);
                op[l] = opac[g];
            }
            for (int l = 0; l < BL; ++l) lg[l] = std::log(op[l] / ALPHA_THRESHOLD);  // (a libm call)
            camera_cov(cam, cv, Sc);
            alignas(64) float out[8][BL];  // rx, ry, u, v, conic a, b, c, ok
            LANES {
                const float x = mc[0][l], y = mc[1][l], z = mc[2][l];
                const float rz = 1.0f / z, rz2 = rz * rz;
                const float ux = std::min(cam.lxp, std::max(-cam.lxn, x * rz));
                const float uy = std::min(cam.lyp, std::max(-cam.lyn, y * rz));
                const float tx = z * ux, ty = z * uy;
                const float u = cam.fx * x * rz + cam.cx, v = cam.fy * y * rz + cam.cy;
                const float J0 = cam.fx * rz, J2 = -cam.fx * tx * rz2;
                const float J4 = cam.fy * rz, J5 = -cam.fy * ty * rz2;
                const Cov2 cov2 = image_cov(Sc, l, J0, J2, J4, J5, eps2d);
                const float a = cov2.a, b = cov2.b, c = cov2.c;
                const float det = a * c - b * b;
                const float extend = std::min(3.33f, std::sqrt(2.0f * lg[l]));
                const float rx = std::ceil(extend * std::sqrt(a));
                const float ry = std::ceil(extend * std::sqrt(c));
                // (& and |, not && and ||: branch-free, so the loop vectorises)
                const bool ok = (det > 0.f) & (op[l] >= ALPHA_THRESHOLD) & !((rx <= radius_clip) & (ry <= radius_clip)) &
                                !((u + rx <= 0) | (u - rx >= W) | (v + ry <= 0) | (v - ry >= H));
                const float idet = 1.0f / det;
                out[0][l] = rx;
                out[1][l] = ry;
                out[2][l] = u;
                out[3][l] = v;
                out[4][l] = c * idet;
                out[5][l] = -b * idet;
                out[6][l] = a * idet;
                out[7][l] = ok ? 1.0f : 0.0f;
            }
            for (int l = 0; l < n; ++l) {
                if (out[7][l] == 0.0f) continue;
                const size_t o = on + bid[l];
                // saturated as CUDA's conversion does: a float radius past 2^31 converted as is is
                // undefined (INT_MIN on x86), which reads as culled and drops a screen-covering Gaussian
                radii[2 * o] = int32_t(std::min(out[0][l], 2147483520.0f));
                radii[2 * o + 1] = int32_t(std::min(out[1][l], 2147483520.0f));
                means2d[2 * o] = out[2][l];
                means2d[2 * o + 1] = out[3][l];
                conics[3 * o] = out[4][l];
                conics[3 * o + 1] = out[5][l];
                conics[3 * o + 2] = out[6][l];
            }
        }
    }
}

// Vector-Jacobian product of rd_project_fwd for visible (radii > 0) entries.
// v_means2d [C,N,2], v_depths [C,N] (may be null), v_conics [C,N,3]
// -> v_means [N,3], v_quats [N,4], v_scales [N,3] (overwritten; summed over cameras in order)
void rd_project_bwd(int C, int N, const float *means, const float *quats, const float *scales,
                    const float *viewmats, const float *Ks, int W, int H, float eps2d, const int32_t *radii,
                    const float *v_means2d, const float *v_depths, const float *v_conics, float *v_means,
                    float *v_quats, float *v_scales) {
    std::vector<Cam> cams(C);
    for (int ci = 0; ci < C; ++ci) cams[ci] = load_cam(viewmats + 16 * ci, Ks + 9 * ci, W, H);
    const int nt = threads_for(N);
    std::vector<int32_t> vis(static_cast<size_t>(N));
#pragma omp parallel for num_threads(nt) schedule(static)
    for (int g = 0; g < N; ++g) {
        bool any = false;
        for (int ci = 0; ci < C; ++ci) {
            const size_t o = size_t(ci) * N + g;
            any = any || radii[2 * o] > 0 || radii[2 * o + 1] > 0;
        }
        vis[g] = any;
        if (!any) {  // culled in every camera: zero gradients
            for (int i = 0; i < 3; ++i) v_means[3 * size_t(g) + i] = v_scales[3 * size_t(g) + i] = 0.0f;
            for (int i = 0; i < 4; ++i) v_quats[4 * size_t(g) + i] = 0.0f;
        }
    }
    const std::vector<int32_t> ids = compact(vis, nt);
    const int nv = int(ids.size()), n_blocks = (nv + BL - 1) / BL;
#pragma omp parallel for num_threads(threads_for(nv)) schedule(static)
    for (int bi = 0; bi < n_blocks; ++bi) {
        const int32_t *bid = ids.data() + bi * BL;
        const int n = std::min(BL, nv - bi * BL);
        Cov cv;
        cv.compute(quats, scales, bid, n);
        alignas(64) float vm[3][BL] = {}, vSig[9][BL] = {};
        for (int ci = 0; ci < C; ++ci) {
            const Cam cam = cams[ci];  // (a copy: loads through a reference keep the lane loops scalar)
            const size_t on = size_t(ci) * N;
            alignas(64) float Sc[9][BL], mc[3][BL], on_l[BL], G[3][BL], vmd[2][BL], vd[BL];
            LANES {
                const size_t g = size_t(bid[std::min(l, n - 1)]);
                const size_t o = on + g;
                camera_mean(cam, means, g, mc, l);
                const bool visible = l < n && (radii[2 * o] > 0 || radii[2 * o + 1] > 0);
                on_l[l] = visible ? 1.0f : 0.0f;
                G[0][l] = v_conics[3 * o];
                G[1][l] = v_conics[3 * o + 1];
                G[2][l] = v_conics[3 * o + 2];
                vmd[0][l] = v_means2d[2 * o];
                vmd[1][l] = v_means2d[2 * o + 1];
                vd[l] = v_depths ? v_depths[o] : 0.0f;
            }
            camera_cov(cam, cv, Sc);
            alignas(64) float vSc[9][BL];
            LANES {
                const float x = mc[0][l], y = mc[1][l], z = mc[2][l];
                const float rz = 1.0f / z, rz2 = rz * rz, rz3 = rz2 * rz;
                const float xr = x * rz, yr = y * rz;
                // (& rather than &&: a short-circuit branch would keep the loop scalar)
                const bool inx = (xr <= cam.lxp) & (xr >= -cam.lxn), iny = (yr <= cam.lyp) & (yr >= -cam.lyn);
                const float tx = z * std::min(cam.lxp, std::max(-cam.lxn, xr));
                const float ty = z * std::min(cam.lyp, std::max(-cam.lyn, yr));
                const float J0 = cam.fx * rz, J2 = -cam.fx * tx * rz2;
                const float J4 = cam.fy * rz, J5 = -cam.fy * ty * rz2;
                const float J1 = 0.f, J3 = 0.f;  // the Jacobian's zero entries, for the chain rule below
                const Cov2 cov2 = image_cov(Sc, l, J0, J2, J4, J5, eps2d);
                const float a = cov2.a, b = cov2.b, c = cov2.c;
                const float idet = 1.0f / (a * c - b * b);
                // conic P = inv(cov2) = [[c, -b], [-b, a]] / det
                const float P00 = c * idet, P01 = -b * idet, P11 = a * idet;
                // dL/dP as symmetric matrix: off-diagonal carries half of v_conic.y each
                const float w = on_l[l];  // 0: not visible in this camera, no contribution
                const float G00 = w * G[0][l], G01 = w * 0.5f * G[1][l], G11 = w * G[2][l];
                // dL/dcov = -P G P
                const float PG00 = P00 * G00 + P01 * G01, PG01 = P00 * G01 + P01 * G11;
                const float PG10 = P01 * G00 + P11 * G01, PG11 = P01 * G01 + P11 * G11;
                const float V00 = -(PG00 * P00 + PG01 * P01);
                const float V01 = -(PG00 * P01 + PG01 * P11);
                const float V11 = -(PG10 * P01 + PG11 * P11);
                // dL/dSc = J^T V J
                const float VJ0 = V00 * J0 + V01 * J3, VJ1 = V00 * J1 + V01 * J4, VJ2 = V00 * J2 + V01 * J5;
                const float VJ3 = V01 * J0 + V11 * J3, VJ4 = V01 * J1 + V11 * J4, VJ5 = V01 * J2 + V11 * J5;
                // (written out: a loop over local arrays here would keep the compiler from vectorising)
                const bool on = w != 0.0f;  // (w = 0: 0 * inf is not 0, so select rather than scale)
                vSc[0][l] = on ? J0 * VJ0 + J3 * VJ3 : 0.0f;
                vSc[1][l] = on ? J0 * VJ1 + J3 * VJ4 : 0.0f;
                vSc[2][l] = on ? J0 * VJ2 + J3 * VJ5 : 0.0f;
                vSc[3][l] = on ? J1 * VJ0 + J4 * VJ3 : 0.0f;
                vSc[4][l] = on ? J1 * VJ1 + J4 * VJ4 : 0.0f;
                vSc[5][l] = on ? J1 * VJ2 + J4 * VJ5 : 0.0f;
                vSc[6][l] = on ? J2 * VJ0 + J5 * VJ3 : 0.0f;
                vSc[7][l] = on ? J2 * VJ1 + J5 * VJ4 : 0.0f;
                vSc[8][l] = on ? J2 * VJ2 + J5 * VJ5 : 0.0f;
                // dL/dJ = 2 V J Sc (the entries the chain below uses)
                const float vJ0 = 2.0f * (VJ0 * Sc[0][l] + VJ1 * Sc[3][l] + VJ2 * Sc[6][l]);
                const float vJ2 = 2.0f * (VJ0 * Sc[2][l] + VJ1 * Sc[5][l] + VJ2 * Sc[8][l]);
                const float vJ4 = 2.0f * (VJ3 * Sc[1][l] + VJ4 * Sc[4][l] + VJ5 * Sc[7][l]);
                const float vJ5 = 2.0f * (VJ3 * Sc[2][l] + VJ4 * Sc[5][l] + VJ5 * Sc[8][l]);
                // camera-space mean gradient
                const float vu = w * vmd[0][l], vv = w * vmd[1][l];
                float vmc0 = cam.fx * rz * vu;
                float vmc1 = cam.fy * rz * vv;
                float vmc2 = -(cam.fx * x * vu + cam.fy * y * vv) * rz2 + w * vd[l];
                // J00 = fx/z, J11 = fy/z, J02 = -fx tx/z^2, J12 = -fy ty/z^2 (tx = x or z*lim)
                vmc2 += -cam.fx * rz2 * vJ0 - cam.fy * rz2 * vJ4;
                vmc0 += inx ? -cam.fx * rz2 * vJ2 : 0.0f;
                vmc2 += inx ? 2.0f * cam.fx * x * rz3 * vJ2 : cam.fx * tx * rz3 * vJ2;
                vmc1 += iny ? -cam.fy * rz2 * vJ5 : 0.0f;
                vmc2 += iny ? 2.0f * cam.fy * y * rz3 * vJ5 : cam.fy * ty * rz3 * vJ5;
                // world mean: mc = R m + t
                vm[0][l] += on ? cam.R[0] * vmc0 + cam.R[3] * vmc1 + cam.R[6] * vmc2 : 0.0f;
                vm[1][l] += on ? cam.R[1] * vmc0 + cam.R[4] * vmc1 + cam.R[7] * vmc2 : 0.0f;
                vm[2][l] += on ? cam.R[2] * vmc0 + cam.R[5] * vmc1 + cam.R[8] * vmc2 : 0.0f;
            }
            // world covariance: Sc = R Sig R^T -> vSig += R^T vSc R
            alignas(64) float t1[9][BL];
            for (int i = 0; i < 3; ++i)
                for (int j = 0; j < 3; ++j)
                    LANES t1[3 * i + j][l] = cam.R[i] * vSc[j][l] + cam.R[3 + i] * vSc[3 + j][l] +
                                             cam.R[6 + i] * vSc[6 + j][l];
            for (int i = 0; i < 3; ++i)
                for (int j = 0; j < 3; ++j)
                    LANES vSig[3 * i + j][l] += t1[3 * i][l] * cam.R[j] + t1[3 * i + 1][l] * cam.R[3 + j] +
                                                t1[3 * i + 2][l] * cam.R[6 + j];
        }
        // Sig = M M^T -> vM = (vSig + vSig^T) M; then scales and the normalised quaternion
        alignas(64) float vM[9][BL], vs[3][BL], vq[4][BL];
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j)
                LANES vM[3 * i + j][l] = (vSig[3 * i][l] + vSig[i][l]) * cv.M[j][l] +
                                         (vSig[3 * i + 1][l] + vSig[3 + i][l]) * cv.M[3 + j][l] +
                                         (vSig[3 * i + 2][l] + vSig[6 + i][l]) * cv.M[6 + j][l];
        LANES {
            const float s0 = cv.s[0][l], s1 = cv.s[1][l], s2 = cv.s[2][l];
            const float VR0 = vM[0][l] * s0, VR1 = vM[1][l] * s1, VR2 = vM[2][l] * s2;
            const float VR3 = vM[3][l] * s0, VR4 = vM[4][l] * s1, VR5 = vM[5][l] * s2;
            const float VR6 = vM[6][l] * s0, VR7 = vM[7][l] * s1, VR8 = vM[8][l] * s2;
            vs[0][l] = vM[0][l] * cv.Rq[0][l] + vM[3][l] * cv.Rq[3][l] + vM[6][l] * cv.Rq[6][l];
            vs[1][l] = vM[1][l] * cv.Rq[1][l] + vM[4][l] * cv.Rq[4][l] + vM[7][l] * cv.Rq[7][l];
            vs[2][l] = vM[2][l] * cv.Rq[2][l] + vM[5][l] * cv.Rq[5][l] + vM[8][l] * cv.Rq[8][l];
            const float w = cv.qn[0][l], x = cv.qn[1][l], y = cv.qn[2][l], z = cv.qn[3][l];
            const float q0 = 2.f * (-z * VR1 + y * VR2 + z * VR3 - x * VR5 - y * VR6 + x * VR7);
            const float q1 = 2.f * (y * VR1 + z * VR2 + y * VR3 - 2.f * x * VR4 - w * VR5 + z * VR6 + w * VR7 -
                                    2.f * x * VR8);
            const float q2 = 2.f * (-2.f * y * VR0 + x * VR1 + w * VR2 + x * VR3 + z * VR5 - w * VR6 + z * VR7 -
                                    2.f * y * VR8);
            const float q3 = 2.f * (-2.f * z * VR0 - w * VR1 + x * VR2 + w * VR3 - 2.f * z * VR4 + y * VR5 +
                                    x * VR6 + y * VR7);
            const float dotq = q0 * w + q1 * x + q2 * y + q3 * z;
            vq[0][l] = (q0 - w * dotq) / cv.qnorm[l];
            vq[1][l] = (q1 - x * dotq) / cv.qnorm[l];
            vq[2][l] = (q2 - y * dotq) / cv.qnorm[l];
            vq[3][l] = (q3 - z * dotq) / cv.qnorm[l];
        }
        for (int l = 0; l < n; ++l) {
            const size_t g = size_t(bid[l]);
            for (int i = 0; i < 3; ++i) v_means[3 * g + i] = vm[i][l];
            for (int i = 0; i < 4; ++i) v_quats[4 * g + i] = vq[i][l];
            for (int i = 0; i < 3; ++i) v_scales[3 * g + i] = vs[i][l];
        }
    }
}

}  // extern "C"

#undef LANES
