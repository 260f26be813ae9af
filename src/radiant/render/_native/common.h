// Shared declarations of the native CPU 3D Gaussian Splatting kernel (plain C ABI library).
//
// Conventions follow gsplat 1.5.3 "classic" rasterization exactly (docs/render.md):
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
// Only declarations, constants and plain structs live here: the tile kernels are compiled
// once per instruction set (tiles_*.cpp, each with its own -m flags), and an inline function
// defined here and emitted by an AVX-512 translation unit could be the copy the linker keeps
// for every caller, which would fault on an AVX2-only CPU.

#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>

namespace rd {

constexpr int TILE = 16;
constexpr float ALPHA_THRESHOLD = 1.0f / 255.0f;
constexpr float ALPHA_MAX = 0.999f;
constexpr float T_STOP = 1e-4f;
constexpr float LOG2E = 1.44269504088896341f;

// Loops over fewer items than this run on one thread: a parallel region costs a few
// microseconds, more than that much work, and far more when the cores are oversubscribed.
// Results never depend on it.
constexpr int PAR_MIN_ITEMS = 2048;

// The kernel's own OpenMP thread count (rd_set_num_threads), passed to every parallel region.
int n_threads();
// n_threads(), or 1 when `items` is below PAR_MIN_ITEMS.
int threads_for(int64_t items);

// One visible Gaussian of one camera, in (depth, index) order: everything the tile kernels
// read for it, in one cache line (the tile lists index these, so their reads are monotonic).
struct alignas(64) Rec {
    float mx, my;        // screen-space centre
    float qa, qb, qc;    // sigma * log2(e) = qa dx^2 + qb dx dy + qc dy^2, (dx, dy) = centre - pixel
    float lop;           // log2(opacity): alpha = 2^(lop - sigma log2 e)
    float col[4];        // colour channels (D <= 4)
    float hs, toa, boa;  // row cull: (C - B^2/A)/2, 2/A, B/A of the conic (A, B, C)
    float slim;          // ln(opacity * 255) + 0.05: sigma above this is below the alpha cut
    int32_t gid;         // Gaussian index
    float op;            // opacity
};
static_assert(sizeof(Rec) == 64, "one record per cache line");

// An array left uninitialised (std::vector would zero megabytes per step that are all written
// before they are read).  Only the base units use it, never the per-instruction-set ones.
template <class T>
class Buf {
  public:
    void resize(size_t n) {
        if (n > cap_) {
            p_.reset(new T[n]);
            cap_ = n;
        }
        n_ = n;
    }
    T *data() { return p_.get(); }
    const T *data() const { return p_.get(); }
    size_t size() const { return n_; }
    T &operator[](size_t i) { return p_[i]; }
    const T &operator[](size_t i) const { return p_[i]; }

  private:
    std::unique_ptr<T[]> p_;
    size_t n_ = 0, cap_ = 0;
};

// One camera's binning and forward state, kept for the backward pass.
struct CameraState {
    int n_vis = 0;           // visible Gaussians (records)
    int64_t n_isect = 0;     // (tile, Gaussian) pairs
    Buf<Rec> rec;            // [n_vis] in (depth, index) order
    Buf<int32_t> slot_off;   // [n_vis + 1] each record's run of gradient slots
    Buf<int32_t> tile_off;   // [n_tiles + 1] each tile's run of list entries
    Buf<int32_t> tile_rec;   // [n_isect] record index, ascending within a tile
    Buf<int32_t> tile_slot;  // [n_isect] the entry's gradient slot
    Buf<int32_t> last;       // [H * W] list entries walked per pixel
    Buf<float> t_final;      // [H * W] final transmittance
};

// Bins one camera's visible Gaussians (radii != 0) into 16x16 tiles: records sorted by
// (depth, index), each tile's list ascending in that order (no per-tile sort).
// Throws std::bad_alloc, or std::length_error past 2^31 - 1 (tile, Gaussian) pairs.
void bin_camera(int N, int D, const int32_t *radii, const float *means2d, const float *depths,
                const float *conics, const float *colors, const float *opac, int tiles_x, int tiles_y,
                CameraState &st);

// Arguments of the per-tile kernels, as raw pointers (the instruction-set translation units use
// no standard-library templates: see the note at the top).
struct TileArgs {
    int W, H, tiles_x;
    const Rec *rec;
    const int32_t *tile_off, *tile_rec, *tile_slot;
    const float *bg;         // [D] or null
    // forward outputs
    float *render;           // [H, W, D]
    float *alpha;            // [H, W]
    int32_t *last;           // [H, W]
    float *t_final;          // [H, W]
    // backward inputs and output
    const float *v_render;   // [H, W, D]
    const float *v_alpha;    // [H, W] or null
    float *slots;            // [n_isect, slot_stride(D, abs)]
};

// Gradient slot of one (tile, Gaussian) entry: means2d (2), conics (3), opacity, D colours,
// then |dL/dmeans2d| (2) when absgrad is asked for.
constexpr int SLOT_BASE = 6;
constexpr int slot_stride(int D, bool abs) { return SLOT_BASE + D + (abs ? 2 : 0); }

typedef void (*TileFn)(int tile, const TileArgs &args);

// One instruction set's tile kernels, indexed by channel count (1, 3, 4 -> 0, 1, 2).
struct TileKernels {
    const char *name;
    TileFn fwd[3];
    TileFn bwd[3];
    TileFn bwd_abs[3];
};

const TileKernels &kernels_avx512();
const TileKernels &kernels_avx2();
const TileKernels &kernels_scalar();
// The instruction-set extensions each unit was compiled with (CPU_* bits), for the run-time check.
enum : unsigned {
    CPU_AVX2 = 1u << 0,
    CPU_FMA = 1u << 1,
    CPU_BMI = 1u << 2,
    CPU_BMI2 = 1u << 3,
    CPU_AVX512F = 1u << 4,
    CPU_AVX512CD = 1u << 5,
    CPU_AVX512DQ = 1u << 6,
    CPU_AVX512BW = 1u << 7,
    CPU_AVX512VL = 1u << 8,
};
extern const unsigned kernels_avx512_features;
extern const unsigned kernels_avx2_features;

}  // namespace rd
