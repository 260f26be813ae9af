// Forward and backward compositing of one 16x16 tile, written once over the SIMD traits of
// simd.h (a tile row is CH = 16 / W vectors) and compiled once per instruction set.  Included,
// inside an anonymous namespace, after simd.h; no standard headers here.
//
// Both passes walk the tile's list Gaussian by Gaussian, keeping the per-pixel state of the
// tile in L1-resident arrays, and touch only the rows that can hold a pixel with alpha >= 1/255
// (live_rows: one vectorised test for all 16 rows).  The forward folds the opacity into the
// exponent (alpha = 2^(log2 o - sigma log2 e)); the backward recomputes alpha the same way and
// undoes T from the saved final T (T /= 1 - alpha).

// Records are fetched this many list entries ahead (their order in memory is not the list's).
constexpr int PREFETCH = 4;

template <class S>
struct TileFrame {
    static constexpr int W = S::W;
    static constexpr int CH = TILE / W;
    typename S::V pxv[CH];  // pixel-centre x of the lanes of a row
    typename S::V pyv[CH];  // pixel-centre y of the tile's rows (row r in lane r % W of vector r / W)
    typename S::M cols[CH];  // lanes inside the image
    int px0, py0, ncol, nrow;
    float x_lo, x_hi;  // the tile's pixel-centre x range

    TileFrame(int tile, const TileArgs &a) {
        px0 = (tile % a.tiles_x) * TILE;
        py0 = (tile / a.tiles_x) * TILE;
        ncol = a.W - px0 < TILE ? a.W - px0 : TILE;
        nrow = a.H - py0 < TILE ? a.H - py0 : TILE;
        for (int h = 0; h < CH; ++h) {
            pxv[h] = S::add(S::iota(), S::set1(float(px0 + h * W) + 0.5f));
            pyv[h] = S::add(S::iota(), S::set1(float(py0 + h * W) + 0.5f));
            cols[h] = S::first_n(ncol - h * W);
        }
        x_lo = float(px0) + 0.5f;
        x_hi = float(px0) + float(TILE) - 0.5f;
    }

    // Bit r: row r may hold a pixel with alpha >= 1/255.  On a row, sigma(dx) =
    // A/2 (dx - dx*)^2 + s_min with dx* = -B dy / A and s_min = dy^2 (C - B^2/A) / 2; alpha >=
    // 1/255 needs sigma <= ln(255 o) = slim (with a +0.05 margin, alpha down to 0.95/255) and the
    // x interval gets one pixel of slack, so a skipped row never holds a contributing pixel despite
    // rounding.  Forward and backward use this same test, so they walk the same pixels.
    // Also writes dy = my - py and qc dy^2 of every row (the per-row terms of the exponent).
    // SPLIT (two vectors per row, AVX2): the same test for each vector's own x range, bit r of
    // half[h] for vector h of row r; the row's bit is their union.  A vector that fails it holds
    // no lane with alpha >= 1/255, so skipping it changes nothing (bit-identical).
    static constexpr bool SPLIT = CH == 2;
    unsigned live_rows(const Rec &g, float *dy_out, float *qc_out, unsigned *half) const {
        typedef typename S::V V;
        typedef typename S::M M;
        unsigned rows = 0;
        const V my = S::set1(g.my), hs = S::set1(g.hs), toa = S::set1(g.toa), boa = S::set1(g.boa);
        const V slim = S::set1(g.slim), mx = S::set1(g.mx), qc = S::set1(g.qc), one = S::set1(1.0f);
        if constexpr (SPLIT) half[0] = half[1] = 0;
        for (int h = 0; h < CH; ++h) {
            const V dy = S::sub(my, pyv[h]);
            const V dy2 = S::mul(dy, dy);
            S::store(dy_out + h * W, dy);
            S::store(qc_out + h * W, S::mul(qc, dy2));
            const V s_min = S::mul(dy2, hs);
            const V hw2 = S::mul(S::sub(slim, s_min), toa);  // squared half-width of the live x range
            const V cx = S::fma(boa, dy, mx);                 // x where sigma is least on the row
            const M s_ok = S::le(s_min, slim);
            // rows of this group that may hold a live pixel with its x centre in [lo, hi]
            auto live_in = [&](float lo, float hi) {
                const V gap = S::sub(S::max(S::sub(S::set1(lo), cx), S::sub(cx, S::set1(hi))), one);
                const M inside = S::lor(S::le(gap, S::zero()), S::le(S::mul(gap, gap), hw2));
                return S::bits(S::land(s_ok, inside)) << (h * W);
            };
            if constexpr (SPLIT) {
                for (int c = 0; c < 2; ++c) half[c] |= live_in(x_lo + float(c * W), x_lo + float(c * W + W - 1));
            } else {
                rows |= live_in(x_lo, x_hi);
            }
        }
        if constexpr (SPLIT) rows = half[0] | half[1];
        return rows;
    }
};

template <class S, int D>
void tile_fwd(int tile, const TileArgs &a) {
    typedef typename S::V V;
    typedef typename S::M M;
    constexpr int W = S::W, CH = TILE / W;
    const TileFrame<S> f(tile, a);
    alignas(64) float T[TILE * TILE];
    alignas(64) float acc[D][TILE * TILE];
    alignas(64) int32_t last[TILE * TILE];
    M active[TILE * CH];
    for (int i = 0; i < TILE * TILE; ++i) {
        T[i] = 1.0f;
        last[i] = 0;
        for (int c = 0; c < D; ++c) acc[c][i] = 0.0f;
    }
    for (int r = 0; r < TILE; ++r)
        for (int h = 0; h < CH; ++h) active[r * CH + h] = r < f.nrow ? f.cols[h] : S::none();
    unsigned rows_active = f.nrow >= TILE ? 0xffffu : (1u << f.nrow) - 1u;
    constexpr bool SPLIT = TileFrame<S>::SPLIT;
    unsigned vec_active[2] = {rows_active, rows_active};  // SPLIT: rows whose vector h has an active lane
    const V thr = S::set1(ALPHA_THRESHOLD), amax = S::set1(ALPHA_MAX), tstop = S::set1(T_STOP);
    const int kb = a.tile_off[tile], ke = a.tile_off[tile + 1];
    for (int k = kb; k < ke && rows_active; ++k) {
        if (k + PREFETCH < ke) __builtin_prefetch(a.rec + a.tile_rec[k + PREFETCH]);
        const Rec &g = a.rec[a.tile_rec[k]];
        alignas(64) float dyr[TILE], qcr[TILE];
        unsigned half[2];
        unsigned rows = f.live_rows(g, dyr, qcr, half) & rows_active;
        if constexpr (SPLIT) {
            half[0] &= vec_active[0];
            half[1] &= vec_active[1];
            rows = half[0] | half[1];
        }
        if (!rows) continue;
        // exponent t = log2 o - sigma log2 e = (lop - qa dx^2) - qc dy^2 - qb dx dy
        const V lop = S::set1(g.lop), qa = S::set1(g.qa), qb = S::set1(g.qb);
        V base[CH], qbdx[CH], col[D];
        for (int h = 0; h < CH; ++h) {
            const V dx = S::sub(S::set1(g.mx), f.pxv[h]);
            base[h] = S::fnma(S::mul(qa, dx), dx, lop);
            qbdx[h] = S::mul(qb, dx);
        }
        for (int c = 0; c < D; ++c) col[c] = S::set1(g.col[c]);
        const int idx1 = k - kb + 1;
        do {
            const int r = __builtin_ctz(rows);
            rows &= rows - 1;
            const V dyv = S::bcast(dyr + r), qc2 = S::bcast(qcr + r);
            bool stopped = false;
            for (int h = 0; h < CH; ++h) {
                if constexpr (SPLIT)
                    if (!((half[h] >> r) & 1u)) continue;
                const int o = r * TILE + h * W, q = r * CH + h;
                const V t = S::fnma(qbdx[h], dyv, S::sub(base[h], qc2));
                // sigma >= 0 <=> t <= lop
                const M live = S::le(active[q], t, lop);
                const V al = S::min(S::exp2(t), amax);
                const M ok = S::ge(live, al, thr);
                const V Tv = S::load(T + o);
                const V nT = S::fnma(al, Tv, Tv);
                const M stop = S::le(ok, nT, tstop);
                const M use = S::landnot(ok, stop);
                // the weights zeroed outside `use` and full-width stores: a load cannot take its data
                // from a masked store still in flight, and the next entry reads these rows again
                const V w = S::maskz_mul(use, al, Tv);
                for (int c = 0; c < D; ++c) S::store(acc[c] + o, S::fma(w, col[c], S::load(acc[c] + o)));
                S::store(T + o, S::sel(use, Tv, nT));
                S::store_idx(last + o, use, idx1);
                if (S::any(stop)) {
                    active[q] = S::landnot(active[q], stop);
                    if constexpr (SPLIT)
                        if (!S::any(active[q])) vec_active[h] &= ~(1u << r);
                    stopped = true;
                }
            }
            if (stopped) {
                M any_left = S::none();
                for (int h = 0; h < CH; ++h) any_left = S::lor(any_left, active[r * CH + h]);
                if (!S::any(any_left)) rows_active &= ~(1u << r);
            }
        } while (rows);
    }
    for (int r = 0; r < f.nrow; ++r) {
        const size_t p0 = size_t(f.py0 + r) * a.W + f.px0;
        for (int i = 0; i < f.ncol; ++i) {
            const int o = r * TILE + i;
            const size_t p = p0 + i;
            for (int c = 0; c < D; ++c) a.render[p * D + c] = acc[c][o] + (a.bg ? T[o] * a.bg[c] : 0.0f);
            a.alpha[p] = 1.0f - T[o];
            a.last[p] = last[o];
            a.t_final[p] = T[o];
        }
    }
}

// Backward of one tile.  Per pixel it walks the entries the forward blended, last to first,
// undoing T.  Per entry, with v_sigma the gradient of sigma at a pixel (dx = mx - px,
// dy = my - py):
//   dL/dmx = sum v_sigma (ca dx + cb dy),  dL/dmy = sum v_sigma (cb dx + cc dy),
//   dL/dca = sum v_sigma dx^2 / 2, dL/dcb = sum v_sigma dx dy, dL/dcc = sum v_sigma dy^2 / 2,
//   dL/do = sum exp(-sigma) dL/dalpha = -sum v_sigma / o,
// and v_sigma = -o exp(-sigma) dL/dalpha = -P with P = alpha_unclamped dL/dalpha.  Since dx is
// fixed per lane and dy per row, it keeps per lane only S = sum P, Y = sum dy P and
// Y2 = sum dy^2 P over the rows, and forms the moments once per entry:
//   sum v_sigma dx = -lanesum(S dx), sum v_sigma dx^2 = -lanesum(S dx^2),
//   sum v_sigma dy = -lanesum(Y), sum v_sigma dy^2 = -lanesum(Y2), sum v_sigma dx dy = -lanesum(Y dx).
// The colour term of dL/dalpha, sum_c (col_c T_n - buf_c / (1 - alpha)) vr_c, keeps buf . vr
// (one value per pixel, buf the colour composited behind the entry) instead of buf per channel.
// ABS: also sum |dL/dmeans2d| per pixel (gsplat's absgrad), which needs the per-pixel terms.
template <class S, int D, bool ABS>
void tile_bwd(int tile, const TileArgs &a) {
    typedef typename S::V V;
    typedef typename S::M M;
    constexpr int W = S::W, CH = TILE / W;
    constexpr int SS = slot_stride(D, ABS);
    const TileFrame<S> f(tile, a);
    alignas(64) float T[TILE * TILE], Tfva[TILE * TILE], bv[TILE * TILE], vr[D][TILE * TILE];
    alignas(64) int32_t last[TILE * TILE];
    int row_last[TILE];
    constexpr bool SPLIT = TileFrame<S>::SPLIT;
    int vec_last[SPLIT ? 2 * TILE : 1];  // SPLIT: the longest walk of vector h of row r, at 2 r + h
    for (int r = 0; r < TILE; ++r) {
        row_last[r] = 0;
        for (int i = 0; i < TILE; ++i) {
            const int o = r * TILE + i;
            const bool inside = r < f.nrow && i < f.ncol;
            const size_t p = inside ? size_t(f.py0 + r) * a.W + f.px0 + i : 0;
            last[o] = inside ? a.last[p] : 0;
            row_last[r] = row_last[r] > last[o] ? row_last[r] : last[o];
            T[o] = inside ? a.t_final[p] : 1.0f;
            // dL/dalpha_pixel - sum_c bg_c dL/drender_c, pre-combined (alpha = 1 - T_final), times
            // T_final: the background term of every entry's dL/dalpha is this / (1 - alpha)
            float bgdot = 0.0f;
            for (int c = 0; c < D; ++c) {
                vr[c][o] = inside ? a.v_render[p * D + c] : 0.0f;
                if (a.bg) bgdot += a.bg[c] * vr[c][o];
            }
            const float va = inside ? (a.v_alpha ? a.v_alpha[p] : 0.0f) - bgdot : 0.0f;
            Tfva[o] = T[o] * va;
            bv[o] = 0.0f;
        }
        if constexpr (SPLIT)
            for (int h = 0; h < 2; ++h) {
                int m = 0;
                for (int i = h * W; i < h * W + W; ++i) m = m > last[r * TILE + i] ? m : last[r * TILE + i];
                vec_last[2 * r + h] = m;
            }
    }
    // rows in decreasing order of their longest walk: as k falls, rows join the walked set
    int order[TILE];
    for (int r = 0; r < TILE; ++r) {
        int i = r;
        while (i > 0 && row_last[order[i - 1]] < row_last[r]) {
            order[i] = order[i - 1];
            --i;
        }
        order[i] = r;
    }
    const int max_last = row_last[order[0]];
    const int kb = a.tile_off[tile], ke = a.tile_off[tile + 1];
    // entries at or beyond max_last contributed to no pixel of this tile
    for (int k = kb + max_last; k < ke; ++k) {
        float *s = a.slots + size_t(a.tile_slot[k]) * SS;
        for (int q = 0; q < SS; ++q) s[q] = 0.0f;
    }
    const V thr = S::set1(ALPHA_THRESHOLD), amax = S::set1(ALPHA_MAX), one = S::set1(1.0f);
    unsigned walked = 0;
    int next_row = 0;
    for (int k = kb + max_last - 1; k >= kb; --k) {
        const int kk = k - kb;  // pixel walked this entry iff kk < last
        while (next_row < TILE && row_last[order[next_row]] > kk) walked |= 1u << order[next_row++];
        float *s = a.slots + size_t(a.tile_slot[k]) * SS;
        if (k - PREFETCH >= kb) __builtin_prefetch(a.rec + a.tile_rec[k - PREFETCH]);
        const Rec &g = a.rec[a.tile_rec[k]];
        alignas(64) float dyr[TILE], qcr[TILE], dy2r[TILE];
        unsigned half[2];
        unsigned rows = f.live_rows(g, dyr, qcr, half) & walked;
        if (!rows) {
            for (int q = 0; q < SS; ++q) s[q] = 0.0f;
            continue;
        }
        for (int r = 0; r < TILE; ++r) dy2r[r] = dyr[r] * dyr[r];
        // the conic from the record's exponent coefficients (no gather from the [N, 3] array)
        const float ca = 2.0f * g.qa * (1.0f / LOG2E), cb = g.qb * (1.0f / LOG2E), cc = 2.0f * g.qc * (1.0f / LOG2E);
        const float op = g.op;
        const V lop = S::set1(g.lop), qa = S::set1(g.qa), qb = S::set1(g.qb);
        const V cbv = S::set1(cb), ccv = S::set1(cc);
        V dx[CH], base[CH], qbdx[CH], cadx[CH], cbdx[CH], col[D];
        V Sa[CH], Y[CH], Y2[CH], sc[D][CH], ax[CH], ay[CH];
        for (int h = 0; h < CH; ++h) {
            dx[h] = S::sub(S::set1(g.mx), f.pxv[h]);
            base[h] = S::fnma(S::mul(qa, dx[h]), dx[h], lop);
            qbdx[h] = S::mul(qb, dx[h]);
            cadx[h] = S::mul(S::set1(ca), dx[h]);
            cbdx[h] = S::mul(cbv, dx[h]);
            Sa[h] = Y[h] = Y2[h] = ax[h] = ay[h] = S::zero();
            for (int c = 0; c < D; ++c) sc[c][h] = S::zero();
        }
        for (int c = 0; c < D; ++c) col[c] = S::set1(g.col[c]);
        do {
            const int r = __builtin_ctz(rows);
            rows &= rows - 1;
            const V dyv = S::bcast(dyr + r), dy2v = S::bcast(dy2r + r), qc2 = S::bcast(qcr + r);
            for (int h = 0; h < CH; ++h) {
                // a vector no lane of which walks this entry, or outside its x range: nothing changes
                if constexpr (SPLIT)
                    if (!((half[h] >> r) & 1u) || kk >= vec_last[2 * r + h]) continue;
                const int o = r * TILE + h * W;
                const V t = S::fnma(qbdx[h], dyv, S::sub(base[h], qc2));
                const M live = S::le(S::lt_idx(kk, last + o), t, lop);
                const V ov = S::exp2(t);
                const V al = S::min(ov, amax);
                const M ok = S::ge(live, al, thr);
                const V ra = S::rcp(S::sub(one, al));
                const V Tv = S::load(T + o);
                const V Tn = S::mul(Tv, ra);
                const V fac = S::maskz_mul(ok, al, Tn);
                V vrc[D];
                for (int c = 0; c < D; ++c) vrc[c] = S::load(vr[c] + o);
                V cv = S::mul(col[0], vrc[0]);
                for (int c = 1; c < D; ++c) cv = S::fma(col[c], vrc[c], cv);
                const V bvv = S::load(bv + o);
                const V v_a = S::fma(Tn, cv, S::mul(S::sub(S::load(Tfva + o), bvv), ra));
                for (int c = 0; c < D; ++c) sc[c][h] = S::fma(fac, vrc[c], sc[c][h]);
                S::store(bv + o, S::fma(fac, cv, bvv));
                const V P = S::maskz_mul(S::le(ok, ov, amax), ov, v_a);
                Sa[h] = S::add(Sa[h], P);
                Y[h] = S::fma(dyv, P, Y[h]);
                Y2[h] = S::fma(dy2v, P, Y2[h]);
                if (ABS) {
                    ax[h] = S::add(ax[h], S::abs(S::mul(P, S::fma(cbv, dyv, cadx[h]))));
                    ay[h] = S::add(ay[h], S::abs(S::mul(P, S::fma(ccv, dyv, cbdx[h]))));
                }
                S::store(T + o, S::sel(ok, Tv, Tn));
            }
        } while (rows);
        // per-lane partial sums (over the CH vectors of a row in a fixed order), then lane sums
        constexpr int NR = 6 + D + (ABS ? 2 : 0);
        auto parts = [&](int h, V *part) {
            const V sdx = S::mul(Sa[h], dx[h]);
            part[0] = sdx;
            part[1] = S::mul(sdx, dx[h]);
            part[2] = Y[h];
            part[3] = Y2[h];
            part[4] = S::mul(Y[h], dx[h]);
            part[5] = Sa[h];
            for (int c = 0; c < D; ++c) part[6 + c] = sc[c][h];
            if (ABS) {
                part[6 + D] = ax[h];
                part[NR - 1] = ay[h];
            }
        };
        V red[NR];
        parts(0, red);
        for (int h = 1; h < CH; ++h) {
            V part[NR];
            parts(h, part);
            for (int i = 0; i < NR; ++i) red[i] = S::add(red[i], part[i]);
        }
        float m[NR];
        S::reduce(red, NR, m);
        // v_sigma = -P: the moments of v_sigma are the negated sums
        const float m1 = -m[0], m2 = -m[1], my1 = -m[2], my2 = -m[3], mxy = -m[4];
        s[0] = ca * m1 + cb * my1;
        s[1] = cb * m1 + cc * my1;
        s[2] = 0.5f * m2;
        s[3] = mxy;
        s[4] = 0.5f * my2;
        s[5] = m[5] / op;
        for (int c = 0; c < D; ++c) s[SLOT_BASE + c] = m[6 + c];
        if (ABS) {
            s[SLOT_BASE + D] = m[6 + D];
            s[SLOT_BASE + D + 1] = m[NR - 1];
        }
    }
}

template <class S>
TileKernels make_kernels(const char *name) {
    TileKernels k;
    k.name = name;
    k.fwd[0] = tile_fwd<S, 1>;
    k.fwd[1] = tile_fwd<S, 3>;
    k.fwd[2] = tile_fwd<S, 4>;
    k.bwd[0] = tile_bwd<S, 1, false>;
    k.bwd[1] = tile_bwd<S, 3, false>;
    k.bwd[2] = tile_bwd<S, 4, false>;
    k.bwd_abs[0] = tile_bwd<S, 1, true>;
    k.bwd_abs[1] = tile_bwd<S, 3, true>;
    k.bwd_abs[2] = tile_bwd<S, 4, true>;
    return k;
}
