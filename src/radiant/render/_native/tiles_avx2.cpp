// Tile kernels compiled for AVX2 + FMA (8 lanes, two vectors per tile row); native.mk gives this file its own flags.

#include <immintrin.h>

#include <cstddef>
#include <cstdint>

#include "common.h"

#if !defined(__AVX2__) || !defined(__FMA__)
#error "tiles_avx2.cpp needs its instruction-set flags (native.mk)"
#endif

namespace rd {
namespace {
#include "simd.h"
#include "tiles.h"
}  // namespace

const TileKernels &kernels_avx2() {
    static const TileKernels k = make_kernels<SimdAvx2>("avx2");
    return k;
}

// data, not code: the check itself runs in raster.cpp, compiled for the build machine
extern const unsigned kernels_avx2_features = 0
#if defined(__AVX2__)
    | CPU_AVX2
#endif
#if defined(__FMA__)
    | CPU_FMA
#endif
#if defined(__BMI__)
    | CPU_BMI
#endif
#if defined(__BMI2__)
    | CPU_BMI2
#endif
    ;

}  // namespace rd
