// Native CPU 3D Gaussian Splatting kernel (forward and backward), plain C ABI.
//
// Conventions follow gsplat 1.5.3 "classic" rasterization exactly:
//   * OpenCV camera, world-to-camera view matrices (row-major 4x4), pinhole K;
//   * EWA projection with the Jacobian's x/z, y/z clamped to 1.3x the half fov
//     (plus the principal point offset), eps2d added to the 2D covariance diagonal;
//   * culled: z outside [near, far], det <= 0, opacity < 1/255, box off-screen;
//   * radius per axis = ceil(min(3.33, sqrt(2 ln(255 o))) * sqrt(cov2d_ii));
//   * pixel (i, j) centred at (j + 0.5, i + 0.5); alpha = min(0.999, o exp(-sigma)),
//     skipped when sigma < 0 or alpha < 1/255; front to back by camera depth (ties
//     by Gaussian index); a pixel stops before the Gaussian that would bring T to
//     <= 1e-4; background added as T * bg.
//
// Structure: 16x16 tiles.  Binning is Gaussian-major: each visible Gaussian owns
// a contiguous run of "slots", one per tile of its tile rectangle (row-major).
// Slots are scattered into tile-major lists which are sorted by (depth bits, id).
// The backward pass processes one tile per task and writes each entry's partial
// gradient into that entry's slot, so per-Gaussian reduction is a contiguous
// sum in tile order: no float atomics, identical results for any thread count.
//
// Threads: OpenMP over tiles (dynamic schedule; each tile is owned by a single
// thread, so scheduling cannot change results).

#include <immintrin.h>
#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <new>
#include <vector>

namespace {

constexpr int TILE = 16;
constexpr float ALPHA_THRESHOLD = 1.0f / 255.0f;
constexpr float ALPHA_MAX = 0.999f;
constexpr float T_STOP = 1e-4f;
// Per-Gaussian loops below this size run on one thread: a parallel region costs more
// than the work, and far more when the cores are oversubscribed (threads spin at the
// barrier while a team member waits for a core).  Results do not depend on it.
constexpr int PAR_MIN_ITEMS = 16384;

// The kernel's own thread count (rd_set_num_threads), passed to every parallel region:
// OpenMP's per-thread default is also set by torch (which resets it to its own count
// inside its ops), so relying on it would make set_num_threads silently not hold.
// 0 = all processors.
int g_threads = 0;
inline int n_threads() { return g_threads > 0 ? g_threads : omp_get_num_procs(); }

struct Entry {
    uint64_t key;   // depth bits << 32 | gaussian id
    int32_t slot;   // gaussian-major slot
};

// Per camera binning + forward state kept for the backward pass.
struct CameraState {
    int n_isect = 0;
    std::vector<int32_t> tile_offsets;  // [n_tiles + 1]
    std::vector<int32_t> tile_gid;      // [n_isect] gaussian id, tile-major sorted
    std::vector<int32_t> tile_slot;     // [n_isect] slot of that entry
    std::vector<int32_t> gauss_offsets; // [N + 1] slot range per gaussian
    std::vector<int32_t> last;          // [H * W] number of list entries walked
    std::vector<float> t_final;         // [H * W]
};

struct Context {
    int C = 0, N = 0, W = 0, H = 0, D = 0;
    int tiles_x = 0, tiles_y = 0;
    std::vector<CameraState> cams;
};

// exp(x) for x <= 0 (sigma >= 0 in the compositing loops), written so that it vectorises
// (libm's expf is a scalar call inside the pixel loops).  Cody-Waite range reduction
// x = n ln2 + r, |r| <= ln2/2, then a degree-6 Taylor polynomial: relative error < 2e-7.
// Below -87 the result is clamped to exp(-87) ~ 1.6e-38, far under the 1/255 alpha cut.
inline float exp_neg(float x) {
    x = std::max(x, -87.0f);
    x = std::min(x, 88.0f);
    const float n = std::floor(x * 1.44269504088896341f + 0.5f);
    float r = x - n * 0.693145751953125f;
    r = r - n * 1.428606765330187045e-06f;
    float p = 1.0f / 720.0f;
    p = p * r + 1.0f / 120.0f;
    p = p * r + 1.0f / 24.0f;
    p = p * r + 1.0f / 6.0f;
    p = p * r + 0.5f;
    p = p * r + 1.0f;
    p = p * r + 1.0f;
    const int32_t bits = (int32_t(n) + 127) << 23;
    float scale;
    std::memcpy(&scale, &bits, 4);
    return p * scale;
}

inline void tile_rect(float mx, float my, int rx, int ry, int tiles_x, int tiles_y, int &x0, int &x1,
                      int &y0, int &y1) {
    const float tx = mx / TILE, ty = my / TILE;
    const float trx = rx / float(TILE), try_ = ry / float(TILE);
    x0 = std::min(std::max(0, int(std::floor(tx - trx))), tiles_x);
    x1 = std::min(std::max(0, int(std::ceil(tx + trx))), tiles_x);
    y0 = std::min(std::max(0, int(std::floor(ty - try_))), tiles_y);
    y1 = std::min(std::max(0, int(std::ceil(ty + try_))), tiles_y);
}

// Whether entry o of radii [C*N, 2] is culled (both radii 0); radii == null: nothing is.
inline bool culled(const int32_t *radii, size_t o) { return radii && radii[2 * o] <= 0 && radii[2 * o + 1] <= 0; }

inline uint32_t float_bits(float f) {
    uint32_t u;
    std::memcpy(&u, &f, 4);
    return u;
}

// Bins one camera's visible Gaussians into tiles and sorts each tile by depth.
void bin_camera(int N, const int32_t *radii, const float *means2d, const float *depths, int tiles_x,
                int tiles_y, CameraState &st) {
    const int n_tiles = tiles_x * tiles_y;
    st.gauss_offsets.assign(size_t(N) + 1, 0);
    std::vector<int32_t> counts(N);
#pragma omp parallel for num_threads(n_threads()) schedule(static) if (N >= PAR_MIN_ITEMS)
    for (int g = 0; g < N; ++g) {
        int c = 0;
        if (!culled(radii, size_t(g))) {
            int x0, x1, y0, y1;
            tile_rect(means2d[2 * g], means2d[2 * g + 1], radii[2 * g], radii[2 * g + 1], tiles_x, tiles_y,
                      x0, x1, y0, y1);
            c = (x1 - x0) * (y1 - y0);
        }
        counts[g] = c;
    }
    int64_t total = 0;
    for (int g = 0; g < N; ++g) {
        st.gauss_offsets[g] = int32_t(total);
        total += counts[g];
    }
    st.gauss_offsets[N] = int32_t(total);
    st.n_isect = int(total);

    // Fixed chunking (independent of the thread count) for the tile histogram.
    const int n_chunks = 64;
    const int chunk = (N + n_chunks - 1) / n_chunks;
    std::vector<int32_t> hist(size_t(n_chunks) * n_tiles, 0);
#pragma omp parallel for num_threads(n_threads()) schedule(dynamic, 1) if (N >= PAR_MIN_ITEMS)
    for (int ch = 0; ch < n_chunks; ++ch) {
        int32_t *h = hist.data() + size_t(ch) * n_tiles;
        const int g_end = std::min(N, (ch + 1) * chunk);
        for (int g = ch * chunk; g < g_end; ++g) {
            if (counts[g] == 0) continue;
            int x0, x1, y0, y1;
            tile_rect(means2d[2 * g], means2d[2 * g + 1], radii[2 * g], radii[2 * g + 1], tiles_x, tiles_y,
                      x0, x1, y0, y1);
            for (int ty = y0; ty < y1; ++ty)
                for (int tx = x0; tx < x1; ++tx) h[ty * tiles_x + tx]++;
        }
    }
    st.tile_offsets.assign(size_t(n_tiles) + 1, 0);
    // Convert histogram to write positions: tile-major, then chunk order.
    int32_t pos = 0;
    for (int t = 0; t < n_tiles; ++t) {
        st.tile_offsets[t] = pos;
        for (int ch = 0; ch < n_chunks; ++ch) {
            int32_t c = hist[size_t(ch) * n_tiles + t];
            hist[size_t(ch) * n_tiles + t] = pos;
            pos += c;
        }
    }
    st.tile_offsets[n_tiles] = pos;
    std::vector<Entry> entries(static_cast<size_t>(total));
#pragma omp parallel for num_threads(n_threads()) schedule(dynamic, 1) if (N >= PAR_MIN_ITEMS)
    for (int ch = 0; ch < n_chunks; ++ch) {
        int32_t *h = hist.data() + size_t(ch) * n_tiles;
        const int g_end = std::min(N, (ch + 1) * chunk);
        for (int g = ch * chunk; g < g_end; ++g) {
            if (counts[g] == 0) continue;
            int x0, x1, y0, y1;
            tile_rect(means2d[2 * g], means2d[2 * g + 1], radii[2 * g], radii[2 * g + 1], tiles_x, tiles_y,
                      x0, x1, y0, y1);
            const uint64_t key = (uint64_t(float_bits(depths[g])) << 32) | uint32_t(g);
            int32_t slot = st.gauss_offsets[g];
            for (int ty = y0; ty < y1; ++ty)
                for (int tx = x0; tx < x1; ++tx) {
                    int32_t p = h[ty * tiles_x + tx]++;
                    entries[p].key = key;
                    entries[p].slot = slot++;
                }
        }
    }
    st.tile_gid.resize(size_t(total));
    st.tile_slot.resize(size_t(total));
#pragma omp parallel for num_threads(n_threads()) schedule(dynamic, 4) if (total >= PAR_MIN_ITEMS)
    for (int t = 0; t < n_tiles; ++t) {
        Entry *b = entries.data() + st.tile_offsets[t];
        Entry *e = entries.data() + st.tile_offsets[t + 1];
        std::sort(b, e, [](const Entry &a, const Entry &c) { return a.key < c.key; });
        for (Entry *p = b; p < e; ++p) {
            const size_t k = size_t(p - entries.data());
            st.tile_gid[k] = int32_t(p->key & 0xffffffffu);
            st.tile_slot[k] = p->slot;
        }
    }
}

inline void row_range(float my, int ry, int py0, int &r0, int &r1) {
    // rows whose pixel centre lies within [my - ry - 1, my + ry + 1] (one pixel of slack
    // beyond the exact alpha >= 1/255 box, so rounding never drops a contributing pixel)
    const float lo = my - float(ry) - 1.5f, hi = my + float(ry) + 0.5f;
    r0 = std::max(0, int(std::ceil(lo)) - py0);
    r1 = std::min(TILE - 1, int(std::floor(hi)) - py0);
}

// Whether row offset dy = my - py can hold a pixel of this tile with alpha >= 1/255.
// On the row, sigma(dx) = A/2 (dx - dx*)^2 + s_min with dx* = -B dy / A and
// s_min = dy^2 (C - B^2 / A) / 2; alpha >= 1/255 needs sigma <= ln(255 o) = s_lim.
// s_lim carries a margin (+0.05, i.e. alpha down to 0.95/255) and the x-interval one
// pixel of slack, so a skipped row never holds a contributing pixel despite rounding.
// Forward and backward use this same test, so they always walk the same pixels.
struct RowCull {
    float half_schur;  // (C - B^2 / A) / 2
    float two_over_a;  // 2 / A
    float b_over_a;    // B / A
    float mx, s_lim, x_lo, x_hi;  // x_lo, x_hi: the tile's pixel-centre range
    bool row_live(float dy) const {
        const float s_min = dy * dy * half_schur;
        if (s_min > s_lim) return false;
        const float hw2 = (s_lim - s_min) * two_over_a;  // squared half-width of the live x range
        const float cx = mx + b_over_a * dy;             // pixel x where sigma is minimal on this row
        const float gap = std::max(x_lo - cx, cx - x_hi) - 1.0f;  // distance to the tile minus slack
        return gap <= 0.0f || gap * gap <= hw2;
    }
};

inline RowCull make_cull(float mx, float ca, float cb, float cc, float op, int px0) {
    RowCull rc;
    rc.half_schur = 0.5f * (cc - cb * cb / ca);
    rc.two_over_a = 2.0f / ca;
    rc.b_over_a = cb / ca;
    rc.mx = mx;
    rc.s_lim = std::log(std::max(op, 1e-30f) / ALPHA_THRESHOLD) + 0.05f;
    rc.x_lo = float(px0) + 0.5f;
    rc.x_hi = float(px0) + float(TILE) - 0.5f;
    return rc;
}

// A tile row (16 pixels) is held in CH = 16 / LW GCC vectors of LW lanes: one 16-lane
// vector with AVX-512, two 8-lane vectors otherwise (GCC splits an unsupported 16-lane
// type into scalar code for comparisons and selects, so LW follows the target).
// (Plain scalar loops did not auto-vectorise because of the exp and the selects.)
#if defined(__AVX512F__)
constexpr int LW = 16;
#else
constexpr int LW = 8;
#endif
constexpr int CH = TILE / LW;
typedef float vf __attribute__((vector_size(4 * LW)));
typedef int32_t vi __attribute__((vector_size(4 * LW)));
typedef float v8f __attribute__((vector_size(32)));
typedef float v4f __attribute__((vector_size(16)));
static_assert(TILE % LW == 0, "a tile row is a whole number of vectors");

inline vf splat(float x) { return vf{} + x; }
inline vi splati(int32_t x) { return vi{} + x; }

#if defined(__AVX512F__)
// exp(x), x <= 0, lane by lane: 2^(x log2 e) = 2^n 2^r with n = round(x log2 e), |r| <= 1/2,
// 2^r by Cephes' exp2f polynomial (relative error ~2e-7), 2^n applied by vscalefps (which
// also takes care of underflow, so no clamping is needed).  ~10 instructions.
inline vf exp_neg_v(vf x) {
    const vf t = x * 1.44269504088896341f;
    const vf n = (vf)__builtin_ia32_rndscaleps_mask((__m512)t, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC,
                                                    (__m512)t, (__mmask16)-1, _MM_FROUND_CUR_DIRECTION);
    const vf r = t - n;
    vf p = splat(1.535336188319500e-4f);
    p = p * r + 1.339887440266574e-3f;
    p = p * r + 9.618437357674640e-3f;
    p = p * r + 5.550332471162809e-2f;
    p = p * r + 2.402264791363012e-1f;
    p = p * r + 6.931472028550421e-1f;
    p = p * r + 1.0f;
    return (vf)__builtin_ia32_scalefps512_mask((__m512)p, (__m512)n, (__m512)p, (__mmask16)-1,
                                               _MM_FROUND_CUR_DIRECTION);
}
#else
// vector version of exp_neg (same maths, lane by lane)
inline vf exp_neg_v(vf x) {
    x = x < -87.0f ? splat(-87.0f) : x;
    x = x > 88.0f ? splat(88.0f) : x;
    const vf magic = splat(12582912.0f);  // 1.5 * 2^23: (t + magic) - magic rounds to nearest
    const vf n = (x * 1.44269504088896341f + magic) - magic;
    vf r = x - n * 0.693145751953125f;
    r = r - n * 1.428606765330187045e-06f;
    vf p = splat(1.0f / 720.0f);
    p = p * r + 1.0f / 120.0f;
    p = p * r + 1.0f / 24.0f;
    p = p * r + 1.0f / 6.0f;
    p = p * r + 0.5f;
    p = p * r + 1.0f;
    p = p * r + 1.0f;
    const vi bits = (__builtin_convertvector(n, vi) + 127) << 23;
    vf scale;
    std::memcpy(&scale, &bits, sizeof(vf));
    return p * scale;
}

#endif

// Lane sum in a fixed tree order (deterministic, a handful of shuffles).
inline float hsum8(v8f a) {
    const v4f b = __builtin_shufflevector(a, a, 0, 1, 2, 3) + __builtin_shufflevector(a, a, 4, 5, 6, 7);
    return (b[0] + b[2]) + (b[1] + b[3]);
}
inline float hsum(vf v) {
#if defined(__AVX512F__)
    return hsum8(__builtin_shufflevector(v, v, 0, 1, 2, 3, 4, 5, 6, 7) +
                 __builtin_shufflevector(v, v, 8, 9, 10, 11, 12, 13, 14, 15));
#else
    return hsum8(v);
#endif
}

inline bool any_lane(vi m) {
    const vi z = {};
    return std::memcmp(&m, &z, sizeof(m)) != 0;
}

template <int D>
void raster_tile_fwd(int tile, const Context &cx, const CameraState &st, const float *means2d,
                     const float *conics, const float *colors, const float *opac, const int32_t *radii,
                     const float *bg, float *render, float *alpha_out, int32_t *last_out, float *tfinal_out) {
    const int W = cx.W, H = cx.H;
    const int tx = tile % cx.tiles_x, ty = tile / cx.tiles_x;
    const int px0 = tx * TILE, py0 = ty * TILE;
    vf T[TILE * CH], acc[D][TILE * CH];
    vi last[TILE * CH], active[TILE * CH];
    vf pxv[CH];
    vi col_in[CH];
    for (int h = 0; h < CH; ++h)
        for (int j = 0; j < LW; ++j) {
            pxv[h][j] = float(px0 + h * LW + j) + 0.5f;
            col_in[h][j] = (px0 + h * LW + j < W) ? -1 : 0;
        }
    for (int r = 0; r < TILE; ++r)
        for (int h = 0; h < CH; ++h) {
            const int q = r * CH + h;
            T[q] = splat(1.0f);
            last[q] = splati(0);
            active[q] = (py0 + r < H) ? col_in[h] : splati(0);
            for (int c = 0; c < D; ++c) acc[c][q] = splat(0.0f);
        }
    const int kb = st.tile_offsets[tile], ke = st.tile_offsets[tile + 1];
    for (int k = kb; k < ke; ++k) {
        // every 8 entries: stop when every pixel of the tile is done
        if (((k - kb) & 7) == 7) {
            vi any = active[0];
            for (int q = 1; q < TILE * CH; ++q) any |= active[q];
            if (!any_lane(any)) break;
        }
        const int g = st.tile_gid[k];
        const float mx = means2d[2 * g], my = means2d[2 * g + 1];
        const float ca = conics[3 * g], cb = conics[3 * g + 1], cc = conics[3 * g + 2];
        const float op = opac[g];
        float col[D];
        for (int c = 0; c < D; ++c) col[c] = colors[size_t(g) * D + c];
        const vi idx1 = splati(k - kb + 1);
        vf hdx2[CH], cbdx[CH];
        for (int h = 0; h < CH; ++h) {
            const vf dx = mx - pxv[h];
            hdx2[h] = 0.5f * ca * dx * dx;
            cbdx[h] = cb * dx;
        }
        int r0, r1;
        row_range(my, radii[2 * g + 1], py0, r0, r1);
        const RowCull cull = make_cull(mx, ca, cb, cc, op, px0);
        for (int r = r0; r <= r1; ++r) {
            const float dy = my - (float(py0 + r) + 0.5f);
            if (!cull.row_live(dy)) continue;
            const float hcdy2 = 0.5f * cc * dy * dy;
            for (int h = 0; h < CH; ++h) {
                const int q = r * CH + h;
                const vf sigma = hdx2[h] + hcdy2 + cbdx[h] * dy;
                vf a = op * exp_neg_v(-sigma);
                a = a < ALPHA_MAX ? a : splat(ALPHA_MAX);
                const vi ok = active[q] & (sigma >= 0.0f) & (a >= ALPHA_THRESHOLD);
                const vf nT = T[q] * (1.0f - a);
                const vi stop = ok & (nT <= T_STOP);
                const vi use = ok & ~stop;
                const vf w = use ? a * T[q] : splat(0.0f);
                for (int c = 0; c < D; ++c) acc[c][q] += w * col[c];
                T[q] = use ? nT : T[q];
                last[q] = use ? idx1 : last[q];
                active[q] = active[q] & ~stop;
            }
        }
    }
    for (int r = 0; r < TILE; ++r) {
        const int y = py0 + r;
        if (y >= H) break;
        for (int i = 0; i < TILE; ++i) {
            const int x = px0 + i;
            if (x >= W) break;
            const int q = r * CH + i / LW, j = i % LW;
            const size_t p = size_t(y) * W + x;
            for (int c = 0; c < D; ++c) render[p * D + c] = acc[c][q][j] + (bg ? T[q][j] * bg[c] : 0.0f);
            alpha_out[p] = 1.0f - T[q][j];
            last_out[p] = last[q][j];
            tfinal_out[p] = T[q][j];
        }
    }
}

constexpr int SLOT_EXTRA = 8;  // mx, my, ca, cb, cc, op, |mx|, |my|, then D colour grads

// 1 / x for x in [0.001, 1] (1 - alpha): the hardware estimate refined by one Newton step
// (relative error ~1e-7, like the division it replaces, at a fraction of its cost).
inline vf recip_v(vf x) {
#if defined(__AVX512F__)
    vf r = (vf)__builtin_ia32_rcp14ps512_mask((vf)x, vf{}, (unsigned short)0xffff);
#elif defined(__AVX__)
    vf r = (vf)__builtin_ia32_rcpps256((v8f)x);
#else
    vf r = 1.0f / x;
#endif
    return r * (2.0f - x * r);
}

// Backward of one tile.  Per pixel it walks the entries the forward blended, last to
// first, undoing T (T /= 1 - alpha).  Per entry, with v_sigma the gradient of sigma at a
// pixel (dx = mx - px, dy = my - py):
//   dL/dmx = sum v_sigma (ca dx + cb dy),  dL/dmy = sum v_sigma (cb dx + cc dy),
//   dL/dca = sum v_sigma dx^2 / 2, dL/dcb = sum v_sigma dx dy, dL/dcc = sum v_sigma dy^2 / 2,
// so only the moments sum v_sigma {dx, dx^2, dy, dy^2, dx dy} are accumulated per pixel
// and combined once per entry.  The colour term of dL/dalpha,
// sum_c (col_c T_n - buf_c / (1 - alpha)) vr_c, keeps buf . vr (one value per pixel, where
// buf_c is the colour composited behind the entry) instead of buf per channel.
// ABS: also sum |dL/dmeans2d| per pixel (gsplat's absgrad), which needs the per-pixel terms.
template <int D, bool ABS>
void raster_tile_bwd(int tile, const Context &cx, const CameraState &st, const float *means2d,
                     const float *conics, const float *colors, const float *opac, const int32_t *radii,
                     const float *bg, const float *v_render, const float *v_alpha_img, float *slots) {
    constexpr int S = SLOT_EXTRA + D;
    const int W = cx.W, H = cx.H;
    const int tx = tile % cx.tiles_x, ty = tile / cx.tiles_x;
    const int px0 = tx * TILE, py0 = ty * TILE;
    vf T[TILE * CH], Tfva[TILE * CH], bv[TILE * CH], vr[D][TILE * CH];
    vi last[TILE * CH];
    int row_last[TILE];  // per row: largest list count walked by one of its pixels
    vf pxv[CH];
    for (int h = 0; h < CH; ++h)
        for (int j = 0; j < LW; ++j) pxv[h][j] = float(px0 + h * LW + j) + 0.5f;
    int max_last = 0;
    for (int r = 0; r < TILE; ++r) {
        row_last[r] = 0;
        for (int i = 0; i < TILE; ++i) {
            const int x = px0 + i, y = py0 + r;
            const int q = r * CH + i / LW, j = i % LW;
            const bool inside = x < W && y < H;
            const size_t p = inside ? size_t(y) * W + x : 0;
            last[q][j] = inside ? st.last[p] : 0;
            row_last[r] = std::max(row_last[r], int(last[q][j]));
            T[q][j] = inside ? st.t_final[p] : 1.0f;
            // dL/dalpha_pixel - sum_c bg_c dL/drender_c, pre-combined (alpha = 1 - T_final),
            // times T_final: the background term of every entry's dL/dalpha is this / (1 - alpha)
            float bgdot = 0.0f;
            for (int c = 0; c < D; ++c) {
                vr[c][q][j] = inside ? v_render[p * D + c] : 0.0f;
                if (bg) bgdot += bg[c] * vr[c][q][j];
            }
            const float va = inside ? (v_alpha_img ? v_alpha_img[p] : 0.0f) - bgdot : 0.0f;
            Tfva[q][j] = T[q][j] * va;
            bv[q][j] = 0.0f;
        }
        max_last = std::max(max_last, row_last[r]);
    }
    const int kb = st.tile_offsets[tile], ke = st.tile_offsets[tile + 1];
    // entries at or beyond max_last contributed to no pixel of this tile
    for (int k = kb + max_last; k < ke; ++k) {
        float *s = slots + size_t(st.tile_slot[k]) * S;
        for (int q = 0; q < S; ++q) s[q] = 0.0f;
    }
    for (int k = kb + max_last - 1; k >= kb; --k) {
        const int g = st.tile_gid[k];
        const float mx = means2d[2 * g], my = means2d[2 * g + 1];
        const float ca = conics[3 * g], cb = conics[3 * g + 1], cc = conics[3 * g + 2];
        const float op = opac[g];
        float col[D];
        for (int c = 0; c < D; ++c) col[c] = colors[size_t(g) * D + c];
        const vi lk = splati(k - kb);  // pixel walked this entry iff lk < last
        vf dxs[CH], hdx2[CH], cbdx[CH], cadx[CH];
        for (int h = 0; h < CH; ++h) {
            dxs[h] = mx - pxv[h];
            hdx2[h] = 0.5f * ca * dxs[h] * dxs[h];
            cbdx[h] = cb * dxs[h];
            cadx[h] = ca * dxs[h];
        }
        // moments of v_sigma: dx^2, dy, dy^2, dx dy
        vf m1 = {}, m2 = {}, my1 = {}, my2 = {}, mxy = {};
        vf s_op = {}, s_amx = {}, s_amy = {};
        vf s_col[D];
        for (int c = 0; c < D; ++c) s_col[c] = splat(0.0f);
        int r0, r1;
        row_range(my, radii[2 * g + 1], py0, r0, r1);
        const RowCull cull = make_cull(mx, ca, cb, cc, op, px0);
        for (int r = r0; r <= r1; ++r) {
            const float dy = my - (float(py0 + r) + 0.5f);
            if (k - kb >= row_last[r] || !cull.row_live(dy)) continue;  // no pixel of the row walked it
            const float hcdy2 = 0.5f * cc * dy * dy;
            for (int h = 0; h < CH; ++h) {
                const int q = r * CH + h;
                const vf dx = dxs[h];
                const vf sigma = hdx2[h] + hcdy2 + cbdx[h] * dy;
                const vf vis = exp_neg_v(-sigma);
                const vf ov = op * vis;
                const vf a = ov < ALPHA_MAX ? ov : splat(ALPHA_MAX);
                const vi ok = (lk < last[q]) & (sigma >= 0.0f) & (a >= ALPHA_THRESHOLD);
                const vf ra = recip_v(1.0f - a);
                const vf Tn = T[q] * ra;
                const vf fac = ok ? a * Tn : splat(0.0f);
                vf cv = col[0] * vr[0][q];
                for (int c = 1; c < D; ++c) cv += col[c] * vr[c][q];
                const vf v_a = (Tfva[q] - bv[q]) * ra + Tn * cv;
                for (int c = 0; c < D; ++c) s_col[c] += fac * vr[c][q];
                bv[q] += fac * cv;
                const vi unclamped = ok & (ov <= ALPHA_MAX);
                const vf vsv = unclamped ? vis * v_a : splat(0.0f);  // dL/do at this pixel
                s_op += vsv;
                const vf v_sigma = -op * vsv;
                const vf vdx = v_sigma * dx;
                m1 += vdx;
                m2 += vdx * dx;
                my1 += dy * v_sigma;
                my2 += (dy * dy) * v_sigma;
                mxy += dy * vdx;
                if (ABS) {
                    const vf gx = v_sigma * (cadx[h] + cb * dy);
                    const vf gy = v_sigma * (cbdx[h] + cc * dy);
                    s_amx += gx < 0.0f ? -gx : gx;
                    s_amy += gy < 0.0f ? -gy : gy;
                }
                T[q] = ok ? Tn : T[q];
            }
        }
        float *s = slots + size_t(st.tile_slot[k]) * S;
        const float h1 = hsum(m1), hy1 = hsum(my1);
        s[0] = ca * h1 + cb * hy1;
        s[1] = cb * h1 + cc * hy1;
        s[2] = 0.5f * hsum(m2);
        s[3] = hsum(mxy);
        s[4] = 0.5f * hsum(my2);
        s[5] = hsum(s_op);
        s[6] = ABS ? hsum(s_amx) : 0.0f;
        s[7] = ABS ? hsum(s_amy) : 0.0f;
        for (int c = 0; c < D; ++c) s[SLOT_EXTRA + c] = hsum(s_col[c]);
    }
}

// ---------------------------------------------------------------- projection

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

}  // namespace

extern "C" {

int rd_abi_version() { return 2; }

void rd_set_num_threads(int n) { g_threads = n > 0 ? n : 1; }

int rd_get_num_threads() { return n_threads(); }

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
#pragma omp parallel for num_threads(n_threads()) schedule(static) if (N >= PAR_MIN_ITEMS)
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
#pragma omp parallel for num_threads(n_threads()) schedule(static) if (N >= PAR_MIN_ITEMS)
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

// Forward rasterization of C images.  Returns an opaque context for the backward
// pass (free with rd_ctx_free), or null on allocation failure.
// means2d [C,N,2], conics [C,N,3], colors [C,N,D], opac [C,N], radii [C,N,2],
// depths [C,N], bg [C,D] or null -> render [C,H,W,D], alpha [C,H,W]
void *rd_raster_fwd(int C, int N, int D, int W, int H, const float *means2d, const float *conics,
                    const float *colors, const float *opac, const int32_t *radii, const float *depths,
                    const float *bg, float *render, float *alpha) {
    if (D != 3 && D != 4 && D != 1) return nullptr;
    Context *cx = new (std::nothrow) Context();
    if (!cx) return nullptr;
    try {
        cx->C = C;
        cx->N = N;
        cx->W = W;
        cx->H = H;
        cx->D = D;
        cx->tiles_x = (W + TILE - 1) / TILE;
        cx->tiles_y = (H + TILE - 1) / TILE;
        cx->cams.resize(C);
        const int n_tiles = cx->tiles_x * cx->tiles_y;
        for (int ci = 0; ci < C; ++ci) {
            CameraState &st = cx->cams[ci];
            const size_t on = size_t(ci) * N;
            bin_camera(N, radii + 2 * on, means2d + 2 * on, depths + on, cx->tiles_x, cx->tiles_y, st);
            st.last.assign(size_t(W) * H, 0);
            st.t_final.assign(size_t(W) * H, 1.0f);
            const float *m2 = means2d + 2 * on, *cn = conics + 3 * on, *cl = colors + size_t(D) * on;
            const float *op = opac + on;
            const int32_t *rd = radii + 2 * on;
            const float *b = bg ? bg + size_t(D) * ci : nullptr;
            float *ren = render + size_t(D) * W * H * ci;
            float *al = alpha + size_t(W) * H * ci;
#pragma omp parallel for num_threads(n_threads()) schedule(dynamic, 1)
            for (int t = 0; t < n_tiles; ++t) {
                if (D == 3)
                    raster_tile_fwd<3>(t, *cx, st, m2, cn, cl, op, rd, b, ren, al, st.last.data(),
                                       st.t_final.data());
                else if (D == 4)
                    raster_tile_fwd<4>(t, *cx, st, m2, cn, cl, op, rd, b, ren, al, st.last.data(),
                                       st.t_final.data());
                else
                    raster_tile_fwd<1>(t, *cx, st, m2, cn, cl, op, rd, b, ren, al, st.last.data(),
                                       st.t_final.data());
            }
        }
    } catch (...) {
        delete cx;
        return nullptr;
    }
    return cx;
}

int64_t rd_ctx_n_isect(void *ctx) {
    const Context *cx = static_cast<Context *>(ctx);
    int64_t n = 0;
    for (const auto &st : cx->cams) n += st.n_isect;
    return n;
}

// Pixel-Gaussian blends of the forward pass (sum of per-pixel list lengths walked).
int64_t rd_ctx_n_blends(void *ctx) {
    const Context *cx = static_cast<Context *>(ctx);
    int64_t n = 0;
    for (const auto &st : cx->cams)
        for (int32_t v : st.last) n += v;
    return n;
}

void rd_ctx_free(void *ctx) { delete static_cast<Context *>(ctx); }

// Backward rasterization: v_render [C,H,W,D], v_alpha [C,H,W] (may be null)
// -> v_means2d [C,N,2], v_means2d_abs [C,N,2] (may be null: not computed), v_conics [C,N,3], v_colors [C,N,D], v_opac [C,N]
// (all overwritten).  Returns 0 on success.
int rd_raster_bwd(void *ctx, const float *means2d, const float *conics, const float *colors,
                  const float *opac, const int32_t *radii, const float *bg, const float *v_render,
                  const float *v_alpha, float *v_means2d, float *v_means2d_abs, float *v_conics,
                  float *v_colors, float *v_opac) {
    const Context *cx = static_cast<Context *>(ctx);
    const int C = cx->C, N = cx->N, D = cx->D, W = cx->W, H = cx->H;
    const int S = SLOT_EXTRA + D;
    const int n_tiles = cx->tiles_x * cx->tiles_y;
    try {
        std::vector<float> slots;
        for (int ci = 0; ci < C; ++ci) {
            const CameraState &st = cx->cams[ci];
            const size_t on = size_t(ci) * N;
            slots.resize(size_t(st.n_isect) * S);
            const float *m2 = means2d + 2 * on, *cn = conics + 3 * on, *cl = colors + size_t(D) * on;
            const float *op = opac + on;
            const int32_t *rd = radii + 2 * on;
            const float *b = bg ? bg + size_t(D) * ci : nullptr;
            const float *vr = v_render + size_t(D) * W * H * ci;
            const float *va = v_alpha ? v_alpha + size_t(W) * H * ci : nullptr;
#pragma omp parallel for num_threads(n_threads()) schedule(dynamic, 1)
            for (int t = 0; t < n_tiles; ++t) {
                if (v_means2d_abs) {
                    if (D == 3)
                        raster_tile_bwd<3, true>(t, *cx, st, m2, cn, cl, op, rd, b, vr, va, slots.data());
                    else if (D == 4)
                        raster_tile_bwd<4, true>(t, *cx, st, m2, cn, cl, op, rd, b, vr, va, slots.data());
                    else
                        raster_tile_bwd<1, true>(t, *cx, st, m2, cn, cl, op, rd, b, vr, va, slots.data());
                } else {
                    if (D == 3)
                        raster_tile_bwd<3, false>(t, *cx, st, m2, cn, cl, op, rd, b, vr, va, slots.data());
                    else if (D == 4)
                        raster_tile_bwd<4, false>(t, *cx, st, m2, cn, cl, op, rd, b, vr, va, slots.data());
                    else
                        raster_tile_bwd<1, false>(t, *cx, st, m2, cn, cl, op, rd, b, vr, va, slots.data());
                }
            }
#pragma omp parallel for num_threads(n_threads()) schedule(static) if (N >= PAR_MIN_ITEMS)
            for (int g = 0; g < N; ++g) {
                float acc[SLOT_EXTRA + 4] = {0};
                for (int s = st.gauss_offsets[g]; s < st.gauss_offsets[g + 1]; ++s) {
                    const float *p = slots.data() + size_t(s) * S;
                    for (int q = 0; q < S; ++q) acc[q] += p[q];
                }
                const size_t o = on + g;
                v_means2d[2 * o] = acc[0];
                v_means2d[2 * o + 1] = acc[1];
                v_conics[3 * o] = acc[2];
                v_conics[3 * o + 1] = acc[3];
                v_conics[3 * o + 2] = acc[4];
                v_opac[o] = acc[5];
                if (v_means2d_abs) {
                    v_means2d_abs[2 * o] = acc[6];
                    v_means2d_abs[2 * o + 1] = acc[7];
                }
                for (int c = 0; c < D; ++c) v_colors[o * D + c] = acc[SLOT_EXTRA + c];
            }
        }
    } catch (...) {
        return 1;
    }
    return 0;
}

}  // extern "C"

// ------------------------------------------------------------ spherical harmonics
// colour = max(0, sum_b Y_b(u) coeffs[b] + 0.5) with u = normalise(mean - campos),
// the real SH bases of gsplat (Sloan 2013 signs), degree 0..3.

namespace {

constexpr float SH_C0 = 0.2820947917738781f;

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
// colors [C,N,3] = clamp_min(sum_b Y_b(normalise(mean - campos)) coeff_b + 0.5, 0)
void rd_sh_fwd(int C, int N, int K0, int K1, int degree, const float *means, const float *campos,
               const float *dc, const float *rest, const int32_t *radii, float *colors) {
    const int nb = (degree + 1) * (degree + 1);
#pragma omp parallel for num_threads(n_threads()) schedule(static) if (N >= PAR_MIN_ITEMS)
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
void rd_sh_bwd(int C, int N, int K0, int K1, int degree, const float *means, const float *campos,
               const float *dc, const float *rest, const int32_t *radii, const float *v_colors, float *v_dc,
               float *v_rest, float *v_means) {
    const int nb = (degree + 1) * (degree + 1);
#pragma omp parallel for num_threads(n_threads()) schedule(static) if (N >= PAR_MIN_ITEMS)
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
