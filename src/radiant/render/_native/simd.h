// SIMD abstraction of the tile kernels: a float vector V of W lanes (a tile row is TILE / W of
// them) and a lane mask M, with the handful of operations the compositing loops need.
//
//   SimdAvx512  W = 16, masks in k registers (masked FMAs, compares and stores are single ops)
//   SimdAvx2    W = 8, masks as all-ones float lanes
//   SimdScalar  W = 1, plain float and bool (the portable path)
//
// Included, inside an anonymous namespace, by the translation unit of each instruction set
// (tiles_avx512.cpp, tiles_avx2.cpp, tiles_scalar.cpp), which is compiled with that set's
// flags; only the traits the unit's flags allow are defined.  No standard headers here.
//
// exp2 on t <= 0 (alpha = 2^(log2 o - sigma log2 e)): n = round(t), r = t - n in [-1/2, 1/2],
// 2^r by a degree-5 minimax polynomial (relative error ~2.3e-7 in float, like the Cephes
// degree-6 one it replaces) in Estrin's form, 2^n applied exactly.

#if defined(__AVX512F__)
struct SimdAvx512 {
    static constexpr int W = 16;
    typedef __m512 V;
    typedef __mmask16 M;
    static V zero() { return _mm512_setzero_ps(); }
    static V set1(float x) { return _mm512_set1_ps(x); }
    static V iota() { return _mm512_setr_ps(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15); }
    static V load(const float *p) { return _mm512_loadu_ps(p); }
    static void store(float *p, V v) { _mm512_storeu_ps(p, v); }
    static V add(V a, V b) { return _mm512_add_ps(a, b); }
    static V sub(V a, V b) { return _mm512_sub_ps(a, b); }
    static V mul(V a, V b) { return _mm512_mul_ps(a, b); }
    static V min(V a, V b) { return _mm512_min_ps(a, b); }
    static V max(V a, V b) { return _mm512_max_ps(a, b); }
    static V abs(V a) { return _mm512_abs_ps(a); }
    static V fma(V a, V b, V c) { return _mm512_fmadd_ps(a, b, c); }  // a b + c
    static V fnma(V a, V b, V c) { return _mm512_fnmadd_ps(a, b, c); }  // c - a b
    static V bcast(const float *p) { return _mm512_set1_ps(*p); }
    static M ge(V a, V b) { return _mm512_cmp_ps_mask(a, b, _CMP_GE_OQ); }
    static M le(V a, V b) { return _mm512_cmp_ps_mask(a, b, _CMP_LE_OQ); }
    static M ge(M m, V a, V b) { return _mm512_mask_cmp_ps_mask(m, a, b, _CMP_GE_OQ); }  // m & (a >= b)
    static M le(M m, V a, V b) { return _mm512_mask_cmp_ps_mask(m, a, b, _CMP_LE_OQ); }
    static M land(M a, M b) { return M(a & b); }
    static M lor(M a, M b) { return M(a | b); }
    static M landnot(M a, M b) { return _mm512_kandn(b, a); }  // a & ~b
    static M none() { return 0; }
    static bool any(M m) { return m != 0; }
    static unsigned bits(M m) { return m; }
    static M first_n(int n) { return n >= 16 ? M(0xffff) : n <= 0 ? M(0) : M((1u << n) - 1u); }
    static V sel(M m, V a, V b) { return _mm512_mask_blend_ps(m, a, b); }  // m ? b : a
    static V mask_fma(V acc, M m, V a, V b) { return _mm512_mask3_fmadd_ps(a, b, acc, m); }  // m ? a b + acc : acc
    static V maskz_mul(M m, V a, V b) { return _mm512_maskz_mul_ps(m, a, b); }  // m ? a b : 0
    static V exp2(V t) {
#if defined(__AVX512DQ__)
        const V r = _mm512_reduce_ps(t, 0x08);  // t - round(t), exact, one op
        const V n = _mm512_sub_ps(t, r);
#else
        const V n = _mm512_roundscale_ps(t, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
        const V r = _mm512_sub_ps(t, n);
#endif
        return _mm512_scalef_ps(exp2_poly(r), n);  // p 2^n, underflowing to 0 (no clamp needed)
    }
    // 2^r, |r| <= 1/2, by Estrin's scheme (12 cycles of latency instead of Horner's 20)
    static V exp2_poly(V r) {
        const V r2 = _mm512_mul_ps(r, r);
        const V p01 = _mm512_fmadd_ps(set1(6.931469440460205e-1f), r, set1(1.0000001192092896f));
        const V p23 = _mm512_fmadd_ps(set1(5.550713092088699e-2f), r, set1(2.4022120237350464e-1f));
        const V p45 = _mm512_fmadd_ps(set1(1.327647129073739e-3f), r, set1(9.675541892647743e-3f));
        return _mm512_fmadd_ps(_mm512_mul_ps(r2, r2), p45, _mm512_fmadd_ps(r2, p23, p01));
    }
    // 1 / x for x in [0.001, 1]: 14-bit estimate and one Newton step (~float precision)
    static V rcp(V x) {
        const V r = _mm512_rcp14_ps(x);
        return _mm512_mul_ps(r, _mm512_fnmadd_ps(x, r, set1(2.0f)));
    }
    // lanes with k < last[lane]
    static M lt_idx(int k, const int32_t *last) {
        return _mm512_cmpgt_epi32_mask(_mm512_loadu_si512(last), _mm512_set1_epi32(k));
    }
    static void store_idx(int32_t *p, M m, int v) { _mm512_mask_storeu_epi32(p, m, _mm512_set1_epi32(v)); }
    // out[i] = lane sum of v[i], i < n <= 16, in a fixed order: a transposing tree of 45
    // shuffles and adds for all 16 instead of ~8 per vector.
    static void reduce(const V *v, int n, float *out) {
        V a[16];
        for (int i = 0; i < 16; ++i) a[i] = i < n ? v[i] : zero();
        V s1[8], s2[4], s3[2];
        for (int i = 0; i < 8; ++i)  // quarters 0-1: a[2i] (8 lanes), 2-3: a[2i+1]
            s1[i] = _mm512_add_ps(_mm512_shuffle_f32x4(a[2 * i], a[2 * i + 1], 0x44),
                                  _mm512_shuffle_f32x4(a[2 * i], a[2 * i + 1], 0xee));
        for (int i = 0; i < 4; ++i)  // quarter q: a[4i + q] (4 lanes)
            s2[i] = _mm512_add_ps(_mm512_shuffle_f32x4(s1[2 * i], s1[2 * i + 1], 0x88),
                                  _mm512_shuffle_f32x4(s1[2 * i], s1[2 * i + 1], 0xdd));
        for (int i = 0; i < 2; ++i)  // quarter q, lanes 0-1: a[8i + q], lanes 2-3: a[8i + 4 + q]
            s3[i] = _mm512_add_ps(_mm512_shuffle_ps(s2[2 * i], s2[2 * i + 1], 0x44),
                                  _mm512_shuffle_ps(s2[2 * i], s2[2 * i + 1], 0xee));
        // lane 4q + m: a[4m + q]
        const V s4 = _mm512_add_ps(_mm512_shuffle_ps(s3[0], s3[1], 0x88), _mm512_shuffle_ps(s3[0], s3[1], 0xdd));
        alignas(64) float o[16];
        _mm512_store_ps(o, s4);
        for (int i = 0; i < n; ++i) out[i] = o[4 * (i % 4) + i / 4];
    }
};
#endif

#if defined(__AVX2__) && defined(__FMA__)
struct SimdAvx2 {
    static constexpr int W = 8;
    typedef __m256 V;
    typedef __m256 M;
    static V zero() { return _mm256_setzero_ps(); }
    static V set1(float x) { return _mm256_set1_ps(x); }
    static V iota() { return _mm256_setr_ps(0, 1, 2, 3, 4, 5, 6, 7); }
    static V load(const float *p) { return _mm256_loadu_ps(p); }
    static void store(float *p, V v) { _mm256_storeu_ps(p, v); }
    static V add(V a, V b) { return _mm256_add_ps(a, b); }
    static V sub(V a, V b) { return _mm256_sub_ps(a, b); }
    static V mul(V a, V b) { return _mm256_mul_ps(a, b); }
    static V min(V a, V b) { return _mm256_min_ps(a, b); }
    static V max(V a, V b) { return _mm256_max_ps(a, b); }
    static V abs(V a) { return _mm256_andnot_ps(_mm256_set1_ps(-0.0f), a); }
    static V fma(V a, V b, V c) { return _mm256_fmadd_ps(a, b, c); }
    static V fnma(V a, V b, V c) { return _mm256_fnmadd_ps(a, b, c); }
    static V bcast(const float *p) { return _mm256_broadcast_ss(p); }
    static M ge(V a, V b) { return _mm256_cmp_ps(a, b, _CMP_GE_OQ); }
    static M le(V a, V b) { return _mm256_cmp_ps(a, b, _CMP_LE_OQ); }
    static M ge(M m, V a, V b) { return _mm256_and_ps(m, _mm256_cmp_ps(a, b, _CMP_GE_OQ)); }
    static M le(M m, V a, V b) { return _mm256_and_ps(m, _mm256_cmp_ps(a, b, _CMP_LE_OQ)); }
    static M land(M a, M b) { return _mm256_and_ps(a, b); }
    static M lor(M a, M b) { return _mm256_or_ps(a, b); }
    static M landnot(M a, M b) { return _mm256_andnot_ps(b, a); }
    static M none() { return _mm256_setzero_ps(); }
    static bool any(M m) { return _mm256_movemask_ps(m) != 0; }
    static unsigned bits(M m) { return unsigned(_mm256_movemask_ps(m)); }
    static M first_n(int n) { return _mm256_cmp_ps(iota(), set1(float(n)), _CMP_LT_OQ); }
    static V sel(M m, V a, V b) { return _mm256_blendv_ps(a, b, m); }
    static V mask_fma(V acc, M m, V a, V b) { return _mm256_fmadd_ps(_mm256_and_ps(m, a), b, acc); }
    static V maskz_mul(M m, V a, V b) { return _mm256_and_ps(m, _mm256_mul_ps(a, b)); }
    static V exp2(V t) {
        // t <= log2 o <= 0 wherever the result is used (sigma >= 0; other lanes are masked off
        // before any use, and an overflowed lane is at worst a NaN or an infinity there), so only
        // the lower end is clamped: 2^n stays a normal float where it counts
        t = _mm256_max_ps(t, set1(-126.0f));
        const V n = _mm256_round_ps(t, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
        const V r = _mm256_sub_ps(t, n);
        const V r2 = _mm256_mul_ps(r, r);
        const V p01 = _mm256_fmadd_ps(set1(6.931469440460205e-1f), r, set1(1.0000001192092896f));
        const V p23 = _mm256_fmadd_ps(set1(5.550713092088699e-2f), r, set1(2.4022120237350464e-1f));
        const V p45 = _mm256_fmadd_ps(set1(1.327647129073739e-3f), r, set1(9.675541892647743e-3f));
        const V p = _mm256_fmadd_ps(_mm256_mul_ps(r2, r2), p45, _mm256_fmadd_ps(r2, p23, p01));
        const __m256i e = _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
        return _mm256_mul_ps(p, _mm256_castsi256_ps(e));
    }
    static V rcp(V x) {
        const V r = _mm256_rcp_ps(x);
        return _mm256_mul_ps(r, _mm256_fnmadd_ps(x, r, set1(2.0f)));
    }
    static M lt_idx(int k, const int32_t *last) {
        const __m256i l = _mm256_loadu_si256(reinterpret_cast<const __m256i *>(last));
        return _mm256_castsi256_ps(_mm256_cmpgt_epi32(l, _mm256_set1_epi32(k)));
    }
    // a blend and a full-width store: AMD's vpmaskmovd store is microcoded (Zen 2/3: ~12 cycles
    // each), and the next entry reads these lanes again
    static void store_idx(int32_t *p, M m, int v) {
        const __m256 old = _mm256_loadu_ps(reinterpret_cast<const float *>(p));
        const __m256 idx = _mm256_castsi256_ps(_mm256_set1_epi32(v));
        _mm256_storeu_ps(reinterpret_cast<float *>(p), _mm256_blendv_ps(old, idx, m));
    }
    static float hsum(V v) {
        const __m128 a = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
        const __m128 b = _mm_add_ps(a, _mm_movehl_ps(a, a));
        return _mm_cvtss_f32(_mm_add_ss(b, _mm_movehdup_ps(b)));
    }
    static void reduce(const V *v, int n, float *out) {
        for (int i = 0; i < n; ++i) out[i] = hsum(v[i]);
    }
};
#endif

struct SimdScalar {
    static constexpr int W = 1;
    typedef float V;
    typedef bool M;
    static V zero() { return 0.0f; }
    static V set1(float x) { return x; }
    static V iota() { return 0.0f; }
    static V load(const float *p) { return *p; }
    static void store(float *p, V v) { *p = v; }
    static V add(V a, V b) { return a + b; }
    static V sub(V a, V b) { return a - b; }
    static V mul(V a, V b) { return a * b; }
    static V min(V a, V b) { return a < b ? a : b; }
    static V max(V a, V b) { return a > b ? a : b; }
    static V abs(V a) { return a < 0.0f ? -a : a; }
    static V fma(V a, V b, V c) { return a * b + c; }
    static V fnma(V a, V b, V c) { return c - a * b; }
    static V bcast(const float *p) { return *p; }
    static M ge(V a, V b) { return a >= b; }
    static M le(V a, V b) { return a <= b; }
    static M ge(M m, V a, V b) { return m && a >= b; }
    static M le(M m, V a, V b) { return m && a <= b; }
    static M land(M a, M b) { return a && b; }
    static M lor(M a, M b) { return a || b; }
    static M landnot(M a, M b) { return a && !b; }
    static M none() { return false; }
    static bool any(M m) { return m; }
    static unsigned bits(M m) { return m ? 1u : 0u; }
    static M first_n(int n) { return n > 0; }
    static V sel(M m, V a, V b) { return m ? b : a; }
    static V mask_fma(V acc, M m, V a, V b) { return m ? a * b + acc : acc; }
    static V maskz_mul(M m, V a, V b) { return m ? a * b : 0.0f; }
    static V exp2(V t) {
        t = t < -126.0f ? -126.0f : (t > 126.0f ? 126.0f : t);
        const float n = __builtin_nearbyintf(t);
        const float r = t - n, r2 = r * r;
        const float p = (6.931469440460205e-1f * r + 1.0000001192092896f) +
                        r2 * (5.550713092088699e-2f * r + 2.4022120237350464e-1f) +
                        (r2 * r2) * (1.327647129073739e-3f * r + 9.675541892647743e-3f);
        const int32_t e = (int32_t(n) + 127) << 23;
        float s;
        __builtin_memcpy(&s, &e, 4);
        return p * s;
    }
    static V rcp(V x) { return 1.0f / x; }
    static M lt_idx(int k, const int32_t *last) { return k < *last; }
    static void store_idx(int32_t *p, M m, int v) {
        if (m) *p = v;
    }
    static void reduce(const V *v, int n, float *out) {
        for (int i = 0; i < n; ++i) out[i] = v[i];
    }
};
