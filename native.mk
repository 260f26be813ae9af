# Native CPU rasterizer (src/radiant/render/_native).  Included from the top Makefile, or on its
# own: `make -f native.mk native`.  `make native` builds the shared library next to its sources;
# it rebuilds only when a source, a header or this file changes.
#
# Everything is compiled for the machine it is built on (NATIVE_ARCH, -march=native: the library
# is built on each machine), and the tile kernels once more per instruction set, each unit with
# its own flags: AVX-512 (tiles_avx512.cpp), AVX2 + FMA (tiles_avx2.cpp, AVX-512 off) and scalar
# code (tiles_scalar.cpp, AVX off).  The library picks the best one the CPU runs at load time
# (RADIANT_RASTER_ISA overrides it), so an AVX2-only machine builds and runs the same sources.
# The base units are linked first: the linker keeps the first copy of a shared inline function,
# which must be one compiled for the build machine, not for AVX-512.
NATIVE_DIR := src/radiant/render/_native
NATIVE_BUILD ?= build/native
NATIVE_LIB ?= $(NATIVE_DIR)/libradiant_raster.so
NATIVE_CXX ?= g++
NATIVE_ARCH ?= -march=native
NATIVE_CXXFLAGS ?= -O3 $(NATIVE_ARCH) -fopenmp -fno-math-errno -fno-trapping-math -ffp-contract=fast \
	-std=c++17 -fPIC -Wall -Wextra
NATIVE_HDR := $(wildcard $(NATIVE_DIR)/*.h)
NATIVE_ISA_SRC := $(wildcard $(NATIVE_DIR)/tiles_*.cpp)
NATIVE_BASE_SRC := $(filter-out $(NATIVE_ISA_SRC),$(wildcard $(NATIVE_DIR)/*.cpp))
NATIVE_OBJ := $(patsubst $(NATIVE_DIR)/%.cpp,$(NATIVE_BUILD)/%.o,$(NATIVE_BASE_SRC) $(NATIVE_ISA_SRC))
NATIVE_ISA_FLAGS_tiles_avx512 := -mavx2 -mfma -mavx512f
NATIVE_ISA_FLAGS_tiles_avx2 := -mavx2 -mfma -mno-avx512f
NATIVE_ISA_FLAGS_tiles_scalar := -mno-avx

.PHONY: native native-clean
native: $(NATIVE_LIB)

$(NATIVE_BUILD)/%.o: $(NATIVE_DIR)/%.cpp $(NATIVE_HDR) native.mk
	@mkdir -p $(@D)
	$(NATIVE_CXX) $(NATIVE_CXXFLAGS) $(NATIVE_ISA_FLAGS_$*) -c -o $@ $<

$(NATIVE_LIB): $(NATIVE_OBJ)
	$(NATIVE_CXX) $(NATIVE_CXXFLAGS) -shared -o $@.tmp $(NATIVE_OBJ)
	mv -f $@.tmp $@

native-clean:
	rm -f $(NATIVE_LIB) $(NATIVE_OBJ)
