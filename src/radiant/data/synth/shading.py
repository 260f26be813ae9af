"""Colours of the synthetic world: albedo as a function of the 3-D surface point, Lambert shading.

Every surface colour depends on the surface point only (multi-octave value noise, stripes, grids,
per-cell hashes), lit by a fixed sun plus ambient light, so the shading is baked in and view
independent: what a 3DGS model with low-order SH can reproduce. A ray that misses the ground gets
a deterministic sky gradient (none does with the survey's tilt and field of view).
"""

from __future__ import annotations

import math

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
    Building,
    SyntheticWorld,
)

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
    m = kind == TERRAIN
    if m.any():
        albedo[m] = _terrain_albedo(world, p[m])
        normal[m] = world.terrain_normal(p[m, 0], p[m, 1])
    for k in np.unique(b_id[b_id >= 0]):
        b = world.buildings[int(k)]
        mk = b_id == k
        lp = b.to_local(p[mk])
        pl = plane[mk]
        normal[mk] = b.planes_n[pl] @ b.rotation.T
        albedo[mk] = _building_albedo(world, b, int(k), lp, pl)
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
    ix = np.searchsorted(xs, x)
    iy = np.searchsorted(ys, y)
    dx = np.minimum(
        np.abs(x - xs[np.clip(ix - 1, 0, len(xs) - 1)]), np.abs(x - xs[np.clip(ix, 0, len(xs) - 1)])
    )
    dy = np.minimum(
        np.abs(y - ys[np.clip(iy - 1, 0, len(ys) - 1)]), np.abs(y - ys[np.clip(iy, 0, len(ys) - 1)])
    )
    kind = world.block_kind(ix, iy)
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

    m = kind == FIELD  # stripes at a per-field angle and period, two crop colours per field
    if m.any():
        xm, ym, bi, bj = x[m], y[m], ix[m], iy[m]
        ang = hash01(bi, bj, salt=11) * math.pi
        period = 1.6 + 2.2 * hash01(bi, bj, salt=12)
        crop_a = np.stack(
            [
                0.35 + 0.4 * hash01(bi, bj, salt=13),
                0.45 + 0.25 * hash01(bi, bj, salt=14),
                0.12 + 0.12 * hash01(bi, bj, salt=15),
            ],
            axis=-1,
        )
        crop_b = crop_a * np.array([0.7, 0.8, 0.6])
        stripe = 0.5 + 0.5 * np.sin(2 * math.pi * (xm * np.cos(ang) + ym * np.sin(ang)) / period)
        out[m] = (crop_b + (crop_a - crop_b) * stripe[:, None]) * (
            0.8 + 0.4 * nz.fbm(xm * 0.9, ym * 0.9, 3)
        )[:, None]

    m = kind == MEADOW  # grass with darker tree clumps
    if m.any():
        xm, ym = x[m], y[m]
        tree = np.clip((nz.fbm(xm * 0.25 + 7.0, ym * 0.25 + 3.0, octaves=2) - 0.58) * 8.0, 0.0, 1.0)[
            :, None
        ]
        canopy = np.array([0.10, 0.26, 0.08]) * (0.7 + 0.6 * nz.fbm(xm * 1.3 + 2.0, ym * 1.3, 2))[:, None]
        out[m] = grass(xm, ym) * (1 - tree) + canopy * tree

    m = kind == FOREST  # dense canopy with crown-scale contrast
    if m.any():
        xm, ym = x[m], y[m]
        crowns = nz.fbm(xm * 0.55 + 11.0, ym * 0.55 - 4.0, octaves=3)
        out[m] = (
            np.array([0.08, 0.22, 0.07]) * (0.5 + 1.0 * crowns)[:, None]
            + np.array([0.05, 0.05, 0.0]) * (nz(xm * 2.1, ym * 2.1) - 0.5)[:, None]
        )

    m = kind == TOWN  # paving slabs with joints, lawns where a coarse noise is high
    if m.any():
        xm, ym = x[m], y[m]
        jx = np.abs((xm / 2.0) - np.round(xm / 2.0))
        jy = np.abs((ym / 2.0) - np.round(ym / 2.0))
        joint = ((jx < 0.06) | (jy < 0.06)).astype(np.float64)
        slab = 0.85 + 0.25 * hash01(np.floor(xm / 2.0), np.floor(ym / 2.0), salt=21)
        paving = (
            np.array([0.62, 0.60, 0.56])
            * (slab * (1 - 0.35 * joint) * (0.85 + 0.3 * nz.fbm(xm * 0.9, ym * 0.9, 2)))[:, None]
        )
        lawn = np.clip((nz.fbm(xm * 0.15 - 9.0, ym * 0.15 + 2.0, octaves=2) - 0.5) * 6.0, 0.0, 1.0)[
            :, None
        ]
        out[m] = paving * (1 - lawn) + grass(xm, ym) * lawn

    m = kind == -1  # asphalt, dashed centre line, edge lines
    if m.any():
        xm, ym, dm = x[m], y[m], dist[m]
        along = np.where(dx[m] < dy[m], ym, xm)
        asphalt = (
            np.array([0.20, 0.20, 0.22]) * (0.8 + 0.45 * nz.fbm(xm * 2.0, ym * 2.0, octaves=2))[:, None]
        )
        dash = (dm < 0.13) & ((along / 5.0 - np.floor(along / 5.0)) < 0.5)
        edge = (dm > ROAD_HALF_WIDTH - 0.35) & (dm < ROAD_HALF_WIDTH - 0.2)
        out[m] = np.where((dash | edge)[:, None], np.array([0.88, 0.88, 0.82]), asphalt)

    m = kind == -2  # sidewalk slabs
    if m.any():
        xm, ym = x[m], y[m]
        along = np.where(dx[m] < dy[m], ym, xm)
        curb = np.abs(along / 1.5 - np.round(along / 1.5)) < 0.05
        out[m] = (
            np.array([0.70, 0.68, 0.64])
            * ((0.9 + 0.2 * nz(xm * 1.7, ym * 1.7)) * np.where(curb, 0.8, 1.0))[:, None]
        )
    return np.clip(out, 0.0, 1.0)


def _building_albedo(world: SyntheticWorld, b: Building, k: int, lp: np.ndarray, plane: np.ndarray) -> np.ndarray:
    nz = world.noise
    lx, ly, z = lp[:, 0], lp[:, 1], lp[:, 2]
    out = np.zeros((len(lp), 3))
    wall = plane < 4
    if wall.any():
        # wall coordinate u runs along the face, v up from the ground level
        u = np.select([plane == 0, plane == 1, plane == 2], [ly, -ly, -lx], lx)[wall]
        v = (z - b.z_ground)[wall]
        n = nz.fbm(u * 0.7 + 31.0 * k, v * 0.7, octaves=3)
        col = b.wall_color * (0.82 + 0.3 * n)[:, None]
        cw, fh = 2.4, 3.0
        cu = np.floor(u / cw)
        fu = u / cw - cu
        row = np.floor(v / fh)
        fv = v / fh - row
        window = (
            (fu > 0.22)
            & (fu < 0.78)
            & (fv > 0.32)
            & (fv < 0.82)
            & (row >= 0)
            & (v < b.z_top - b.z_ground - 0.7)
        )
        glass = np.array([0.16, 0.20, 0.27]) + 0.25 * hash01(cu, row, plane[wall], salt=100 + k)[
            :, None
        ] * np.array([0.9, 0.85, 0.6])
        band = (fv < 0.07) & (row >= 1)
        col = np.where(band[:, None], col * 0.7, col)
        out[wall] = np.where(window[:, None], glass, col)
    roof = ~wall
    if roof.any():
        if b.ridge > 0:
            s_ = np.abs(ly[roof])
            rows = np.floor(s_ / 0.7)
            fr = s_ / 0.7 - rows
            shift = (rows % 2) * 0.5
            fc = (lx[roof] / 0.9 + shift) % 1.0
            tile = 0.8 + 0.2 * hash01(np.floor(lx[roof] / 0.9 + shift), rows, salt=200 + k)
            groove = ((fr < 0.12) | (fc < 0.08)).astype(np.float64)
            n = nz.fbm(lx[roof] * 0.5 + 5.0 * k, ly[roof] * 0.5, octaves=3)
            shade = tile * (1 - 0.3 * groove) * (0.8 + 0.4 * n)
            out[roof] = b.roof_color * shade[:, None]
        else:
            xr, yr = lx[roof], ly[roof]
            n = nz.fbm(xr * 1.2 + 9.0 * k, yr * 1.2, octaves=4)
            col = b.roof_color * (0.75 + 0.5 * n)[:, None]
            rim = np.minimum(b.hx - np.abs(xr), b.hy - np.abs(yr)) < 0.4
            col = np.where(rim[:, None], np.clip(col * 1.5, 0, 1), col)
            cx, cy = np.floor(xr / 3.0), np.floor(yr / 3.0)
            fx, fy = xr / 3.0 - cx, yr / 3.0 - cy
            hsh = hash01(cx, cy, salt=300 + k)
            inside = (fx > 0.2) & (fx < 0.75) & (fy > 0.25) & (fy < 0.7) & ~rim
            vent = inside & (hsh < 0.18)
            panel = inside & (hsh > 0.85)
            col = np.where(vent[:, None], np.array([0.78, 0.78, 0.76]) * (0.85 + 0.3 * n)[:, None], col)
            stripes = (np.floor(yr / 1.0) % 2)[:, None]
            col = np.where(panel[:, None], np.array([0.10, 0.16, 0.32]) * (1.0 + 0.6 * stripes), col)
            out[roof] = col
    return np.clip(out, 0.0, 1.0)
