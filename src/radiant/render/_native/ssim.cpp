// Fused L1 and SSIM of channel-last images: values and the SSIM gradient in one streaming pass.
//
// Mean SSIM (Wang et al. 2004, population covariances) of x, y [B, H, W, C] with a separable
// window `taps` [2R+1] (symmetric), zero padding:
//   mu = G*x, e11 = G*(x x), ... (G = horizontal then vertical blur),
//   m = (2 mu1 mu2 + c1)(2 s12 + c2) / ((mu1^2 + mu2^2 + c1)(s11 + s22 + c2)),
//   ssim[b] = mean of m over the pixels [crop, H - crop) x [crop, W - crop) and all channels,
//   l1[b] = mean of |x - y| over all pixels and channels.
// crop = 0 is the 'same' (zero padded) SSIM of 3DGS; crop = R the 'valid' one of scikit-image.
//
// With g = 1/n inside the crop (0 outside), A1 = 2 mu1 mu2 + c1, A2 = 2 s12 + c2,
// B1 = mu1^2 + mu2^2 + c1, B2 = s11 + s22 + c2:
//   dm/dmu1 = (2 mu2 (A2 - A1) - 2 mu1 m (B2 - B1)) / (B1 B2), dm/de11 = -m / B2,
//   dm/de12 = 2 A1 / (B1 B2),
//   dssim/dx = G*(g dm/dmu1) + 2 x G*(g dm/de11) + y G*(g dm/de12)   (G is self-adjoint).
// ssim is one number per image, so its gradient is formed with the forward when asked for (no
// saved blur planes; the backward only scales it).  Rows stream through three stages, each
// holding the 2R+1 rows it needs in a ring (a few hundred KiB, L2-resident at any image size):
//   1. input row i: x, y, xx, yy, xy blurred along the row (rows are interleaved W*C floats, so
//      the taps step by C floats);
//   2. row i - R: blurred down the column, the SSIM map row and its three dm terms, those blurred
//      along the row;
//   3. row i - 2R: blurred down the column -> the gradient row.
// Images are cut into bands of rows (one task each, with halos of 2R rows); per-row sums are
// added in row order in double, so every result is the same for any thread count.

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
inline vf ld(const float *p) {
    vf v;
    std::memcpy(&v, p, sizeof(vf));
    return v;
}
inline void st(float *p, vf v) { std::memcpy(p, &v, sizeof(vf)); }
inline float lane_sum(vf v) {  // in lane order: deterministic
    float s = 0.0f;
    for (int i = 0; i < LW; ++i) s += v[i];
    return s;
}

struct Image {
    int H, W, C, R, crop;
    const float *taps;
    float c1, c2, g;  // g = 1 / (pixels in the crop x channels)
};

// One band's buffers: rows of n = W*C floats, padded to np (ncv vectors of LW).  The rings are
// column-major: [quantity][column vector][slot][LW], each row held twice (slots r mod (2R+1)
// and that + 2R+1), so the column window of a vector is 2R+1 consecutive vectors, loaded
// from one pointer at fixed offsets.  The `pad` rows carry R*C zeros on each side for the blur
// along the row.
struct Band {
    int n, np, ncv, padw, wn;
    Buf<float> ring1, ring2;  // every row is written before it is read
    std::vector<float> pad, colw;
    Band(const Image &im) {
        n = im.W * im.C;
        np = (n + LW - 1) / LW * LW;
        ncv = np / LW;
        padw = im.R * im.C;
        wn = 2 * im.R + 1;
        ring1.resize(size_t(2 * wn) * 5 * np);
        ring2.resize(size_t(2 * wn) * 3 * np);
        pad.assign(size_t(5) * (np + 2 * padw + LW), 0.0f);
        colw.assign(np, 0.0f);  // 1 inside the crop's columns, 0 outside and past the row
        for (int i = im.crop * im.C; i < (im.W - im.crop) * im.C; ++i) colw[i] = 1.0f;
    }
    float *pad_row(int q) { return pad.data() + size_t(q) * (np + 2 * padw + LW) + padw; }
    // quantity q, column vector 0, the slot of `row` (column vectors are 2 wn LW apart)
    float *at(Buf<float> &ring, int q, int row) { return ring.data() + (size_t(q) * ncv * 2 * wn + row % wn) * LW; }
};

// sum_k t[k] w[k LW] over a column window of NT consecutive ring vectors (NT = 2R+1 known at
// compile time: the taps stay in registers, the loads are at fixed offsets of one pointer).
template <int NT>
inline vf window_sum(const vf *t, const float *w) {
    vf acc = t[0] * ld(w);
    for (int k = 1; k < NT; ++k) acc += t[k] * ld(w + k * LW);
    return acc;
}

// out(i) = sum_k taps[k] in[i + (k - R) C] for the vectors i < np, written to both ring slots
// (out + v * 2 wn LW and that + wn LW for vector v); `in` has R*C zeros before and after the row.
// RT > 0: R = RT at compile time (the loops unroll, the taps stay in registers).
template <int RT>
inline void blur_row(const float *in, int np, int R, int C, const vf *tv, float *out, int wn) {
    if (RT > 0) R = RT;
    const float *p0 = in - R * C;
    const size_t step = size_t(2 * wn) * LW, dup = size_t(wn) * LW;
    for (int i = 0; i < np; i += LW, out += step) {
        vf acc = splat(0.0f);
        for (int k = 0; k <= 2 * R; ++k) acc += tv[k] * ld(p0 + i + k * C);
        st(out, acc);
        st(out + dup, acc);
    }
}

// Rows [y0, y1) of one image: their part of the SSIM sum (rows inside the crop) and, when
// grad != null, their rows of dssim/dx.  row_ssim[y] is written for the band's crop rows.
template <int RT>
void ssim_band(const Image &im, const float *x, const float *y, int y0, int y1, float *grad, double *row_ssim) {
    const int H = im.H, R = RT > 0 ? RT : im.R, C = im.C;
    Band b(im);
    const int n = b.n, np = b.np, wn = b.wn;
    vf tv[2 * 15 + 1];
    for (int k = 0; k < wn; ++k) tv[k] = splat(im.taps[k]);
    const int lo = std::max(im.crop, 0), hi = H - im.crop;  // rows of the SSIM map
    const int s2a = std::max(grad ? y0 - R : y0, lo), s2b = std::min(grad ? y1 + R : y1, hi);
    if (s2a >= s2b && !grad) return;
    const int s1a = std::max(0, s2a - R), s1b = std::min(H, s2b + R);
    const int t_end = std::max({s1b - 1, s2b - 1 + R, grad ? y1 - 1 + 2 * R : 0});
    for (int i = s1a; i <= t_end; ++i) {
        if (i < s1b) {  // stage 1
            const float *xr = x + size_t(i) * n, *yr = y + size_t(i) * n;
            float *p[5];
            for (int q = 0; q < 5; ++q) p[q] = b.pad_row(q);
            for (int k = 0; k < n; k += LW) {  // (the pad rows have room for a whole last vector)
                vf a, e;
                if (k + LW <= n) {
                    a = ld(xr + k);
                    e = ld(yr + k);
                } else {
                    a = e = splat(0.0f);
                    for (int l = 0; l < n - k; ++l) {
                        a[l] = xr[k + l];
                        e[l] = yr[k + l];
                    }
                }
                st(p[0] + k, a);
                st(p[1] + k, e);
                st(p[2] + k, a * a);
                st(p[3] + k, e * e);
                st(p[4] + k, a * e);
            }
            for (int q = 0; q < 5; ++q) blur_row<RT>(p[q], np, R, C, tv, b.at(b.ring1, q, i), wn);
        }
        const int j = i - R;
        if (j >= s2a && j < s2b) {  // stage 2
            const int k0 = std::max(-R, -j), k1 = std::min(R, H - 1 - j), nk = k1 - k0 + 1;
            const size_t step = size_t(2 * wn) * LW, qstep = size_t(b.ncv) * step;
            const float *win = b.at(b.ring1, 0, j + k0);  // nk consecutive slots from row j + k0
            const vf *tk = tv + R + k0;
            float *d0 = b.pad_row(0), *d1 = b.pad_row(1), *d2 = b.pad_row(2);
            const bool own = j >= y0 && j < y1;
            vf rsum = splat(0.0f);
            const bool full = RT > 0 && nk == 2 * RT + 1;  // (the usual case: no image border in the window)
            vf tr[2 * (RT > 0 ? RT : 0) + 1];
            for (int k = 0; k < 2 * (RT > 0 ? RT : 0) + 1; ++k) tr[k] = tv[k];
            for (int c = 0; c < np; c += LW) {
                vf v[5];
                const float *w = win + size_t(c / LW) * step;
                if (full) {
                    for (int q = 0; q < 5; ++q) v[q] = window_sum<2 * (RT > 0 ? RT : 0) + 1>(tr, w + q * qstep);
                } else {
                    for (int q = 0; q < 5; ++q) {
                        vf acc = splat(0.0f);
                        for (int k = 0; k < nk; ++k) acc += tk[k] * ld(w + q * qstep + k * LW);
                        v[q] = acc;
                    }
                }
                const vf m1 = v[0], m2 = v[1];
                const vf s11 = v[2] - m1 * m1, s22 = v[3] - m2 * m2, s12 = v[4] - m1 * m2;
                const vf A1 = 2.0f * m1 * m2 + im.c1, A2 = 2.0f * s12 + im.c2;
                const vf B1 = m1 * m1 + m2 * m2 + im.c1, B2 = s11 + s22 + im.c2;
                const vf inv = 1.0f / (B1 * B2);
                const vf m = A1 * A2 * inv;
                const vf cw = ld(b.colw.data() + c);
                if (own) rsum += cw * m;
                if (grad) {
                    const vf gw = im.g * cw;
                    st(d0 + c, gw * (2.0f * m2 * (A2 - A1) - 2.0f * m1 * m * (B2 - B1)) * inv);
                    st(d1 + c, gw * (-m * B1 * inv));  // -m / B2
                    st(d2 + c, gw * 2.0f * A1 * inv);
                }
            }
            if (own) row_ssim[j] = double(lane_sum(rsum));
            if (grad)
                for (int q = 0; q < 3; ++q) {
                    float *d = b.pad_row(q);
                    std::fill(d + n, d + np + b.padw + LW, 0.0f);  // lanes past the row stay zero
                    blur_row<RT>(d, np, R, C, tv, b.at(b.ring2, q, j), wn);
                }
        }
        const int m = i - 2 * R;
        if (grad && m >= y0 && m < y1) {  // stage 3
            const int k0 = std::max(-R, s2a - m), k1 = std::min(R, s2b - 1 - m), nk = k1 - k0 + 1;
            const float *xr = x + size_t(m) * n, *yr = y + size_t(m) * n;
            float *gr = grad + size_t(m) * n;
            const size_t step = size_t(2 * wn) * LW, qstep = size_t(b.ncv) * step;
            const float *win = nk > 0 ? b.at(b.ring2, 0, m + k0) : nullptr;
            const vf *tk = tv + R + k0;
            const bool full = RT > 0 && nk == 2 * RT + 1;
            vf tr[2 * (RT > 0 ? RT : 0) + 1];
            for (int k = 0; k < 2 * (RT > 0 ? RT : 0) + 1; ++k) tr[k] = tv[k];
            for (int c = 0; c < n; c += LW) {
                vf a[3] = {};
                const float *w = win + size_t(c / LW) * step;
                if (full) {
                    for (int q = 0; q < 3; ++q) a[q] = window_sum<2 * (RT > 0 ? RT : 0) + 1>(tr, w + q * qstep);
                } else {
                    for (int q = 0; q < 3; ++q)
                        for (int k = 0; k < nk; ++k) a[q] += tk[k] * ld(w + q * qstep + k * LW);
                }
                if (c + LW <= n) {
                    st(gr + c, a[0] + 2.0f * ld(xr + c) * a[1] + ld(yr + c) * a[2]);
                } else {
                    for (int l = 0; l < n - c; ++l) gr[c + l] = a[0][l] + 2.0f * xr[c + l] * a[1][l] + yr[c + l] * a[2][l];
                }
            }
        }
    }
}

}  // namespace

extern "C" {

// x, y [B,H,W,C] -> l1 [B], ssim [B]; grad [B,H,W,C] = dssim/dx when not null.  Returns 0, or 1
// (writing nothing) unless 0 <= R <= 15 and the taps are symmetric.
int rd_l1_ssim_fwd(int B, int H, int W, int C, int R, const float *taps, const float *x, const float *y,
                   float c1, float c2, int crop, float *l1_out, float *ssim_out, float *grad) {
    if (R < 0 || R > 15) return 1;
    for (int k = 0; k < R; ++k)
        if (taps[k] != taps[2 * R - k]) return 1;
    const size_t HWC = size_t(H) * W * C;
    const double n_crop = double(H - 2 * crop) * double(W - 2 * crop) * C;
    Image im{H, W, C, R, crop, taps, c1, c2, float(1.0 / n_crop)};
    // bands of at least 4R rows (their halos are 2R each side), one per thread per image
    const int nt = threads_for(int64_t(B) * HWC / 16);
    const int bands = std::max(1, std::min(nt, H / std::max(4 * R, 1)));
    std::vector<double> row_ssim(size_t(B) * H, 0.0), row_l1(size_t(B) * H, 0.0);
#pragma omp parallel for num_threads(nt) schedule(dynamic, 1)
    for (int task = 0; task < B * bands; ++task) {
        const int bi = task / bands, band = task % bands;
        const int y0 = int(int64_t(H) * band / bands), y1 = int(int64_t(H) * (band + 1) / bands);
        const float *xb = x + bi * HWC, *yb = y + bi * HWC;
        float *gb = grad ? grad + bi * HWC : nullptr;
        double *rs = row_ssim.data() + size_t(bi) * H;
        if (R == 5)  // the 11-tap window of the training loss and the metric
            ssim_band<5>(im, xb, yb, y0, y1, gb, rs);
        else
            ssim_band<0>(im, xb, yb, y0, y1, gb, rs);
        const int n = W * C;
        for (int r = y0; r < y1; ++r) {
            vf acc = splat(0.0f);
            int k = 0;
            for (; k + LW <= n; k += LW) {
                const vf d = ld(xb + size_t(r) * n + k) - ld(yb + size_t(r) * n + k);
                acc += d < 0.0f ? -d : d;
            }
            float tail = 0.0f;
            for (; k < n; ++k) tail += std::fabs(xb[size_t(r) * n + k] - yb[size_t(r) * n + k]);
            row_l1[size_t(bi) * H + r] = double(lane_sum(acc)) + double(tail);
        }
    }
    for (int bi = 0; bi < B; ++bi) {
        double s = 0.0, l = 0.0;
        for (int r = 0; r < H; ++r) {
            s += row_ssim[size_t(bi) * H + r];
            l += row_l1[size_t(bi) * H + r];
        }
        ssim_out[bi] = float(s / n_crop);
        l1_out[bi] = float(l / double(HWC));
    }
    return 0;
}

// v_x [B,H,W,C] = v_l1[b] sign(x - y) / (H W C) + v_ssim[b] grad (overwritten); v_l1 or
// v_ssim may be null (zero).
void rd_l1_ssim_bwd(int B, int H, int W, int C, const float *x, const float *y, const float *grad,
                    const float *v_l1, const float *v_ssim, float *v_x) {
    const size_t HWC = size_t(H) * W * C;
    const int nt = threads_for(int64_t(B) * HWC / 16);
#pragma omp parallel for num_threads(nt) schedule(static)
    for (int64_t r = 0; r < int64_t(B) * H; ++r) {
        const int bi = int(r / H);
        const float gl = v_l1 ? float(double(v_l1[bi]) / double(HWC)) : 0.0f;
        const float gs = v_ssim ? v_ssim[bi] : 0.0f;
        const size_t o = size_t(r) * W * C;
        for (size_t k = o; k < o + size_t(W) * C; ++k) {
            const float d = x[k] - y[k];
            const float sgn = d > 0.0f ? 1.0f : (d < 0.0f ? -1.0f : 0.0f);
            v_x[k] = gl * sgn + (v_ssim ? gs * grad[k] : 0.0f);
        }
    }
}

}  // extern "C"
