// Tile kernels compiled for AVX-512 (16 lanes, masks in k registers); native.mk gives this file its own flags.

// GCC 12 reports -Wmaybe-uninitialized inside its own AVX-512 intrinsics (the _mm512_undefined_ps
// placeholder of masked builtins; GCC bug 105593, fixed in GCC 13): a false positive.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"

#include <immintrin.h>

#include <cstddef>
#include <cstdint>

#include "common.h"

#if !defined(__AVX512F__) || !defined(__AVX2__) || !defined(__FMA__)
#error "tiles_avx512.cpp needs its instruction-set flags (native.mk)"
#endif

namespace rd {
namespace {
#include "simd.h"
#include "tiles.h"
}  // namespace

const TileKernels &kernels_avx512() {
    static const TileKernels k = make_kernels<SimdAvx512>("avx512");
    return k;
}

// data, not code: the check itself runs in raster.cpp, compiled for the build machine
extern const unsigned kernels_avx512_features = 0
#if defined(__AVX512F__)
    | CPU_AVX512F
#endif
#if defined(__AVX512CD__)
    | CPU_AVX512CD
#endif
#if defined(__AVX512DQ__)
    | CPU_AVX512DQ
#endif
#if defined(__AVX512BW__)
    | CPU_AVX512BW
#endif
#if defined(__AVX512VL__)
    | CPU_AVX512VL
#endif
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
