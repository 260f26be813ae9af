// Native CPU 3D Gaussian Splatting kernel: the C ABI of the rasterizer (threads, instruction
// set, forward and backward compositing of C images).  Conventions: common.h.
//
// Structure: 16x16 tiles.  bin.cpp sorts each camera's visible Gaussians by (depth, index)
// into one-cache-line records and builds tile-major lists of record indices, ascending; each
// record owns a contiguous run of gradient "slots", one per tile of its tile rectangle.  The
// tile kernels (tiles.h, compiled for AVX-512, AVX2 and scalar code; the best the CPU runs is
// chosen at load time, RADIANT_RASTER_ISA or rd_set_isa overrides it) composite a tile per
// task.  The backward pass writes each (tile, Gaussian) partial gradient into its slot and sums
// a Gaussian's slots in tile order: no float atomics, identical results for any thread count.
//
// Threads: OpenMP over tiles (dynamic schedule; each tile is owned by a single thread, so
// scheduling cannot change results).

#include <omp.h>

#include <cstring>
#include <new>
#include <vector>

#include "common.h"

namespace rd {

namespace {

// 0 = all processors.  OpenMP's per-thread default is also set by torch (which resets it to its
// own count inside its ops), so the kernel keeps its own and passes it to every region.
int g_threads = 0;

struct Isa {
    const char *name;
    const TileKernels &(*kernels)();
    const unsigned *features;  // CPU_* bits the unit needs; null: none beyond the build's
    bool supported() const {
        if (!features) return true;
        __builtin_cpu_init();
        const unsigned f = *features;
        return (!(f & CPU_AVX2) || __builtin_cpu_supports("avx2")) && (!(f & CPU_FMA) || __builtin_cpu_supports("fma")) &&
               (!(f & CPU_BMI) || __builtin_cpu_supports("bmi")) && (!(f & CPU_BMI2) || __builtin_cpu_supports("bmi2")) &&
               (!(f & CPU_AVX512F) || __builtin_cpu_supports("avx512f")) &&
               (!(f & CPU_AVX512CD) || __builtin_cpu_supports("avx512cd")) &&
               (!(f & CPU_AVX512DQ) || __builtin_cpu_supports("avx512dq")) &&
               (!(f & CPU_AVX512BW) || __builtin_cpu_supports("avx512bw")) &&
               (!(f & CPU_AVX512VL) || __builtin_cpu_supports("avx512vl"));
    }
};

// best first
const Isa ISAS[] = {
    {"avx512", kernels_avx512, &kernels_avx512_features},
    {"avx2", kernels_avx2, &kernels_avx2_features},
    {"scalar", kernels_scalar, nullptr},
};
constexpr int N_ISAS = sizeof(ISAS) / sizeof(ISAS[0]);

const TileKernels *g_kernels = nullptr;

const TileKernels &active_kernels() {
    if (!g_kernels)
        for (const Isa &isa : ISAS)
            if (isa.supported()) {
                g_kernels = &isa.kernels();
                break;
            }
    return *g_kernels;
}

inline int d_index(int D) { return D == 1 ? 0 : D == 3 ? 1 : 2; }

struct Context {
    int C = 0, N = 0, W = 0, H = 0, D = 0;
    int tiles_x = 0, tiles_y = 0;
    const TileKernels *kernels = nullptr;  // the forward's, so the backward recomputes the same alphas
    std::vector<CameraState> cams;
};

TileArgs tile_args(const Context &cx, const CameraState &st, const float *bg) {
    TileArgs a;
    std::memset(&a, 0, sizeof(a));
    a.W = cx.W;
    a.H = cx.H;
    a.tiles_x = cx.tiles_x;
    a.rec = st.rec.data();
    a.tile_off = st.tile_off.data();
    a.tile_rec = st.tile_rec.data();
    a.tile_slot = st.tile_slot.data();
    a.bg = bg;
    return a;
}

}  // namespace

int n_threads() { return g_threads > 0 ? g_threads : omp_get_num_procs(); }
int threads_for(int64_t items) { return items >= PAR_MIN_ITEMS ? n_threads() : 1; }

}  // namespace rd

using namespace rd;

extern "C" {

int rd_abi_version() { return 5; }

void rd_set_num_threads(int n) { g_threads = n > 0 ? n : 1; }

int rd_get_num_threads() { return n_threads(); }

// Instruction set of the tile kernels: "avx512", "avx2" or "scalar".  Returns 0 on success,
// 1 for an unknown name, 2 when this CPU cannot run it (the current one is kept).
int rd_set_isa(const char *name) {
    for (const Isa &isa : ISAS)
        if (std::strcmp(isa.name, name) == 0) {
            if (!isa.supported()) return 2;
            g_kernels = &isa.kernels();
            return 0;
        }
    return 1;
}

const char *rd_get_isa() { return active_kernels().name; }

// Whether this CPU can run instruction set `name` (0 or 1; -1 for an unknown name).
int rd_isa_supported(const char *name) {
    for (int i = 0; i < N_ISAS; ++i)
        if (std::strcmp(ISAS[i].name, name) == 0) return ISAS[i].supported() ? 1 : 0;
    return -1;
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
        cx->kernels = &active_kernels();
        cx->cams.resize(C);
        const int n_tiles = cx->tiles_x * cx->tiles_y;
        const TileFn fwd = cx->kernels->fwd[d_index(D)];
        for (int ci = 0; ci < C; ++ci) {
            CameraState &st = cx->cams[ci];
            const size_t on = size_t(ci) * N;
            bin_camera(N, D, radii + 2 * on, means2d + 2 * on, depths + on, conics + 3 * on, colors + size_t(D) * on,
                       opac + on, cx->tiles_x, cx->tiles_y, st);
            st.last.resize(size_t(W) * H);  // every pixel is written by its tile
            st.t_final.resize(size_t(W) * H);
            TileArgs a = tile_args(*cx, st, bg ? bg + size_t(D) * ci : nullptr);
            a.render = render + size_t(D) * W * H * ci;
            a.alpha = alpha + size_t(W) * H * ci;
            a.last = st.last.data();
            a.t_final = st.t_final.data();
#pragma omp parallel for num_threads(n_tiles > 1 ? n_threads() : 1) schedule(dynamic, 1)
            for (int t = 0; t < n_tiles; ++t) fwd(t, a);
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
        for (size_t i = 0; i < st.last.size(); ++i) n += st.last[i];
    return n;
}

void rd_ctx_free(void *ctx) { delete static_cast<Context *>(ctx); }

// Backward rasterization of the forward `ctx` (its records hold the Gaussians' screen data):
// bg [C,D] or null (as in the forward), v_render [C,H,W,D], v_alpha [C,H,W] (may be null)
// -> v_means2d [C,N,2], v_means2d_abs [C,N,2] (may be null: not computed), v_conics [C,N,3],
// v_colors [C,N,D], v_opac [C,N] (all overwritten).  Returns 0 on success.
int rd_raster_bwd(void *ctx, const float *bg, const float *v_render, const float *v_alpha, float *v_means2d,
                  float *v_means2d_abs, float *v_conics, float *v_colors, float *v_opac) {
    const Context *cx = static_cast<Context *>(ctx);
    const int C = cx->C, N = cx->N, D = cx->D, W = cx->W, H = cx->H;
    const bool abs = v_means2d_abs != nullptr;
    const int S = slot_stride(D, abs);
    const int n_tiles = cx->tiles_x * cx->tiles_y;
    const TileFn bwd = abs ? cx->kernels->bwd_abs[d_index(D)] : cx->kernels->bwd[d_index(D)];
    try {
        Buf<float> slots;  // every slot is written by its tile
        std::vector<uint8_t> listed;
        for (int ci = 0; ci < C; ++ci) {
            const CameraState &st = cx->cams[ci];
            const size_t on = size_t(ci) * N;
            slots.resize(size_t(st.n_isect) * S);
            TileArgs a = tile_args(*cx, st, bg ? bg + size_t(D) * ci : nullptr);
            a.last = const_cast<int32_t *>(st.last.data());
            a.t_final = const_cast<float *>(st.t_final.data());
            a.v_render = v_render + size_t(D) * W * H * ci;
            a.v_alpha = v_alpha ? v_alpha + size_t(W) * H * ci : nullptr;
            a.slots = slots.data();
            // culled Gaussians get zero gradients (written here), the visible ones theirs below
            listed.assign(size_t(N), 0);
            for (int j = 0; j < st.n_vis; ++j) listed[st.rec[j].gid] = 1;
#pragma omp parallel num_threads(n_tiles > 1 ? n_threads() : 1)
            {
#pragma omp for schedule(dynamic, 1)
                for (int t = 0; t < n_tiles; ++t) bwd(t, a);
#pragma omp for schedule(static) nowait
                for (int g = 0; g < N; ++g) {
                    if (listed[g]) continue;
                    const size_t o = on + g;
                    v_means2d[2 * o] = v_means2d[2 * o + 1] = 0.0f;
                    v_conics[3 * o] = v_conics[3 * o + 1] = v_conics[3 * o + 2] = 0.0f;
                    v_opac[o] = 0.0f;
                    if (abs) v_means2d_abs[2 * o] = v_means2d_abs[2 * o + 1] = 0.0f;
                    for (int c = 0; c < D; ++c) v_colors[o * D + c] = 0.0f;
                }
#pragma omp for schedule(static)  // (other Gaussians than the loop above: no barrier needed)
                for (int j = 0; j < st.n_vis; ++j) {
                    float acc[SLOT_BASE + 4 + 2] = {0};
                    for (int s = st.slot_off[j]; s < st.slot_off[j + 1]; ++s) {
                        const float *p = slots.data() + size_t(s) * S;
                        for (int q = 0; q < S; ++q) acc[q] += p[q];
                    }
                    const size_t o = on + st.rec[j].gid;
                    v_means2d[2 * o] = acc[0];
                    v_means2d[2 * o + 1] = acc[1];
                    v_conics[3 * o] = acc[2];
                    v_conics[3 * o + 1] = acc[3];
                    v_conics[3 * o + 2] = acc[4];
                    v_opac[o] = acc[5];
                    for (int c = 0; c < D; ++c) v_colors[o * D + c] = acc[SLOT_BASE + c];
                    if (abs) {
                        v_means2d_abs[2 * o] = acc[SLOT_BASE + D];
                        v_means2d_abs[2 * o + 1] = acc[SLOT_BASE + D + 1];
                    }
                }
            }
        }
    } catch (...) {
        return 1;
    }
    return 0;
}

}  // extern "C"
