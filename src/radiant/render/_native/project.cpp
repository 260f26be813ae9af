// EWA projection of 3D Gaussians into pinhole cameras, and its vector-Jacobian product.
// One Gaussian per iteration (independent, so any thread split gives the same result).

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "common.h"

namespace rd {
namespace {

struct Cam {
    float R[9], t[3], fx, fy, cx, cy;
};

inline Cam load_cam(const float *viewmat, const float *K) {
    Cam c;
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) c.R[3 * i + j] = viewmat[4 * i + j];
        c.t[i] = viewmat[4 * i + 3];
    }
    c.fx = K[0];
    c.fy = K[4];
    c.cx = K[2];
    c.cy = K[5];
    return c;
}

inline void quat_to_rot(const float q[4], float R[9]) {
    const float w = q[0], x = q[1], y = q[2], z = q[3];
    R[0] = 1.f - 2.f * (y * y + z * z);
    R[1] = 2.f * (x * y - w * z);
    R[2] = 2.f * (x * z + w * y);
    R[3] = 2.f * (x * y + w * z);
    R[4] = 1.f - 2.f * (x * x + z * z);
    R[5] = 2.f * (y * z - w * x);
    R[6] = 2.f * (x * z - w * y);
    R[7] = 2.f * (y * z + w * x);
    R[8] = 1.f - 2.f * (x * x + y * y);
}

// Sigma = R S S R^T (world), R from the normalised quaternion.
inline void covar3d(const float *quat, const float *scale, float qn[4], float Rq[9], float M[9],
                    float Sig[9], float &qnorm) {
    qnorm = std::sqrt(quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] + quat[3] * quat[3]);
    const float inv = 1.0f / qnorm;
    for (int i = 0; i < 4; ++i) qn[i] = quat[i] * inv;
    quat_to_rot(qn, Rq);
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) M[3 * i + j] = Rq[3 * i + j] * scale[j];
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            float s = 0;
            for (int k = 0; k < 3; ++k) s += M[3 * i + k] * M[3 * j + k];
            Sig[3 * i + j] = s;
        }
}

// A B (3x3 row major)
inline void mm3(const float *A, const float *B, float *O) {
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            float s = 0;
            for (int k = 0; k < 3; ++k) s += A[3 * i + k] * B[3 * k + j];
            O[3 * i + j] = s;
        }
}
// A B^T
inline void mmt3(const float *A, const float *B, float *O) {
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            float s = 0;
            for (int k = 0; k < 3; ++k) s += A[3 * i + k] * B[3 * j + k];
            O[3 * i + j] = s;
        }
}
// A^T B
inline void mtm3(const float *A, const float *B, float *O) {
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            float s = 0;
            for (int k = 0; k < 3; ++k) s += A[3 * k + i] * B[3 * k + j];
            O[3 * i + j] = s;
        }
}

struct ProjOut {
    float mc[3];      // camera-space mean
    float Sc[9];      // camera-space covariance
    float J[6];       // 2x3 Jacobian (row major)
    float cov2[3];    // dilated 2D covariance a, b, c
    float conic[3];
    float mean2d[2];
    bool clamp_x, clamp_y;
};

inline void fov_limits(const Cam &c, int W, int H, float &lxp, float &lxn, float &lyp, float &lyn) {
    const float tan_fovx = 0.5f * W / c.fx, tan_fovy = 0.5f * H / c.fy;
    lxp = (W - c.cx) / c.fx + 0.3f * tan_fovx;
    lxn = c.cx / c.fx + 0.3f * tan_fovx;
    lyp = (H - c.cy) / c.fy + 0.3f * tan_fovy;
    lyn = c.cy / c.fy + 0.3f * tan_fovy;
}


// Whether entry o of radii [C*N, 2] is culled (both radii 0); radii == null: nothing is.
inline bool culled(const int32_t *radii, size_t o) { return radii && radii[2 * o] <= 0 && radii[2 * o + 1] <= 0; }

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
    for (int ci = 0; ci < C; ++ci) {
        const Cam cam = load_cam(viewmats + 16 * ci, Ks + 9 * ci);
        float lxp, lxn, lyp, lyn;
        fov_limits(cam, W, H, lxp, lxn, lyp, lyn);
#pragma omp parallel for num_threads(threads_for(N)) schedule(static)
        for (int g = 0; g < N; ++g) {
            const size_t o = size_t(ci) * N + g;
            radii[2 * o] = 0;
            radii[2 * o + 1] = 0;
            means2d[2 * o] = 0;
            means2d[2 * o + 1] = 0;
            depths[o] = 0;
            conics[3 * o] = conics[3 * o + 1] = conics[3 * o + 2] = 0;
            const float *m = means + 3 * size_t(g);
            float mc[3];
            for (int i = 0; i < 3; ++i)
                mc[i] = cam.R[3 * i] * m[0] + cam.R[3 * i + 1] * m[1] + cam.R[3 * i + 2] * m[2] + cam.t[i];
            depths[o] = mc[2];
            if (!(mc[2] >= near_plane && mc[2] <= far_plane)) continue;
            const float x = mc[0], y = mc[1], z = mc[2];
            const float rz = 1.0f / z, rz2 = rz * rz;
            const float ux = std::min(lxp, std::max(-lxn, x * rz)), uy = std::min(lyp, std::max(-lyn, y * rz));
            const float tx = z * ux, ty = z * uy;
            const float u = cam.fx * x * rz + cam.cx, v = cam.fy * y * rz + cam.cy;
            {
                // Conservative early cull, before the covariance (most Gaussians of a large scene
                // are off-screen): radius <= ceil(3.33 sqrt(lmax(J Sigma J^T) + eps2d)) and
                // lmax(J Sigma J^T) <= ||J||_F^2 max(scale)^2 with ||J||_F^2 below.  With a margin
                // for rounding, a Gaussian culled here is one the exact test below culls too.
                const float *sc = scales + 3 * size_t(g);
                const float smax = std::max(std::fabs(sc[0]), std::max(std::fabs(sc[1]), std::fabs(sc[2])));
                const float fxz = cam.fx * rz, fyz = cam.fy * rz;
                const float jf2 = fxz * fxz * (1.0f + ux * ux) + fyz * fyz * (1.0f + uy * uy);
                const float rb = 3.33f * std::sqrt(jf2 * smax * smax + eps2d) * 1.001f + 1.0f;
                if (u + rb <= 0 || u - rb >= W || v + rb <= 0 || v - rb >= H) continue;
            }
            float qn[4], Rq[9], M[9], Sig[9], qnorm;
            covar3d(quats + 4 * size_t(g), scales + 3 * size_t(g), qn, Rq, M, Sig, qnorm);
            float tmp[9], Sc[9];
            mm3(cam.R, Sig, tmp);
            mmt3(tmp, cam.R, Sc);
            const float J[6] = {cam.fx * rz, 0.f, -cam.fx * tx * rz2, 0.f, cam.fy * rz, -cam.fy * ty * rz2};
            // cov2 = J Sc J^T
            float JS[6];
            for (int i = 0; i < 2; ++i)
                for (int j = 0; j < 3; ++j)
                    JS[3 * i + j] = J[3 * i] * Sc[j] + J[3 * i + 1] * Sc[3 + j] + J[3 * i + 2] * Sc[6 + j];
            float a = JS[0] * J[0] + JS[1] * J[1] + JS[2] * J[2];
            float b = JS[0] * J[3] + JS[1] * J[4] + JS[2] * J[5];
            float c = JS[3] * J[3] + JS[4] * J[4] + JS[5] * J[5];
            a += eps2d;
            c += eps2d;
            const float det = a * c - b * b;
            if (!(det > 0.f)) continue;
            const float o_ = opac[g];
            if (o_ < ALPHA_THRESHOLD) continue;
            const float extend = std::min(3.33f, std::sqrt(2.0f * std::log(o_ / ALPHA_THRESHOLD)));
            const float rx = std::ceil(extend * std::sqrt(a));
            const float ry = std::ceil(extend * std::sqrt(c));
            if (rx <= radius_clip && ry <= radius_clip) continue;
            if (u + rx <= 0 || u - rx >= W || v + ry <= 0 || v - ry >= H) continue;
            const float idet = 1.0f / det;
            radii[2 * o] = int32_t(rx);
            radii[2 * o + 1] = int32_t(ry);
            means2d[2 * o] = u;
            means2d[2 * o + 1] = v;
            conics[3 * o] = c * idet;
            conics[3 * o + 1] = -b * idet;
            conics[3 * o + 2] = a * idet;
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
    std::vector<float> lims(4 * size_t(C));
    for (int ci = 0; ci < C; ++ci) {
        cams[ci] = load_cam(viewmats + 16 * ci, Ks + 9 * ci);
        fov_limits(cams[ci], W, H, lims[4 * ci], lims[4 * ci + 1], lims[4 * ci + 2], lims[4 * ci + 3]);
    }
#pragma omp parallel for num_threads(threads_for(N)) schedule(static)
    for (int g = 0; g < N; ++g) {
        float vm[3] = {0, 0, 0}, vq[4] = {0, 0, 0, 0}, vs[3] = {0, 0, 0};
        float qn[4], Rq[9], M[9], Sig[9], qnorm;
        bool have_cov = false;
        float vSig[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
        const float *m = means + 3 * size_t(g);
        for (int ci = 0; ci < C; ++ci) {
            const size_t o = size_t(ci) * N + g;
            if (culled(radii, o)) continue;
            const Cam &cam = cams[ci];
            const float lxp = lims[4 * ci], lxn = lims[4 * ci + 1], lyp = lims[4 * ci + 2],
                        lyn = lims[4 * ci + 3];
            if (!have_cov) {
                covar3d(quats + 4 * size_t(g), scales + 3 * size_t(g), qn, Rq, M, Sig, qnorm);
                have_cov = true;
            }
            float mc[3];
            for (int i = 0; i < 3; ++i)
                mc[i] = cam.R[3 * i] * m[0] + cam.R[3 * i + 1] * m[1] + cam.R[3 * i + 2] * m[2] + cam.t[i];
            float tmp[9], Sc[9];
            mm3(cam.R, Sig, tmp);
            mmt3(tmp, cam.R, Sc);
            const float x = mc[0], y = mc[1], z = mc[2];
            const float rz = 1.0f / z, rz2 = rz * rz, rz3 = rz2 * rz;
            const float xr = x * rz, yr = y * rz;
            const bool inx = xr <= lxp && xr >= -lxn, iny = yr <= lyp && yr >= -lyn;
            const float tx = z * std::min(lxp, std::max(-lxn, xr));
            const float ty = z * std::min(lyp, std::max(-lyn, yr));
            const float J[6] = {cam.fx * rz, 0.f, -cam.fx * tx * rz2, 0.f, cam.fy * rz, -cam.fy * ty * rz2};
            float JS[6];
            for (int i = 0; i < 2; ++i)
                for (int j = 0; j < 3; ++j)
                    JS[3 * i + j] = J[3 * i] * Sc[j] + J[3 * i + 1] * Sc[3 + j] + J[3 * i + 2] * Sc[6 + j];
            const float a = JS[0] * J[0] + JS[1] * J[1] + JS[2] * J[2] + eps2d;
            const float b = JS[0] * J[3] + JS[1] * J[4] + JS[2] * J[5];
            const float c = JS[3] * J[3] + JS[4] * J[4] + JS[5] * J[5] + eps2d;
            const float idet = 1.0f / (a * c - b * b);
            // conic P = inv(cov2) = [[c, -b], [-b, a]] / det
            const float P00 = c * idet, P01 = -b * idet, P11 = a * idet;
            // dL/dP as symmetric matrix: off-diagonal carries half of v_conic.y each
            const float G00 = v_conics[3 * o], G01 = 0.5f * v_conics[3 * o + 1], G11 = v_conics[3 * o + 2];
            // dL/dcov = -P G P
            const float PG00 = P00 * G00 + P01 * G01, PG01 = P00 * G01 + P01 * G11;
            const float PG10 = P01 * G00 + P11 * G01, PG11 = P01 * G01 + P11 * G11;
            const float V00 = -(PG00 * P00 + PG01 * P01);
            const float V01 = -(PG00 * P01 + PG01 * P11);
            const float V11 = -(PG10 * P01 + PG11 * P11);
            const float V[4] = {V00, V01, V01, V11};
            // dL/dSc = J^T V J
            float VJ[6];
            for (int i = 0; i < 2; ++i)
                for (int j = 0; j < 3; ++j) VJ[3 * i + j] = V[2 * i] * J[j] + V[2 * i + 1] * J[3 + j];
            float vSc[9];
            for (int i = 0; i < 3; ++i)
                for (int j = 0; j < 3; ++j) vSc[3 * i + j] = J[i] * VJ[j] + J[3 + i] * VJ[3 + j];
            // dL/dJ = 2 V J Sc
            float vJ[6];
            for (int i = 0; i < 2; ++i)
                for (int j = 0; j < 3; ++j)
                    vJ[3 * i + j] =
                        2.0f * (VJ[3 * i] * Sc[j] + VJ[3 * i + 1] * Sc[3 + j] + VJ[3 * i + 2] * Sc[6 + j]);
            // camera-space mean gradient
            const float vu = v_means2d[2 * o], vv = v_means2d[2 * o + 1];
            float vmc[3];
            vmc[0] = cam.fx * rz * vu;
            vmc[1] = cam.fy * rz * vv;
            vmc[2] = -(cam.fx * x * vu + cam.fy * y * vv) * rz2 + (v_depths ? v_depths[o] : 0.0f);
            // J00 = fx/z, J11 = fy/z, J02 = -fx tx/z^2, J12 = -fy ty/z^2 (tx = x or z*lim)
            vmc[2] += -cam.fx * rz2 * vJ[0] - cam.fy * rz2 * vJ[4];
            if (inx) {
                vmc[0] += -cam.fx * rz2 * vJ[2];
                vmc[2] += 2.0f * cam.fx * x * rz3 * vJ[2];
            } else {
                vmc[2] += cam.fx * tx * rz3 * vJ[2];
            }
            if (iny) {
                vmc[1] += -cam.fy * rz2 * vJ[5];
                vmc[2] += 2.0f * cam.fy * y * rz3 * vJ[5];
            } else {
                vmc[2] += cam.fy * ty * rz3 * vJ[5];
            }
            // world mean: mc = R m + t
            for (int j = 0; j < 3; ++j)
                vm[j] += cam.R[j] * vmc[0] + cam.R[3 + j] * vmc[1] + cam.R[6 + j] * vmc[2];
            // world covariance: Sc = R Sig R^T -> vSig += R^T vSc R
            float t1[9], t2[9];
            mtm3(cam.R, vSc, t1);
            mm3(t1, cam.R, t2);
            for (int i = 0; i < 9; ++i) vSig[i] += t2[i];
        }
        if (have_cov) {
            // Sig = M M^T -> vM = (vSig + vSig^T) M
            float vSs[9];
            for (int i = 0; i < 3; ++i)
                for (int j = 0; j < 3; ++j) vSs[3 * i + j] = vSig[3 * i + j] + vSig[3 * j + i];
            float vM[9];
            mm3(vSs, M, vM);
            const float *s = scales + 3 * size_t(g);
            float VR[9];
            for (int i = 0; i < 3; ++i)
                for (int j = 0; j < 3; ++j) {
                    VR[3 * i + j] = vM[3 * i + j] * s[j];
                    vs[j] += vM[3 * i + j] * Rq[3 * i + j];
                }
            const float w = qn[0], x = qn[1], y = qn[2], z = qn[3];
            float vqn[4];
            vqn[0] = 2.f * (-z * VR[1] + y * VR[2] + z * VR[3] - x * VR[5] - y * VR[6] + x * VR[7]);
            vqn[1] = 2.f * (y * VR[1] + z * VR[2] + y * VR[3] - 2.f * x * VR[4] - w * VR[5] + z * VR[6] +
                            w * VR[7] - 2.f * x * VR[8]);
            vqn[2] = 2.f * (-2.f * y * VR[0] + x * VR[1] + w * VR[2] + x * VR[3] + z * VR[5] - w * VR[6] +
                            z * VR[7] - 2.f * y * VR[8]);
            vqn[3] = 2.f * (-2.f * z * VR[0] - w * VR[1] + x * VR[2] + w * VR[3] - 2.f * z * VR[4] +
                            y * VR[5] + x * VR[6] + y * VR[7]);
            const float dotq = vqn[0] * w + vqn[1] * x + vqn[2] * y + vqn[3] * z;
            for (int i = 0; i < 4; ++i) vq[i] = (vqn[i] - qn[i] * dotq) / qnorm;
        }
        for (int i = 0; i < 3; ++i) v_means[3 * size_t(g) + i] = vm[i];
        for (int i = 0; i < 4; ++i) v_quats[4 * size_t(g) + i] = vq[i];
        for (int i = 0; i < 3; ++i) v_scales[3 * size_t(g) + i] = vs[i];
    }
}
}  // extern "C"
