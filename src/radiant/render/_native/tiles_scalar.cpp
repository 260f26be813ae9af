// Tile kernels compiled for plain scalar code (the portable path); native.mk gives this file its own flags.

#include <immintrin.h>

#include <cstddef>
#include <cstdint>

#include "common.h"

namespace rd {
namespace {
#include "simd.h"
#include "tiles.h"
}  // namespace

const TileKernels &kernels_scalar() {
    static const TileKernels k = make_kernels<SimdScalar>("scalar");
    return k;
}

}  // namespace rd
