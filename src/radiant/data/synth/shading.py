"""Colours of the synthetic world: albedo as a function of the 3-D surface point, Lambert shading.

Every surface colour depends on the surface point only (multi-octave value noise, stripes, grids,
per-cell hashes), lit by a fixed sun plus ambient light, so the shading is baked in and view
independent: what a 3DGS model with low-order SH can reproduce. A ray that misses the ground gets
a deterministic sky gradient (none does with the survey's tilt and field of view).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from radiant.data.synth.noise import hash01
from radiant.data.synth.world import (
    FIELD,
    FOREST,
    MEADOW,
    ROAD_HALF_WIDTH,
    SIDEWALK_WIDTH,
    SKY,
    TERRAIN,
    TOWN,
    SyntheticWorld,
)

Colour = Callable[[np.ndarray, np.ndarray], np.ndarray]  # colours [n, 3] at points (x [n], y [n])

SKY_ZENITH = np.array([0.35, 0.55, 0.85])
SKY_HORIZON = np.array([0.80, 0.86, 0.92])
SUN_DIRECTION = np.array([-0.45, -0.55, 0.70]) / np.linalg.norm([-0.45, -0.55, 0.70])
AMBIENT = 0.42


def shade(
    world: SyntheticWorld, p: np.ndarray, d: np.ndarray, kind: np.ndarray, b_id: np.ndarray, plane: np.ndarray
) -> np.ndarray:
    """Shaded colour [R, 3] in [0, 1] of ray hits at points ``p`` [R, 3] along directions ``d``, of
    surface ``kind``, building index ``b_id`` (-1 for none) and entry plane ``plane``."""
    R = len(p)
    albedo = np.zeros((R, 3))
    normal = np.zeros((R, 3))
    normal[:, 2] = 1.0
    ti = np.flatnonzero(kind == TERRAIN)
    if len(ti):
        pt = p[ti]
        albedo[ti] = _terrain_albedo(world, pt)
        normal[ti] = world.terrain_normal(pt[:, 0], pt[:, 1])
    # building hits sorted by building (in ray order within one): each building's frame
    # takes one slice, their textures are computed for all buildings at once
    hits = np.flatnonzero(b_id >= 0)
    if len(hits):
        hits = hits[np.argsort(b_id[hits], kind="stable")]
        ks, starts = np.unique(b_id[hits], return_index=True)
        local = np.empty((len(hits), 3))
        for k, i0, i1 in zip(ks.tolist(), starts.tolist(), [*starts[1:].tolist(), len(hits)], strict=True):
            b = world.buildings[k]
            idx = hits[i0:i1]
            normal[idx] = b.planes_n[plane[idx]] @ b.rotation.T
            local[i0:i1] = b.to_local(p[idx])
        albedo[hits] = _building_albedo(world, b_id[hits], local, plane[hits])
    lam = np.clip(normal @ SUN_DIRECTION, 0.0, 1.0)
    rgb = albedo * (AMBIENT + (1.0 - AMBIENT) * lam)[:, None]
    sky = kind == SKY
    if sky.any():
        # deterministic gradient by elevation of the ray direction
        e = np.clip(d[sky, 2], 0.0, 1.0)[:, None]
        rgb[sky] = SKY_HORIZON * (1 - e) + SKY_ZENITH * e
    return np.clip(rgb, 0.0, 1.0)


def _terrain_albedo(world: SyntheticWorld, p: np.ndarray) -> np.ndarray:
    x, y = p[:, 0], p[:, 1]
    nz = world.noise
    xs, ys = world.roads_x, world.roads_y
    if len(p) == 0:
        return np.zeros((0, 3))
    ix = np.searchsorted(xs, x)
    iy = np.searchsorted(ys, y)
    # per-block quantities are evaluated once per block (i, j) of the points' index range and
    # looked up per point: a few dozen blocks instead of one evaluation per point (land use:
    # once per world)
    li, lj = ix - ix.min(), iy - iy.min()
    bi, bj = np.meshgrid(np.arange(ix.min(), ix.max() + 1), np.arange(iy.min(), iy.max() + 1), indexing="ij")
    block = li * bi.shape[1] + lj
    # the roads each side of a point's block (beyond the outermost road: that road twice)
    west, east = xs[np.clip(bi[:, 0] - 1, 0, len(xs) - 1)], xs[np.clip(bi[:, 0], 0, len(xs) - 1)]
    south, north = ys[np.clip(bj[0] - 1, 0, len(ys) - 1)], ys[np.clip(bj[0], 0, len(ys) - 1)]
    dx = np.minimum(np.abs(x - west[li]), np.abs(x - east[li]))
    dy = np.minimum(np.abs(y - south[lj]), np.abs(y - north[lj]))
    kind = world.block_kinds[ix, iy]
    dist = np.minimum(dx, dy)
    on_road = dist < ROAD_HALF_WIDTH
    on_walk = ~on_road & (dist < ROAD_HALF_WIDTH + SIDEWALK_WIDTH) & (kind == TOWN)
    kind = np.where(on_road, -1, np.where(on_walk, -2, kind))
    out = np.zeros((len(x), 3))

    def grass(xm: np.ndarray, ym: np.ndarray) -> np.ndarray:
        fine = nz.fbm(xm * 0.9, ym * 0.9, octaves=3)
        coarse = nz(xm * 0.08 + 40.0, ym * 0.08 - 13.0)
        return (
            np.array([0.30, 0.50, 0.18]) * (0.75 + 0.5 * fine)[:, None]
            + np.array([0.12, 0.08, 0.02]) * (coarse - 0.5)[:, None]
        )

    m = np.flatnonzero(kind == FIELD)  # stripes at a per-field angle and period, two crop colours
    if len(m):
        xm, ym, bm = x[m], y[m], block[m]
        ang = hash01(bi, bj, salt=11).ravel() * math.pi
        period = (1.6 + 2.2 * hash01(bi, bj, salt=12)).ravel()[bm]
        crop_a = np.stack(
            [
                0.35 + 0.4 * hash01(bi, bj, salt=13),
                0.45 + 0.25 * hash01(bi, bj, salt=14),
                0.12 + 0.12 * hash01(bi, bj, salt=15),
            ],
            axis=-1,
        ).reshape(-1, 3)
        crop_b = crop_a * np.array([0.7, 0.8, 0.6])
        crop_d = crop_a - crop_b
        stripe = 0.5 + 0.5 * np.sin(2 * math.pi * (xm * np.cos(ang)[bm] + ym * np.sin(ang)[bm]) / period)
        out[m] = (crop_b[bm] + crop_d[bm] * stripe[:, None]) * (
            0.8 + 0.4 * nz.fbm(xm * 0.9, ym * 0.9, 3)
        )[:, None]

    m = np.flatnonzero(kind == MEADOW)  # grass with darker tree clumps
    if len(m):
        xm, ym = x[m], y[m]
        tree = np.clip((nz.fbm(xm * 0.25 + 7.0, ym * 0.25 + 3.0, octaves=2) - 0.58) * 8.0, 0.0, 1.0)[
            :, None
        ]

        def canopy(xm: np.ndarray, ym: np.ndarray) -> np.ndarray:
            return np.array([0.10, 0.26, 0.08]) * (0.7 + 0.6 * nz.fbm(xm * 1.3 + 2.0, ym * 1.3, 2))[:, None]

        out[m] = _blend(xm, ym, tree, grass, canopy)

    m = np.flatnonzero(kind == FOREST)  # dense canopy with crown-scale contrast
    if len(m):
        xm, ym = x[m], y[m]
        crowns = nz.fbm(xm * 0.55 + 11.0, ym * 0.55 - 4.0, octaves=3)
        out[m] = (
            np.array([0.08, 0.22, 0.07]) * (0.5 + 1.0 * crowns)[:, None]
            + np.array([0.05, 0.05, 0.0]) * (nz(xm * 2.1, ym * 2.1) - 0.5)[:, None]
        )

    m = np.flatnonzero(kind == TOWN)  # paving slabs with joints, lawns where a coarse noise is high
    if len(m):
        xm, ym = x[m], y[m]

        def paving(xm: np.ndarray, ym: np.ndarray) -> np.ndarray:
            jx = np.abs((xm / 2.0) - np.round(xm / 2.0))
            jy = np.abs((ym / 2.0) - np.round(ym / 2.0))
            joint = ((jx < 0.06) | (jy < 0.06)).astype(np.float64)
            slab = 0.85 + 0.25 * hash01(np.floor(xm / 2.0), np.floor(ym / 2.0), salt=21)
            return (
                np.array([0.62, 0.60, 0.56])
                * (slab * (1 - 0.35 * joint) * (0.85 + 0.3 * nz.fbm(xm * 0.9, ym * 0.9, 2)))[:, None]
            )

        lawn = np.clip((nz.fbm(xm * 0.15 - 9.0, ym * 0.15 + 2.0, octaves=2) - 0.5) * 6.0, 0.0, 1.0)[
            :, None
        ]
        out[m] = _blend(xm, ym, lawn, paving, grass)

    m = np.flatnonzero(kind == -1)  # asphalt, dashed centre line, edge lines
    if len(m):
        xm, ym, dm = x[m], y[m], dist[m]
        along = np.where(dx[m] < dy[m], ym, xm)
        asphalt = (
            np.array([0.20, 0.20, 0.22]) * (0.8 + 0.45 * nz.fbm(xm * 2.0, ym * 2.0, octaves=2))[:, None]
        )
        dash = (dm < 0.13) & ((along / 5.0 - np.floor(along / 5.0)) < 0.5)
        edge = (dm > ROAD_HALF_WIDTH - 0.35) & (dm < ROAD_HALF_WIDTH - 0.2)
        out[m] = np.where((dash | edge)[:, None], np.array([0.88, 0.88, 0.82]), asphalt)

    m = np.flatnonzero(kind == -2)  # sidewalk slabs
    if len(m):
        xm, ym = x[m], y[m]
        along = np.where(dx[m] < dy[m], ym, xm)
        curb = np.abs(along / 1.5 - np.round(along / 1.5)) < 0.05
        out[m] = (
            np.array([0.70, 0.68, 0.64])
            * ((0.9 + 0.2 * nz(xm * 1.7, ym * 1.7)) * np.where(curb, 0.8, 1.0))[:, None]
        )
    return np.clip(out, 0.0, 1.0)


def _blend(x: np.ndarray, y: np.ndarray, w: np.ndarray, first: Colour, second: Colour) -> np.ndarray:
    """``first(x, y) * (1 - w) + second(x, y) * w`` [n, 3] for weights ``w`` [n, 1] in [0, 1],
    each colour evaluated only where its factor is not 0: the colours are positive and
    finite, so a term with factor 0 adds exactly 0 and one with factor 1 is exact."""
    out = np.zeros((len(w), 3))
    a = np.flatnonzero(w[:, 0] < 1.0)
    b = np.flatnonzero(w[:, 0] > 0.0)
    out[a] = first(x[a], y[a]) * (1 - w[a])
    out[b] += second(x[b], y[b]) * w[b]
    return out


def _building_albedo(world: SyntheticWorld, k: np.ndarray, lp: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """Albedo [n, 3] of building hits: building index ``k`` [n], point in its frame ``lp``
    [n, 3], entry plane ``plane`` [n]. Per-building values are gathered per hit."""
    nz = world.noise
    bs = world.buildings
    z_ground = np.array([b.z_ground for b in bs])[k]
    lx, ly, z = lp[:, 0], lp[:, 1], lp[:, 2]
    out = np.zeros((len(lp), 3))
    w = np.flatnonzero(plane < 4)
    if len(w):
        kw, pw = k[w], plane[w]
        # wall coordinate u runs along the face, v up from the ground level
        u = np.select([pw == 0, pw == 1, pw == 2], [ly[w], -ly[w], -lx[w]], lx[w])
        v = z[w] - z_ground[w]
        n = nz.fbm(u * 0.7 + 31.0 * kw, v * 0.7, octaves=3)
        col = np.array([b.wall_color for b in bs])[kw] * (0.82 + 0.3 * n)[:, None]
        cw, fh = 2.4, 3.0
        cu = np.floor(u / cw)
        fu = u / cw - cu
        row = np.floor(v / fh)
        fv = v / fh - row
        below_top = np.array([b.z_top - b.z_ground - 0.7 for b in bs])[kw]
        window = (fu > 0.22) & (fu < 0.78) & (fv > 0.32) & (fv < 0.82) & (row >= 0) & (v < below_top)
        glass = np.array([0.16, 0.20, 0.27]) + 0.25 * hash01(cu, row, pw, salt=100 + kw)[
            :, None
        ] * np.array([0.9, 0.85, 0.6])
        band = (fv < 0.07) & (row >= 1)
        col = np.where(band[:, None], col * 0.7, col)
        out[w] = np.where(window[:, None], glass, col)
    roof = plane >= 4
    gable = np.array([b.ridge > 0 for b in bs])[k]
    roof_color = np.array([b.roof_color for b in bs])
    g = np.flatnonzero(roof & gable)
    if len(g):
        kg, xg, yg = k[g], lx[g], ly[g]
        s_ = np.abs(yg)
        rows = np.floor(s_ / 0.7)
        fr = s_ / 0.7 - rows
        shift = (rows % 2) * 0.5
        fc = (xg / 0.9 + shift) % 1.0
        tile = 0.8 + 0.2 * hash01(np.floor(xg / 0.9 + shift), rows, salt=200 + kg)
        groove = ((fr < 0.12) | (fc < 0.08)).astype(np.float64)
        n = nz.fbm(xg * 0.5 + 5.0 * kg, yg * 0.5, octaves=3)
        shade = tile * (1 - 0.3 * groove) * (0.8 + 0.4 * n)
        out[g] = roof_color[kg] * shade[:, None]
    f = np.flatnonzero(roof & ~gable)
    if len(f):
        kf, xr, yr = k[f], lx[f], ly[f]
        n = nz.fbm(xr * 1.2 + 9.0 * kf, yr * 1.2, octaves=4)
        col = roof_color[kf] * (0.75 + 0.5 * n)[:, None]
        hx, hy = np.array([b.hx for b in bs])[kf], np.array([b.hy for b in bs])[kf]
        rim = np.minimum(hx - np.abs(xr), hy - np.abs(yr)) < 0.4
        col = np.where(rim[:, None], np.clip(col * 1.5, 0, 1), col)
        cx, cy = np.floor(xr / 3.0), np.floor(yr / 3.0)
        fx, fy = xr / 3.0 - cx, yr / 3.0 - cy
        hsh = hash01(cx, cy, salt=300 + kf)
        inside = (fx > 0.2) & (fx < 0.75) & (fy > 0.25) & (fy < 0.7) & ~rim
        vent = inside & (hsh < 0.18)
        panel = inside & (hsh > 0.85)
        col = np.where(vent[:, None], np.array([0.78, 0.78, 0.76]) * (0.85 + 0.3 * n)[:, None], col)
        stripes = (np.floor(yr / 1.0) % 2)[:, None]
        col = np.where(panel[:, None], np.array([0.10, 0.16, 0.32]) * (1.0 + 0.6 * stripes), col)
        out[f] = col
    return np.clip(out, 0.0, 1.0)
