// Tile binning of one camera.  The visible Gaussians are sorted once by (depth, index) — a
// stable radix sort of their depth bits over the ascending indices — and packed into records in
// that order; their (tile, Gaussian) entries are then scattered into the tile lists in record
// order, so every tile's list comes out sorted without a per-tile sort.
//
// Each parallel step splits its items into one contiguous chunk per thread; every result is
// the same for any split (the sort is stable, and the lists are in record order), so the output
// does not depend on the thread count.

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <vector>

#include "common.h"

namespace rd {
namespace {

// Unsigned bits with the order of the float (-0 counts as +0, as in a float comparison).
inline uint32_t sort_key(float f) {
    f += 0.0f;
    uint32_t u;
    std::memcpy(&u, &f, 4);
    return (u & 0x80000000u) ? ~u : (u | 0x80000000u);
}

struct Rect {
    int16_t x0, x1, y0, y1;  // tiles [x0, x1) x [y0, y1)
};

inline Rect tile_rect(float mx, float my, int rx, int ry, int tiles_x, int tiles_y) {
    const float tx = mx / TILE, ty = my / TILE;
    const float trx = rx / float(TILE), try_ = ry / float(TILE);
    Rect r;
    r.x0 = int16_t(std::min(std::max(0, int(std::floor(tx - trx))), tiles_x));
    r.x1 = int16_t(std::min(std::max(0, int(std::ceil(tx + trx))), tiles_x));
    r.y0 = int16_t(std::min(std::max(0, int(std::floor(ty - try_))), tiles_y));
    r.y1 = int16_t(std::min(std::max(0, int(std::ceil(ty + try_))), tiles_y));
    return r;
}

inline int64_t chunk_begin(int64_t n, int chunks, int c) { return n * c / chunks; }

// Stable LSD radix sort of (key, value) pairs by key, 11 bits per pass; a pass in which every
// key has the same digit is skipped.
void radix_sort(std::vector<uint32_t> &key, std::vector<int32_t> &val, int nt) {
    constexpr int BITS = 11, BUCKETS = 1 << BITS;
    const int64_t n = int64_t(key.size());
    if (n < 2) return;
    std::vector<uint32_t> key2(key.size());
    std::vector<int32_t> val2(val.size());
    std::vector<int64_t> hist(size_t(nt) * BUCKETS);
    for (int shift = 0; shift < 32; shift += BITS) {
        std::fill(hist.begin(), hist.end(), 0);
#pragma omp parallel for num_threads(nt) schedule(static, 1)
        for (int c = 0; c < nt; ++c) {
            int64_t *h = hist.data() + size_t(c) * BUCKETS;
            for (int64_t i = chunk_begin(n, nt, c); i < chunk_begin(n, nt, c + 1); ++i)
                ++h[(key[i] >> shift) & (BUCKETS - 1)];
        }
        int64_t pos = 0;
        bool trivial = false;
        for (int d = 0; d < BUCKETS; ++d) {
            int64_t total = 0;
            for (int c = 0; c < nt; ++c) {
                const int64_t cnt = hist[size_t(c) * BUCKETS + d];
                hist[size_t(c) * BUCKETS + d] = pos;
                pos += cnt;
                total += cnt;
            }
            if (total == n) trivial = true;
        }
        if (trivial) continue;
#pragma omp parallel for num_threads(nt) schedule(static, 1)
        for (int c = 0; c < nt; ++c) {
            int64_t *h = hist.data() + size_t(c) * BUCKETS;
            for (int64_t i = chunk_begin(n, nt, c); i < chunk_begin(n, nt, c + 1); ++i) {
                const int64_t p = h[(key[i] >> shift) & (BUCKETS - 1)]++;
                key2[p] = key[i];
                val2[p] = val[i];
            }
        }
        key.swap(key2);
        val.swap(val2);
    }
}

}  // namespace

void bin_camera(int N, int D, const int32_t *radii, const float *means2d, const float *depths,
                const float *conics, const float *colors, const float *opac, int tiles_x, int tiles_y,
                CameraState &st) {
    const int n_tiles = tiles_x * tiles_y;
    // 1. visible Gaussians (radii != 0 and a non-empty tile rectangle), ascending
    int nt = threads_for(N);
    std::vector<int64_t> chunk_n(size_t(nt) + 1, 0);
    auto visible = [&](int g) {
        if (radii[2 * g] <= 0 && radii[2 * g + 1] <= 0) return false;
        const Rect r = tile_rect(means2d[2 * g], means2d[2 * g + 1], radii[2 * g], radii[2 * g + 1], tiles_x,
                                 tiles_y);
        return r.x1 > r.x0 && r.y1 > r.y0;
    };
    std::vector<uint8_t> vis(static_cast<size_t>(N));
#pragma omp parallel for num_threads(nt) schedule(static, 1)
    for (int c = 0; c < nt; ++c) {
        int64_t cnt = 0;
        for (int64_t g = chunk_begin(N, nt, c); g < chunk_begin(N, nt, c + 1); ++g) {
            vis[g] = visible(int(g));
            cnt += vis[g];
        }
        chunk_n[c + 1] = cnt;
    }
    for (int c = 0; c < nt; ++c) chunk_n[c + 1] += chunk_n[c];
    const int n_vis = int(chunk_n[nt]);
    std::vector<uint32_t> key(static_cast<size_t>(n_vis));
    std::vector<int32_t> ids(static_cast<size_t>(n_vis));
#pragma omp parallel for num_threads(nt) schedule(static, 1)
    for (int c = 0; c < nt; ++c) {
        int64_t p = chunk_n[c];
        for (int64_t g = chunk_begin(N, nt, c); g < chunk_begin(N, nt, c + 1); ++g)
            if (vis[g]) {
                key[p] = sort_key(depths[g]);
                ids[p++] = int32_t(g);
            }
    }
    // 2. (depth, index) order
    nt = threads_for(n_vis);
    radix_sort(key, ids, nt);
    // 3. records, tile rectangles and entry counts, in that order
    st.n_vis = n_vis;
    st.rec.resize(size_t(n_vis));
    std::vector<Rect> rects(static_cast<size_t>(n_vis));
    std::vector<int64_t> chunk_isect(size_t(nt) + 1, 0);
#pragma omp parallel for num_threads(nt) schedule(static, 1)
    for (int c = 0; c < nt; ++c) {
        int64_t cnt = 0;
        for (int64_t j = chunk_begin(n_vis, nt, c); j < chunk_begin(n_vis, nt, c + 1); ++j) {
            const int g = ids[j];
            Rec &q = st.rec[j];
            const float ca = conics[3 * size_t(g)], cb = conics[3 * size_t(g) + 1], cc = conics[3 * size_t(g) + 2];
            const float op = opac[g];
            q.mx = means2d[2 * size_t(g)];
            q.my = means2d[2 * size_t(g) + 1];
            q.qa = 0.5f * ca * LOG2E;
            q.qb = cb * LOG2E;
            q.qc = 0.5f * cc * LOG2E;
            q.lop = std::log2(op);
            for (int k = 0; k < 4; ++k) q.col[k] = k < D ? colors[size_t(g) * D + k] : 0.0f;
            q.hs = 0.5f * (cc - cb * cb / ca);
            q.toa = 2.0f / ca;
            q.boa = cb / ca;
            q.slim = std::log(std::max(op, 1e-30f) / ALPHA_THRESHOLD) + 0.05f;
            q.gid = g;
            q.op = op;
            rects[j] = tile_rect(q.mx, q.my, radii[2 * g], radii[2 * g + 1], tiles_x, tiles_y);
            cnt += int64_t(rects[j].x1 - rects[j].x0) * (rects[j].y1 - rects[j].y0);
        }
        chunk_isect[c + 1] = cnt;
    }
    for (int c = 0; c < nt; ++c) chunk_isect[c + 1] += chunk_isect[c];
    const int64_t total = chunk_isect[nt];
    if (total > std::numeric_limits<int32_t>::max())
        throw std::length_error("more than 2^31 - 1 (tile, Gaussian) pairs in one camera");
    st.n_isect = total;
    // 4. slot runs and per-chunk tile histograms
    st.slot_off.resize(size_t(n_vis) + 1);
    st.slot_off[n_vis] = int32_t(total);
    std::vector<int32_t> hist(size_t(nt) * n_tiles, 0);
#pragma omp parallel for num_threads(nt) schedule(static, 1)
    for (int c = 0; c < nt; ++c) {
        int32_t *h = hist.data() + size_t(c) * n_tiles;
        int64_t slot = chunk_isect[c];
        for (int64_t j = chunk_begin(n_vis, nt, c); j < chunk_begin(n_vis, nt, c + 1); ++j) {
            const Rect r = rects[j];
            st.slot_off[j] = int32_t(slot);
            slot += int64_t(r.x1 - r.x0) * (r.y1 - r.y0);
            for (int ty = r.y0; ty < r.y1; ++ty)
                for (int tx = r.x0; tx < r.x1; ++tx) ++h[ty * tiles_x + tx];
        }
    }
    // 5. write positions: tile-major, then chunk order (= record order)
    st.tile_off.resize(size_t(n_tiles) + 1);
    int32_t pos = 0;
    for (int t = 0; t < n_tiles; ++t) {
        st.tile_off[t] = pos;
        for (int c = 0; c < nt; ++c) {
            const int32_t cnt = hist[size_t(c) * n_tiles + t];
            hist[size_t(c) * n_tiles + t] = pos;
            pos += cnt;
        }
    }
    st.tile_off[n_tiles] = pos;
    st.tile_rec.resize(size_t(total));
    st.tile_slot.resize(size_t(total));
#pragma omp parallel for num_threads(nt) schedule(static, 1)
    for (int c = 0; c < nt; ++c) {
        int32_t *h = hist.data() + size_t(c) * n_tiles;
        for (int64_t j = chunk_begin(n_vis, nt, c); j < chunk_begin(n_vis, nt, c + 1); ++j) {
            const Rect r = rects[j];
            int32_t slot = st.slot_off[j];
            for (int ty = r.y0; ty < r.y1; ++ty)
                for (int tx = r.x0; tx < r.x1; ++tx) {
                    const int32_t p = h[ty * tiles_x + tx]++;
                    st.tile_rec[p] = int32_t(j);
                    st.tile_slot[p] = slot++;
                }
        }
    }
}

}  // namespace rd
