"""The synthetic aerial scene: a procedural town on hilly terrain, ray cast in numpy, as COLMAP.

It is Radiant's embedded default and a small stand-in for Mill-19. The world (z up, ground
area ``[-extent, extent]²`` centred at the origin) is

* a smooth **terrain** height field (Gaussian hills plus long sinusoidal swells) that
  extends beyond the area, so every downward ray hits ground;
* a **road grid** at irregular spacing splitting the land into blocks, each a town block
  (paving and lawns), a crop field (stripes at a per-field angle and period), a meadow
  with tree clumps, or forest;
* **buildings** in the town blocks: convex prisms (box with a flat roof, or a box with a
  gable roof), optionally yawed, with windows and floor bands on the walls, parapets, vents
  and panels on flat roofs, tile rows on pitched roofs.

Every surface colour is a function of the 3-D surface point only (multi-octave value
noise, stripes, grids, per-cell hashes), shaded with Lambert's law under a fixed sun plus
ambient light — so the shading is baked in and view independent, which is what a 3DGS
model with low-order SH can reproduce.

Rays are cast independently of any Gaussian rasterizer: terrain by conservative
Lipschitz stepping along the ray (the step never passes the surface because the terrain
slope is bounded) followed by Newton refinement; buildings analytically by Cyrus–Beck
clipping against each prism's planes. Images use 2×2 supersampling. A ray that would miss
the ground (it cannot with the survey's tilt and field of view) gets a deterministic sky
gradient.

The survey is a drone-like lawn-mower grid: strips along x, flown alternately in +x and
-x, each camera tilted forward by ``tilt_deg`` off nadir, at an altitude chosen so
neighbouring views overlap by at least ``min_overlap``. Sparse points are first hits of
pixel-centre rays of the written images, coloured with the exact shaded colour at that
point. Each point's track lists its source image and pixel plus every other view that
sees it unoccluded (checked with the ray caster), at its exact projection.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from radiant._atomic import write_json_atomic
from radiant.data.camera import Camera

GENERATOR_VERSION = 2  # 2: split.json (line starts are not held out)
SKY_ZENITH = np.array([0.35, 0.55, 0.85])
SKY_HORIZON = np.array([0.80, 0.86, 0.92])
SUN_DIRECTION = np.array([-0.45, -0.55, 0.70]) / np.linalg.norm([-0.45, -0.55, 0.70])
AMBIENT = 0.42
ROAD_HALF_WIDTH = 1.8
SIDEWALK_WIDTH = 1.1

# Surface kinds of a ray hit.
SKY, TERRAIN, WALL, FLAT_ROOF, PITCHED_ROOF = 0, 1, 2, 3, 4
# Land-use kinds of a block.
TOWN, FIELD, MEADOW, FOREST = 0, 1, 2, 3

ProgressFn = Callable[[int, int, float], None]


# --------------------------------------------------------------------------------------
# procedural texture primitives


def _hash01(*ints: np.ndarray | int, salt: int = 0) -> np.ndarray:
    """A deterministic pseudo-random value in [0, 1) per integer tuple (64-bit mix hash)."""
    h: np.ndarray = np.asarray(np.uint64((0x9E3779B97F4A7C15 * (salt + 1)) & 0xFFFFFFFFFFFFFFFF))
    with np.errstate(over="ignore"):
        for k, v in enumerate(ints):
            a = np.asarray(v).astype(np.int64).astype(np.uint64)
            h = h ^ (a * np.uint64(0xBF58476D1CE4E5B9) + np.uint64(0x94D049BB133111EB) * np.uint64(k + 1))
            h = (h ^ (h >> np.uint64(31))) * np.uint64(0xD6E8FEB86659FD93)
            h = h ^ (h >> np.uint64(32))
    return (np.asarray(h) >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def _smooth(f: np.ndarray) -> np.ndarray:
    return f * f * (3.0 - 2.0 * f)


@dataclass
class _ValueNoise:
    """2-D value noise on a periodic 256² lattice of random values, smoothstep-interpolated."""

    table: np.ndarray  # [256, 256] float64 in [0, 1)

    def __call__(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        xf = np.floor(x)
        yf = np.floor(y)
        fx = _smooth(x - xf)
        fy = _smooth(y - yf)
        xi = xf.astype(np.int64) & 255
        yi = yf.astype(np.int64) & 255
        x1 = (xi + 1) & 255
        y1 = (yi + 1) & 255
        t = self.table
        a = t[yi, xi] + (t[yi, x1] - t[yi, xi]) * fx
        b = t[y1, xi] + (t[y1, x1] - t[y1, xi]) * fx
        return a + (b - a) * fy

    def fbm(self, x: np.ndarray, y: np.ndarray, octaves: int = 4, base: float = 1.0) -> np.ndarray:
        """Fractal sum of ``octaves`` octaves, frequency ×2 and amplitude ×½ each; in [0, 1)."""
        total = np.zeros(np.shape(x))
        amp, norm, freq = 1.0, 0.0, base
        for o in range(octaves):
            # rotate and offset each octave so lattice axes do not line up between octaves
            c, s = math.cos(0.7 * o + 0.3), math.sin(0.7 * o + 0.3)
            total += amp * self((c * x - s * y) * freq + 17.3 * o, (s * x + c * y) * freq + 5.1 * o)
            norm += amp
            amp *= 0.5
            freq *= 2.0
        return total / norm


# --------------------------------------------------------------------------------------
# the world


@dataclass
class Building:
    """A convex prism: footprint ``|lx| <= hx, |ly| <= hy`` in a frame yawed by ``yaw`` around
    ``center``, from ``z_base`` to walls of height ``z_top`` and, for a gable roof, a ridge along
    local x at ``z_top + ridge``."""

    center: np.ndarray  # [2]
    hx: float
    hy: float
    yaw: float
    z_ground: float
    z_base: float
    z_top: float
    ridge: float  # 0 for a flat roof
    wall_color: np.ndarray  # [3]
    roof_color: np.ndarray  # [3]
    planes_n: np.ndarray = field(init=False, repr=False)  # [P, 3] local outward normals
    planes_d: np.ndarray = field(init=False, repr=False)  # [P] : n · p <= d inside

    def __post_init__(self) -> None:
        n = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, -1]]
        d = [self.hx, self.hx, self.hy, self.hy, -self.z_base]
        if self.ridge > 0:
            k = self.ridge / self.hy
            for sign in (1.0, -1.0):
                nv = np.array([0.0, sign * k, 1.0])
                norm = float(np.linalg.norm(nv))
                n.append(list(nv / norm))
                d.append((self.z_top + self.ridge) / norm)
        else:
            n.append([0, 0, 1])
            d.append(self.z_top)
        self.planes_n = np.asarray(n, dtype=np.float64)
        self.planes_d = np.asarray(d, dtype=np.float64)

    @property
    def rotation(self) -> np.ndarray:
        """Local -> world rotation about z [3, 3]."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def vertices(self) -> np.ndarray:
        """World coordinates of the prism's vertices [V, 3] (for view culling)."""
        pts = []
        for sx in (-1, 1):
            for sy in (-1, 1):
                pts.append((sx * self.hx, sy * self.hy, self.z_base))
                pts.append((sx * self.hx, sy * self.hy, self.z_top))
            if self.ridge > 0:
                pts.append((sx * self.hx, 0.0, self.z_top + self.ridge))
        local = np.asarray(pts)
        return local @ self.rotation.T + np.array([self.center[0], self.center[1], 0.0])

    def to_local(self, p: np.ndarray) -> np.ndarray:
        """World points [..., 3] -> local frame [..., 3]."""
        q = p - np.array([self.center[0], self.center[1], 0.0])
        return q @ self.rotation  # row-vector form of Rᵀ q

    def intersect(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Entry distance ``t`` [R] (inf on a miss) and entry plane index [R] for rays ``o + t d``.

        Cyrus–Beck: the prism is ``∩ {n_k · p <= d_k}``; a ray enters at the largest ``t`` over
        planes it moves into and leaves at the smallest over planes it moves out of.
        """
        lo = self.to_local(o)  # [R, 3]
        ld = d @ self.rotation
        denom = ld @ self.planes_n.T  # [R, P]
        num = self.planes_d[None, :] - lo @ self.planes_n.T  # [R, P]
        with np.errstate(divide="ignore", invalid="ignore"):
            tk = num / denom
        entering = denom < 0
        exiting = denom > 0
        parallel_out = (denom == 0) & (num < 0)
        t_in_k = np.where(entering, tk, -np.inf)
        t_enter = t_in_k.max(axis=1)
        plane = t_in_k.argmax(axis=1)
        t_exit = np.where(exiting, tk, np.inf).min(axis=1)
        hit = (t_enter <= t_exit) & (t_enter > 1e-9) & ~parallel_out.any(axis=1)
        return np.where(hit, t_enter, np.inf), plane


@dataclass
class SyntheticWorld:
    """The procedural world of one seed; :meth:`trace` casts rays, :meth:`render` makes images."""

    seed: int
    extent: float
    noise: _ValueNoise = field(repr=False)
    hills: np.ndarray = field(repr=False)  # [K, 4]: cx, cy, sigma, amplitude
    swells: np.ndarray = field(repr=False)  # [J, 4]: kx, ky, phase, amplitude
    roads_x: np.ndarray = field(repr=False)  # sorted x of roads running along y
    roads_y: np.ndarray = field(repr=False)  # sorted y of roads running along x
    buildings: list[Building] = field(repr=False)
    grid: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)), repr=False)  # [G, G] heights
    grid_gx: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)), repr=False)  # [G, G] ∂h/∂x
    grid_gy: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)), repr=False)  # [G, G] ∂h/∂y
    grid_origin: float = 0.0
    grid_cell: float = 1.0
    slope_bound: float = 0.0
    h_min: float = 0.0
    h_max: float = 0.0

    # ---- construction

    @classmethod
    def generate(cls, seed: int = 0, extent: float = 50.0) -> SyntheticWorld:
        """The world for ``seed``; ``extent`` is the half-size of the square ground area."""
        if seed < 0:
            raise ValueError(f"synthetic scene: seed must be >= 0, got {seed}")
        if extent <= 0 or not math.isfinite(extent):
            raise ValueError(f"synthetic scene: extent must be a positive number, got {extent}")
        rng = np.random.default_rng([seed, 0x5EED])
        noise = _ValueNoise(rng.random((256, 256)))
        E = float(extent)
        n_hills = max(4, int(round(10 * (E / 50.0) ** 2)))
        hills = np.column_stack(
            [
                rng.uniform(-1.6 * E, 1.6 * E, n_hills),
                rng.uniform(-1.6 * E, 1.6 * E, n_hills),
                rng.uniform(0.25 * E, 0.5 * E, n_hills),
                rng.uniform(-2.0, 4.5, n_hills) * (E / 50.0) ** 0.5,
            ]
        )
        n_sw = 4
        ang = rng.uniform(0, math.pi, n_sw)
        wl = rng.uniform(0.6 * E, 1.5 * E, n_sw)
        swells = np.column_stack(
            [
                2 * math.pi / wl * np.cos(ang),
                2 * math.pi / wl * np.sin(ang),
                rng.uniform(0, 2 * math.pi, n_sw),
                rng.uniform(0.3, 0.8, n_sw) * (E / 50.0) ** 0.5,
            ]
        )

        def road_positions() -> np.ndarray:
            span = 4.0 * E + 200.0  # roads continue beyond the area (views near the edge see them)
            pos = [rng.uniform(-14.0, -8.0)]
            while pos[-1] < span:
                pos.append(pos[-1] + rng.uniform(20.0, 30.0))
            neg = [pos[0]]
            while neg[-1] > -span:
                neg.append(neg[-1] - rng.uniform(20.0, 30.0))
            return np.sort(np.array(neg[1:] + pos))

        roads_x = road_positions()
        roads_y = road_positions()
        world = cls(seed, E, noise, hills, swells, roads_x, roads_y, [])
        world._bound_terrain()
        world.buildings = world._place_buildings(rng)
        return world

    def _bound_terrain(self) -> None:
        """Sample the smooth height function on the terrain grid; bound its range and slope.

        The terrain surface *is* the bilinear interpolation of this grid (cell ~1 unit,
        within ~4e-3 of the smooth function); shading uses the smooth function's gradient.
        Beyond the grid (far outside any view) the border heights continue.
        """
        span = 2.0 * self.extent + 150.0
        n = int(min(2048, math.ceil(2 * span / 1.0))) + 1
        g = np.linspace(-span, span, n)
        X, Y = np.meshgrid(g, g)
        self.grid = self.smooth_height(X, Y)  # [iy, ix]
        self.grid_gx, self.grid_gy = self.smooth_gradient(X, Y)
        self.grid_origin = -span
        self.grid_cell = float(g[1] - g[0])
        # the bilinear patch's gradient is bounded by its steepest cell edges
        sx = np.abs(np.diff(self.grid, axis=1)).max() / self.grid_cell
        sy = np.abs(np.diff(self.grid, axis=0)).max() / self.grid_cell
        self.slope_bound = float(math.hypot(sx, sy))
        self.h_min = float(self.grid.min()) - 0.05
        self.h_max = float(self.grid.max()) + 0.05

    def _place_buildings(self, rng: np.random.Generator) -> list[Building]:
        E = self.extent
        palette_walls = np.array(
            [
                [0.85, 0.80, 0.70],
                [0.78, 0.45, 0.35],
                [0.70, 0.70, 0.72],
                [0.92, 0.90, 0.85],
                [0.60, 0.65, 0.75],
                [0.80, 0.70, 0.50],
                [0.55, 0.50, 0.45],
            ]
        )
        palette_flat = np.array(
            [[0.45, 0.45, 0.47], [0.35, 0.33, 0.30], [0.55, 0.52, 0.48], [0.30, 0.32, 0.36]]
        )
        palette_gable = np.array(
            [[0.62, 0.25, 0.18], [0.40, 0.40, 0.45], [0.50, 0.32, 0.22], [0.70, 0.40, 0.25]]
        )
        out: list[Building] = []
        xs, ys = self.roads_x, self.roads_y
        margin = ROAD_HALF_WIDTH + SIDEWALK_WIDTH + 0.8
        for i in range(len(xs) - 1):
            for j in range(len(ys) - 1):
                x0, x1 = xs[i] + margin, xs[i + 1] - margin
                y0, y1 = ys[j] + margin, ys[j + 1] - margin
                if x1 <= -E or x0 >= E or y1 <= -E or y0 >= E:
                    continue
                x0, x1 = max(x0, -E + 1.0), min(x1, E - 1.0)
                y0, y1 = max(y0, -E + 1.0), min(y1, E - 1.0)
                if x1 - x0 < 6.0 or y1 - y0 < 6.0:
                    continue
                if self._block_kind(np.array(i + 1), np.array(j + 1)).item() != TOWN:
                    continue
                # split the block into a grid of lots about 8-11 units wide, with jittered cuts
                nlx = max(1, int(round((x1 - x0) / rng.uniform(8.0, 11.0))))
                nly = max(1, int(round((y1 - y0) / rng.uniform(8.0, 11.0))))

                def cuts(n: int) -> np.ndarray:
                    inner = (np.arange(1, n) + rng.uniform(-0.2, 0.2, n - 1)) / n
                    return np.concatenate([[0.0], inner, [1.0]])

                ex, ey = cuts(nlx), cuts(nly)
                dist_c = math.hypot((x0 + x1) / 2, (y0 + y1) / 2) / E
                lots = [
                    (
                        x0 + ex[a] * (x1 - x0),
                        x0 + ex[a + 1] * (x1 - x0),
                        y0 + ey[c] * (y1 - y0),
                        y0 + ey[c + 1] * (y1 - y0),
                    )
                    for a in range(nlx)
                    for c in range(nly)
                ]
                for lx0, lx1, ly0, ly1 in lots:
                    w, h = lx1 - lx0, ly1 - ly0
                    if w < 4.0 or h < 4.0 or rng.random() < 0.12:
                        continue
                    fx, fy = rng.uniform(0.55, 0.85, 2)
                    hx, hy = fx * w / 2 - 0.4, fy * h / 2 - 0.4
                    yaw = 0.0
                    if rng.random() < 0.3:  # a few rotated buildings, shrunk to stay in the lot
                        yaw = float(rng.uniform(-0.35, 0.35))
                        c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
                        scale = min((w / 2 - 0.4) / (hx * c + hy * s), (h / 2 - 0.4) / (hx * s + hy * c), 1.0)
                        hx, hy = hx * scale, hy * scale
                    if hx < 1.5 or hy < 1.5:
                        continue
                    cx = (lx0 + lx1) / 2 + rng.uniform(-0.1, 0.1) * (w / 2 - hx)
                    cy = (ly0 + ly1) / 2 + rng.uniform(-0.1, 0.1) * (h / 2 - hy)
                    gable = rng.random() < 0.4 and min(hx, hy) < 5.0
                    tall = max(0.0, 1.0 - dist_c)
                    height = float(rng.uniform(4.0, 7.0) if gable else rng.uniform(4.0, 6.0 + 10.0 * tall))
                    if gable and hy > hx:  # ridge along the longer local axis
                        hx, hy, yaw = hy, hx, yaw + math.pi / 2
                    r = max(hx, hy) * 1.5  # sample the terrain around the footprint
                    around = self.smooth_height(
                        np.array([cx - r, cx + r, cx, cx, cx]), np.array([cy, cy, cy - r, cy + r, cy])
                    )
                    z_ground = float(self.smooth_height(np.array([cx]), np.array([cy]))[0])
                    z_base = float(around.min()) - 1.0
                    z_top = float(around.max()) + height
                    ridge = float(rng.uniform(0.5, 0.9) * hy) if gable else 0.0
                    wall = palette_walls[rng.integers(len(palette_walls))] * rng.uniform(0.9, 1.05)
                    roof_pal = palette_gable if gable else palette_flat
                    roof = roof_pal[rng.integers(len(roof_pal))] * rng.uniform(0.9, 1.1)
                    out.append(
                        Building(
                            np.array([cx, cy]),
                            float(hx),
                            float(hy),
                            float(yaw),
                            z_ground,
                            z_base,
                            z_top,
                            ridge,
                            np.clip(wall, 0, 1),
                            np.clip(roof, 0, 1),
                        )
                    )
        return out

    # ---- terrain

    def smooth_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The smooth height function (hills + swells) the terrain grid samples."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        h = np.zeros(np.broadcast(x, y).shape)
        for cx, cy, s, a in self.hills:
            h += a * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s * s))
        for kx, ky, ph, a in self.swells:
            h += a * np.sin(kx * x + ky * y + ph)
        return h

    def smooth_gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(∂h/∂x, ∂h/∂y) of :meth:`smooth_height` (the shading normal of the terrain)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        gx = np.zeros(np.broadcast(x, y).shape)
        gy = np.zeros_like(gx)
        for cx, cy, s, a in self.hills:
            e = a * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s * s)) / (s * s)
            gx -= e * (x - cx)
            gy -= e * (y - cy)
        for kx, ky, ph, a in self.swells:
            c = a * np.cos(kx * x + ky * y + ph)
            gx += c * kx
            gy += c * ky
        return gx, gy

    def _bilinear(self, grids: tuple[np.ndarray, ...], x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
        G = self.grid.shape[0]
        u = np.clip((x - self.grid_origin) / self.grid_cell, 0.0, G - 1.000001)
        v = np.clip((y - self.grid_origin) / self.grid_cell, 0.0, G - 1.000001)
        iu = u.astype(np.int64)
        iv = v.astype(np.int64)
        fu = u - iu
        fv = v - iv
        k = iv * G + iu
        out = []
        for grid in grids:
            flat = grid.ravel()
            h00, h01 = flat[k], flat[k + 1]
            h10, h11 = flat[k + G], flat[k + G + 1]
            a = h00 + (h01 - h00) * fu
            out.append(a + (h10 + (h11 - h10) * fu - a) * fv)
        return out

    def terrain_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Terrain surface height: bilinear interpolation of the height grid."""
        return self._bilinear((self.grid,), np.asarray(x, np.float64), np.asarray(y, np.float64))[0]

    def terrain_normal(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Shading normal [..., 3]: from the smooth function's gradient, bilinearly interpolated."""
        gx, gy = self._bilinear(
            (self.grid_gx, self.grid_gy), np.asarray(x, np.float64), np.asarray(y, np.float64)
        )
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def intersect_terrain(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Distance to the terrain hit [R] for rays ``o + t d`` (inf for rays not going down).

        Along a ray, f(t) = z(t) - h(xy(t)) has f' <= d_z + L |d_xy| with L the slope bound;
        for the survey's rays (steeper than any terrain slope) f' < 0, so f has exactly one
        root between the planes z = h_max and z = h_min, found by the Illinois variant of
        regula falsi. Rays too shallow for that guarantee are bisected instead (first root not
        guaranteed, but none occur in the generated surveys).
        """
        R = len(o)
        t_out = np.full(R, np.inf)
        down = d[:, 2] < -1e-6
        if not down.any():
            return t_out
        oo, dd = o[down], d[down]
        dz = -dd[:, 2]
        ta = np.maximum((oo[:, 2] - self.h_max) / dz, 0.0)
        tb = np.maximum((oo[:, 2] - self.h_min) / dz, 0.0)

        ox, oy, oz = oo[:, 0], oo[:, 1], oo[:, 2]
        dx, dy, dzs = dd[:, 0], dd[:, 1], dd[:, 2]

        def f(t: np.ndarray, i: np.ndarray | slice) -> np.ndarray:
            return oz[i] + t * dzs[i] - self.terrain_height(ox[i] + t * dx[i], oy[i] + t * dy[i])

        every = slice(None)
        fa, fb = f(ta, every), f(tb, every)
        monotone = dz > self.slope_bound * np.hypot(dx, dy)
        side = np.zeros(len(oo), dtype=np.int8)
        tc = 0.5 * (ta + tb)
        act = np.arange(len(oo))
        for _ in range(60):
            # only unconverged rays iterate; a ray is frozen once its own bracket or residual
            # is tiny, so its result does not depend on which other rays share the batch
            a_, b_, fa_, fb_ = ta[act], tb[act], fa[act], fb[act]
            denom = fa_ - fb_
            falsi = a_ + fa_ * (b_ - a_) / np.where(denom > 0, denom, 1.0)
            t_new = np.where(monotone[act] & (denom > 0), falsi, 0.5 * (a_ + b_))
            fc = f(t_new, act)
            tc[act] = t_new
            above = fc > 0
            sd = side[act]
            # Illinois: halve the stale end's value when the same end moves twice in a row
            fb_ = np.where(above & (sd == 1), 0.5 * fb_, fb_)
            fa_ = np.where(~above & (sd == -1), 0.5 * fa_, fa_)
            ta[act] = np.where(above, t_new, a_)
            fa[act] = np.where(above, fc, fa_)
            tb[act] = np.where(above, b_, t_new)
            fb[act] = np.where(above, fb_, fc)
            side[act] = np.where(above, 1, -1)
            done = (np.abs(fc) < 1e-9) | (tb[act] - ta[act] < 1e-9)
            act = act[~done]
            if len(act) == 0:
                break
        t_out[down] = tc
        return t_out

    # ---- land use

    def _block_kind(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Land-use kind of block (i, j) (indices into the road arrays, block i between roads i-1, i)."""
        xs, ys = self.roads_x, self.roads_y
        ic = np.clip(i, 1, len(xs) - 1)
        jc = np.clip(j, 1, len(ys) - 1)
        cx = (xs[ic - 1] + xs[ic]) / 2
        cy = (ys[jc - 1] + ys[jc]) / 2
        r = np.hypot(cx, cy) / self.extent
        u = _hash01(i, j, salt=self.seed * 7 + 1)
        town = (r < 0.9) & (u < 1.0 - 0.6 * r) & (np.abs(cx) < self.extent) & (np.abs(cy) < self.extent)
        v = _hash01(i, j, salt=self.seed * 7 + 2)
        kind = np.where(v < 0.5, FIELD, np.where(v < 0.8, MEADOW, FOREST))
        return np.where(town, TOWN, kind)

    # ---- ray casting

    def trace(self, o: np.ndarray, d: np.ndarray) -> dict[str, np.ndarray]:
        """First hits of rays ``o + t d`` (o, d: [R, 3], d unit): keys ``t`` [R], ``kind`` [R]
        (SKY/TERRAIN/WALL/FLAT_ROOF/PITCHED_ROOF), ``building`` [R] (-1 for none), ``plane`` [R],
        ``point`` [R, 3], ``rgb`` [R, 3] (shaded colour in [0, 1])."""
        o = np.asarray(o, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(d, dtype=np.float64).reshape(-1, 3)
        R = len(o)
        t_b = np.full(R, np.inf)
        b_id = np.full(R, -1, dtype=np.int64)
        plane = np.zeros(R, dtype=np.int64)
        for k, b in enumerate(self.buildings):
            tk, pk = b.intersect(o, d)
            closer = tk < t_b
            t_b = np.where(closer, tk, t_b)
            b_id = np.where(closer, k, b_id)
            plane = np.where(closer, pk, plane)
        return self._finish(o, d, t_b, b_id, plane)

    def _finish(
        self, o: np.ndarray, d: np.ndarray, t_b: np.ndarray, b_id: np.ndarray, plane: np.ndarray
    ) -> dict[str, np.ndarray]:
        R = len(o)
        t = t_b.copy()
        need = ~np.isfinite(t_b)
        if need.any():
            t_t = self.intersect_terrain(o[need], d[need])
            t[need] = t_t
        kind = np.full(R, SKY, dtype=np.int64)
        kind[need & np.isfinite(t)] = TERRAIN
        hitb = b_id >= 0
        n_planes = np.array([len(b.planes_d) for b in self.buildings] or [0])
        is_roof = np.zeros(R, dtype=bool)
        if hitb.any():
            is_roof[hitb] = plane[hitb] >= 5
            gable = np.array([b.ridge > 0 for b in self.buildings])
            kind[hitb] = np.where(is_roof[hitb], np.where(gable[b_id[hitb]], PITCHED_ROOF, FLAT_ROOF), WALL)
            assert np.all(plane[hitb] < n_planes[b_id[hitb]])
        point = o + np.where(np.isfinite(t), t, 0.0)[:, None] * d
        rgb = self._shade(point, d, kind, b_id, plane)
        return {"t": t, "kind": kind, "building": b_id, "plane": plane, "point": point, "rgb": rgb}

    def render(
        self, camera: Camera, *, supersample: int = 2, max_rays: int = 1 << 18
    ) -> tuple[np.ndarray, np.ndarray]:
        """Image [H, W, 3] float in [0, 1] (supersample² rays per pixel, averaged) and depth
        [H, W] (camera-z of the hits, averaged the same way). Rays go in row bands of at most
        ``max_rays`` so memory stays bounded at any image size."""
        s = int(supersample)
        W, H = camera.width, camera.height
        Ws, Hs = W * s, H * s
        K = camera.K
        Rwc = camera.R.T  # camera -> world
        C = camera.center
        band = max(s, (max_rays // Ws) // s * s)
        rects = self._building_rects(camera, s)
        img = np.zeros((H, W, 3))
        depth = np.zeros((H, W))
        us = (np.arange(Ws) + 0.5) / s  # pixel-space x of sub-ray centres
        for r0 in range(0, Hs, band):
            r1 = min(Hs, r0 + band)
            vs = (np.arange(r0, r1) + 0.5) / s
            uu, vv = np.meshgrid(us, vs)
            dc = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], axis=-1)
            dw = dc @ Rwc.T
            dw /= np.linalg.norm(dw, axis=-1, keepdims=True)
            nb = r1 - r0
            t_b = np.full((nb, Ws), np.inf)
            b_id = np.full((nb, Ws), -1, dtype=np.int64)
            plane = np.zeros((nb, Ws), dtype=np.int64)
            for k, (a0, a1, c0, c1) in rects:
                a0c, a1c = max(a0, r0), min(a1, r1)
                if a0c >= a1c:
                    continue
                sub = dw[a0c - r0 : a1c - r0, c0:c1].reshape(-1, 3)
                tk, pk = self.buildings[k].intersect(np.broadcast_to(C, sub.shape), sub)
                tk = tk.reshape(a1c - a0c, c1 - c0)
                pk = pk.reshape(a1c - a0c, c1 - c0)
                win = (slice(a0c - r0, a1c - r0), slice(c0, c1))
                closer = tk < t_b[win]
                t_b[win] = np.where(closer, tk, t_b[win])
                b_id[win] = np.where(closer, k, b_id[win])
                plane[win] = np.where(closer, pk, plane[win])
            flat_d = dw.reshape(-1, 3)
            hits = self._finish(
                np.broadcast_to(C, flat_d.shape), flat_d, t_b.ravel(), b_id.ravel(), plane.ravel()
            )
            rgb = hits["rgb"].reshape(nb // s, s, W, s, 3).mean(axis=(1, 3))
            zc = (hits["point"] - C) @ camera.R[2]
            img[r0 // s : r1 // s] = rgb
            depth[r0 // s : r1 // s] = zc.reshape(nb // s, s, W, s).mean(axis=(1, 3))
        return img, depth

    def _building_rects(self, camera: Camera, s: int) -> list[tuple[int, tuple[int, int, int, int]]]:
        """Per building in view: (index, (row0, row1, col0, col1)) of the supersampled ray grid
        its projection can cover (whole image when it reaches behind the camera)."""
        Hs, Ws = camera.height * s, camera.width * s
        out: list[tuple[int, tuple[int, int, int, int]]] = []
        for k, b in enumerate(self.buildings):
            v = b.vertices()
            pc = v @ camera.R.T + camera.t
            if np.any(pc[:, 2] <= 1e-3):
                out.append((k, (0, Hs, 0, Ws)))
                continue
            uv = pc[:, :2] / pc[:, 2:3] * np.array([camera.K[0, 0], camera.K[1, 1]]) + camera.K[:2, 2]
            c0 = int(math.floor(uv[:, 0].min() * s)) - 1
            c1 = int(math.ceil(uv[:, 0].max() * s)) + 1
            a0 = int(math.floor(uv[:, 1].min() * s)) - 1
            a1 = int(math.ceil(uv[:, 1].max() * s)) + 1
            c0, c1, a0, a1 = max(c0, 0), min(c1, Ws), max(a0, 0), min(a1, Hs)
            if c0 < c1 and a0 < a1:
                out.append((k, (a0, a1, c0, c1)))
        return out

    # ---- materials and shading

    def _shade(
        self, p: np.ndarray, d: np.ndarray, kind: np.ndarray, b_id: np.ndarray, plane: np.ndarray
    ) -> np.ndarray:
        R = len(p)
        albedo = np.zeros((R, 3))
        normal = np.zeros((R, 3))
        normal[:, 2] = 1.0
        m = kind == TERRAIN
        if m.any():
            albedo[m] = self._terrain_albedo(p[m])
            normal[m] = self.terrain_normal(p[m, 0], p[m, 1])
        for k in np.unique(b_id[b_id >= 0]):
            b = self.buildings[int(k)]
            mk = b_id == k
            lp = b.to_local(p[mk])
            pl = plane[mk]
            normal[mk] = b.planes_n[pl] @ b.rotation.T
            albedo[mk] = self._building_albedo(b, int(k), lp, pl)
        lam = np.clip(normal @ SUN_DIRECTION, 0.0, 1.0)
        rgb = albedo * (AMBIENT + (1.0 - AMBIENT) * lam)[:, None]
        sky = kind == SKY
        if sky.any():
            # deterministic gradient by elevation of the ray direction
            e = np.clip(d[sky, 2], 0.0, 1.0)[:, None]
            rgb[sky] = SKY_HORIZON * (1 - e) + SKY_ZENITH * e
        return np.clip(rgb, 0.0, 1.0)

    def _terrain_albedo(self, p: np.ndarray) -> np.ndarray:
        x, y = p[:, 0], p[:, 1]
        nz = self.noise
        xs, ys = self.roads_x, self.roads_y
        ix = np.searchsorted(xs, x)
        iy = np.searchsorted(ys, y)
        dx = np.minimum(
            np.abs(x - xs[np.clip(ix - 1, 0, len(xs) - 1)]), np.abs(x - xs[np.clip(ix, 0, len(xs) - 1)])
        )
        dy = np.minimum(
            np.abs(y - ys[np.clip(iy - 1, 0, len(ys) - 1)]), np.abs(y - ys[np.clip(iy, 0, len(ys) - 1)])
        )
        kind = self._block_kind(ix, iy)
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
            ang = _hash01(bi, bj, salt=11) * math.pi
            period = 1.6 + 2.2 * _hash01(bi, bj, salt=12)
            crop_a = np.stack(
                [
                    0.35 + 0.4 * _hash01(bi, bj, salt=13),
                    0.45 + 0.25 * _hash01(bi, bj, salt=14),
                    0.12 + 0.12 * _hash01(bi, bj, salt=15),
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
            slab = 0.85 + 0.25 * _hash01(np.floor(xm / 2.0), np.floor(ym / 2.0), salt=21)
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

    def _building_albedo(self, b: Building, k: int, lp: np.ndarray, plane: np.ndarray) -> np.ndarray:
        nz = self.noise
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
            glass = np.array([0.16, 0.20, 0.27]) + 0.25 * _hash01(cu, row, plane[wall], salt=100 + k)[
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
                tile = 0.8 + 0.2 * _hash01(np.floor(lx[roof] / 0.9 + shift), rows, salt=200 + k)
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
                hsh = _hash01(cx, cy, salt=300 + k)
                inside = (fx > 0.2) & (fx < 0.75) & (fy > 0.25) & (fy < 0.7) & ~rim
                vent = inside & (hsh < 0.18)
                panel = inside & (hsh > 0.85)
                col = np.where(vent[:, None], np.array([0.78, 0.78, 0.76]) * (0.85 + 0.3 * n)[:, None], col)
                stripes = (np.floor(yr / 1.0) % 2)[:, None]
                col = np.where(panel[:, None], np.array([0.10, 0.16, 0.32]) * (1.0 + 0.6 * stripes), col)
                out[roof] = col
        return np.clip(out, 0.0, 1.0)


# --------------------------------------------------------------------------------------
# survey


@dataclass(frozen=True)
class Survey:
    """A lawn-mower flight: camera poses and how they were laid out."""

    cameras: list[Camera]
    strips: int
    per_strip: list[int]
    altitude: float
    tilt_deg: float
    hfov_deg: float


def _footprint_factors(tilt: float, hfov: float, aspect: float) -> tuple[float, float]:
    """Ground footprint across/along track per unit altitude for a camera tilted ``tilt`` forward."""
    half_h = math.atan(math.tan(hfov / 2) / aspect)  # half vertical fov
    across = 2 * math.tan(hfov / 2) / math.cos(tilt)  # at the optical axis
    along = math.tan(tilt + half_h) - math.tan(tilt - half_h)
    return across, along


def plan_survey(
    n_cameras: int,
    width: int,
    height: int,
    *,
    extent: float = 50.0,
    ground_z: float = 0.0,
    tilt_deg: float = 30.0,
    hfov_deg: float = 60.0,
    min_altitude: float = 40.0,
    min_overlap: float = 0.6,
    seed: int = 0,
) -> Survey:
    """A lawn-mower grid of ``n_cameras`` oblique views over ``[-extent, extent]²``.

    Strips run along x at evenly spaced y, flown alternately towards +x and -x; each camera
    looks forward (along its heading) ``tilt_deg`` off nadir. The strip count is picked so
    along-track spacing is about half the across-track spacing (as in real surveys), and the
    altitude above ``ground_z`` is the larger of ``min_altitude`` and the one at which both
    the along-track and across-track neighbour overlap reach ``min_overlap``.
    """
    if n_cameras < 1:
        raise ValueError(f"synthetic scene: need at least 1 camera, got {n_cameras}")
    if width < 16 or height < 16:
        raise ValueError(f"synthetic scene: image size must be at least 16x16, got {width}x{height}")
    if not 0.0 <= tilt_deg < 60.0:
        raise ValueError(f"synthetic scene: tilt must be in [0, 60) degrees, got {tilt_deg}")
    tilt = math.radians(tilt_deg)
    hfov = math.radians(hfov_deg)
    k_across, k_along = _footprint_factors(tilt, hfov, width / height)
    L = 2.0 * extent * 0.9  # camera target span (views near the border still look inside)
    keep = 1.0 - min_overlap

    def strip_counts(S: int) -> list[int]:
        return [n_cameras // S + (1 if i < n_cameras % S else 0) for i in range(S)]

    def needed_altitude(S: int) -> float:
        m = n_cameras // S  # the shortest strip
        # one strip (or one camera per strip) must still see the whole width of the area
        a_across = L / k_across if S == 1 else (L / (S - 1)) / (k_across * keep)
        a_along = L / k_along if m <= 1 else (L / (m - 1)) / (k_along * keep)
        return max(a_across, a_along)

    best: tuple[tuple[float, float], int] | None = None
    for S in range(1, n_cameras + 1):
        ratio = abs(math.log(max(n_cameras // S, 1) / (2.0 * S)))
        key = (max(needed_altitude(S), min_altitude), ratio)
        if best is None or key < best[0]:
            best = (key, S)
    assert best is not None
    S = best[1]
    per = strip_counts(S)
    altitude = max(needed_altitude(S), min_altitude)
    rng = np.random.default_rng([seed, 0xC0FFEE])
    fx = (width / 2) / math.tan(hfov / 2)
    K = np.array([[fx, 0.0, width / 2], [0.0, fx, height / 2], [0.0, 0.0, 1.0]])
    offset = altitude * math.tan(tilt)  # camera sits this far behind the point it looks at
    cams: list[Camera] = []
    idx = 0
    for si in range(S):
        y = 0.0 if S == 1 else -L / 2 + L * si / (S - 1)
        heading = 0.0 if si % 2 == 0 else math.pi
        m = per[si]
        xs = [0.0] if m == 1 else [-L / 2 + L * j / (m - 1) for j in range(m)]
        if heading != 0.0:
            xs = xs[::-1]
        for x_look in xs:
            psi = heading + rng.uniform(-0.04, 0.04)
            jitter = rng.uniform(-0.02, 0.02, 3) * np.array([L / max(m, 2), L / max(S, 2), altitude])
            C = (
                np.array([x_look - offset * math.cos(psi), y - offset * math.sin(psi), ground_z + altitude])
                + jitter
            )
            th = tilt + rng.uniform(-0.03, 0.03)
            fwd = np.array([math.sin(th) * math.cos(psi), math.sin(th) * math.sin(psi), -math.cos(th)])
            right = np.array([math.sin(psi), -math.cos(psi), 0.0])
            down = np.cross(fwd, right)
            Rm = np.stack([right, down, fwd])
            V = np.eye(4)
            V[:3, :3] = Rm
            V[:3, 3] = -Rm @ C
            cams.append(Camera(f"img_{idx:05d}.png", K.copy(), V, width, height))
            idx += 1
    return Survey(cams, S, per, float(altitude), float(tilt_deg), float(hfov_deg))


TEST_EVERY = 8


def held_out_views(survey: Survey, every: int = TEST_EVERY) -> list[str]:
    """Test view names: every ``every``-th camera in capture order (3DGS's rule), except that the
    first camera of a flight line is replaced by the line's second.

    A line's first camera looks forward over ground behind the line's start, outside the surveyed
    square, that every other camera sees only at the far edge of the opposite lines' images (over
    55 m away at grazing angles with the default survey). Held out, such a view measures
    extrapolation, not reconstruction: measured on the default scene (7,000 steps), the bottom
    sixth of those views scored 17-19 dB against 26-34 dB for the rest of the image. With 20
    cameras per line and ``every = 8`` the plain rule held out all five eastbound line starts.
    """
    if every < 1:
        raise ValueError(f"synthetic scene: every must be >= 1, got {every}")
    starts = {int(i) for i in np.cumsum([0, *survey.per_strip[:-1]])}
    n = len(survey.cameras)
    names = []
    for i in range(0, n, every):
        if i in starts and i + 1 < n and i + 1 not in starts:
            i += 1
        names.append(survey.cameras[i].name)
    return names


# --------------------------------------------------------------------------------------
# writing


def _write_png_atomic(path: Path, img_u8: np.ndarray) -> None:
    from PIL import Image

    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    Image.fromarray(img_u8).save(tmp, format="PNG")
    os.replace(tmp, path)


def _write_model(
    model_dir: Path,
    cameras: list[Camera],
    points: np.ndarray,  # [P, 3]
    colors: np.ndarray,  # [P, 3] u8
    observations: list[
        tuple[int, np.ndarray, np.ndarray]
    ],  # per image: (image index, xy [k,2], point ids [k])
    *,
    binary: bool,
) -> None:
    """A COLMAP model with one shared PINHOLE camera per distinct intrinsics, the images'
    2-D observations and each point's track, written into a temp folder then moved in place."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    cam_ids: dict[tuple[float, ...], int] = {}
    img_cam: list[int] = []
    for cam in cameras:
        key = (cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2], float(cam.width), float(cam.height))
        if key not in cam_ids:
            cam_ids[key] = len(cam_ids) + 1
            rec.add_camera_with_trivial_rig(
                pycolmap.Camera(
                    model="PINHOLE",
                    width=cam.width,
                    height=cam.height,
                    params=list(key[:4]),
                    camera_id=cam_ids[key],
                )
            )
        img_cam.append(cam_ids[key])
    obs_by_image = {i: (xy, ids) for i, xy, ids in observations}
    for i, cam in enumerate(cameras):
        xy, _ = obs_by_image.get(i, (np.zeros((0, 2)), np.zeros(0, np.int64)))
        image = pycolmap.Image(
            name=cam.name,
            keypoints=np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2),
            camera_id=img_cam[i],
            image_id=i + 1,
        )
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(cam.viewmat[:3, :4]))
    tracks: dict[int, list[tuple[int, int]]] = {}
    for i, _, ids in observations:
        for j, pid in enumerate(ids):
            tracks.setdefault(int(pid), []).append((i + 1, j))
    for pid in range(len(points)):
        track = pycolmap.Track()
        for image_id, p2d in tracks.get(pid, []):
            track.add_element(image_id, p2d)
        rec.add_point3D(np.asarray(points[pid], np.float64), track, np.asarray(colors[pid], np.uint8))
    model_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{model_dir.name}.", dir=model_dir.parent))
    try:
        (rec.write_binary if binary else rec.write_text)(str(tmp))
        if model_dir.exists():
            shutil.rmtree(model_dir)
        os.replace(tmp, model_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _print_progress(done: int, total: int, elapsed: float) -> None:
    step = max(1, total // 20)
    if done == total or done % step == 0:
        print(f"synth: rendered {done}/{total} images ({elapsed:.1f} s)", file=sys.stderr, flush=True)


def pixel_rays(camera: Camera, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World ray origins and unit directions [k, 3] through pixel positions ``uv`` [k, 2]
    (pixel (i, j) has its centre at (j + 0.5, i + 0.5))."""
    K = camera.K
    dc = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))], axis=-1)
    dw = dc @ camera.R  # row form of Rᵀ d
    dw /= np.linalg.norm(dw, axis=-1, keepdims=True)
    return np.broadcast_to(camera.center, dw.shape).copy(), dw


def covisible_observations(
    world: SyntheticWorld,
    cameras: list[Camera],
    points: np.ndarray,  # [P, 3]
    source: np.ndarray,  # [P] id of the view each point was sampled from
    camera_ids: list[int] | None = None,  # ids of ``cameras`` as ``source`` names them (default 0..)
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per camera, where the points it sees (other than its own samples) project: (uv [k, 2],
    point indices [k]). A point is seen when it projects inside the image and the ray
    caster's first hit along the ray towards it is the point itself (not occluded)."""
    out: list[tuple[np.ndarray, np.ndarray]] = []
    for ci, cam in enumerate(cameras):
        pc = points @ cam.R.T + cam.t
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = pc[:, :2] / pc[:, 2:3] * np.array([cam.K[0, 0], cam.K[1, 1]]) + cam.K[:2, 2]
        cand = (pc[:, 2] > 1e-6) & (source != (ci if camera_ids is None else camera_ids[ci]))
        cand &= (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        idx = np.nonzero(cand)[0]
        if len(idx) == 0:
            out.append((np.zeros((0, 2)), np.zeros(0, np.int64)))
            continue
        o, d = pixel_rays(cam, uv[idx])
        hits = world.trace(o, d)
        dist = np.linalg.norm(points[idx] - cam.center, axis=1)
        seen = (hits["kind"] != SKY) & (np.abs(hits["t"] - dist) < 1e-4 * dist + 1e-4)
        out.append((uv[idx[seen]], idx[seen].astype(np.int64)))
    return out


_WORKER_STATE: list[tuple[SyntheticWorld, Path, int, int]] = []  # per process: world, image dir, ss, seed


def _worker_init(world: SyntheticWorld, image_dir: Path, supersample: int, seed: int) -> None:
    _WORKER_STATE[:] = [(world, image_dir, supersample, seed)]


def _render_job(job: tuple[int, Camera, int]) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """Render and write image ``i``; sample its points: (i, uv [k, 2], points [k, 3], colours [k, 3] u8)."""
    i, cam, k = job
    world, image_dir, supersample, seed = _WORKER_STATE[0]
    img, _ = world.render(cam, supersample=supersample)
    _write_png_atomic(image_dir / cam.name, np.round(img * 255.0).astype(np.uint8))
    if k == 0:
        return i, np.zeros((0, 2)), np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    rng = np.random.default_rng([seed, 0x9017, i])
    pix = rng.choice(cam.width * cam.height, size=min(k, cam.width * cam.height), replace=False)
    uv = np.stack([pix % cam.width + 0.5, pix // cam.width + 0.5], axis=-1).astype(np.float64)
    o, d = pixel_rays(cam, uv)
    hits = world.trace(o, d)
    ok = hits["kind"] != SKY
    return i, uv[ok], hits["point"][ok], np.round(hits["rgb"][ok] * 255.0).astype(np.uint8)


def _covis_job(
    job: tuple[list[tuple[int, Camera]], np.ndarray, np.ndarray],
) -> list[tuple[np.ndarray, np.ndarray]]:
    cams, pts, source = job
    world = _WORKER_STATE[0][0]
    return covisible_observations(world, [c for _, c in cams], pts, source, [i for i, _ in cams])


def make_synthetic_scene(
    out_dir: str | Path,
    *,
    seed: int = 0,
    cameras: int = 200,
    width: int = 160,
    height: int = 120,
    binary: bool = False,
    extent: float = 50.0,
    points: int = 10000,
    tilt_deg: float = 30.0,
    hfov_deg: float = 60.0,
    min_altitude: float = 40.0,
    supersample: int = 2,
    workers: int = 1,
    progress: bool | ProgressFn = False,
) -> Path:
    """Generate the synthetic aerial scene into ``out_dir`` (created) and return it.

    Writes ``images/img_NNNNN.png``, ``sparse/0/{cameras,images,points3D}.txt`` (``.bin``
    with ``binary=True``), ``split.json`` (the test views, :func:`held_out_views`) and
    ``scene.json``. Deterministic for a given set of arguments.
    ``points`` sparse points are split evenly over the images. ``workers`` > 1 renders in
    that many processes (same output). ``progress``: True prints to stderr, or a callable
    ``(done, total, seconds)``.
    """
    if points < 0:
        raise ValueError(f"synthetic scene: points must be >= 0, got {points}")
    if supersample < 1:
        raise ValueError(f"synthetic scene: supersample must be >= 1, got {supersample}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: output path exists and is not a folder")
    report: ProgressFn | None = _print_progress if progress is True else (progress or None)
    t0 = time.perf_counter()
    world = SyntheticWorld.generate(seed, extent)
    survey = plan_survey(
        cameras,
        width,
        height,
        extent=extent,
        ground_z=world.h_max,
        tilt_deg=tilt_deg,
        hfov_deg=hfov_deg,
        min_altitude=min_altitude,
        seed=seed,
    )
    image_dir = out / "images"
    image_dir.mkdir(parents=True, exist_ok=True)
    per_image = [points // cameras + (1 if i < points % cameras else 0) for i in range(cameras)]
    jobs = [(i, cam, per_image[i]) for i, cam in enumerate(survey.cameras)]
    results: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
    n_workers = max(1, min(int(workers), cameras))
    pool = None
    if n_workers == 1:
        _worker_init(world, image_dir, supersample, seed)
    else:
        import multiprocessing as mp

        # spawn, not fork: the parent may hold OpenMP/torch threads that a fork would break
        pool = mp.get_context("spawn").Pool(
            n_workers, initializer=_worker_init, initargs=(world, image_dir, supersample, seed)
        )
    try:
        rendered = (
            map(_render_job, jobs) if pool is None else pool.imap_unordered(_render_job, jobs, chunksize=4)
        )
        for k, res in enumerate(rendered):
            results.append(res)
            if report is not None:
                report(k + 1, cameras, time.perf_counter() - t0)
        results.sort(key=lambda r: r[0])
        names = {c.name for c in survey.cameras}
        for stale in image_dir.glob("img_*.png"):  # left over from an earlier, larger run
            if stale.name not in names:
                stale.unlink()
        all_pts: list[np.ndarray] = []
        all_cols: list[np.ndarray] = []
        observations: list[tuple[int, np.ndarray, np.ndarray]] = []
        next_id = 0
        for i, uv, pts_i, cols_i in results:
            ids = np.arange(next_id, next_id + len(pts_i))
            next_id += len(ids)
            all_pts.append(pts_i)
            all_cols.append(cols_i)
            observations.append((i, uv, ids))
        pts = np.concatenate(all_pts) if all_pts else np.zeros((0, 3))
        cols = np.concatenate(all_cols) if all_cols else np.zeros((0, 3), np.uint8)
        source = np.concatenate([np.full(len(ids), i) for i, _, ids in observations])
        # the other views that see each point, in chunks of cameras
        chunk = max(1, math.ceil(cameras / (4 * n_workers)))
        covis_jobs = [
            ([(i, survey.cameras[i]) for i in range(c0, min(cameras, c0 + chunk))], pts, source)
            for c0 in range(0, cameras, chunk)
        ]
        covis_parts = map(_covis_job, covis_jobs) if pool is None else pool.imap(_covis_job, covis_jobs)
        covis = [entry for part in covis_parts for entry in part]
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()
    observations = [
        (i, np.concatenate([uv, uv_more]), np.concatenate([ids, ids_more]))
        for (i, uv, ids), (uv_more, ids_more) in zip(observations, covis, strict=True)
    ]
    _write_model(out / "sparse" / "0", survey.cameras, pts, cols, observations, binary=binary)
    meta = {
        "generator": "radiant.data.synth",
        "generator_version": GENERATOR_VERSION,
        "seed": seed,
        "extent": extent,
        "bounds": {
            "min": [-extent, -extent, round(world.h_min, 4)],
            "max": [
                extent,
                extent,
                round(max([world.h_max] + [b.z_top + b.ridge for b in world.buildings]), 4),
            ],
        },
        "up": [0.0, 0.0, 1.0],
        "background": [0.0, 0.0, 0.0],
        "sky": "none visible (all rays hit the ground); a ray that escaped would get a gradient from "
        f"{SKY_HORIZON.tolist()} (horizon) to {SKY_ZENITH.tolist()} (zenith)",
        "test_split": f"split.json: every {TEST_EVERY}th camera in capture order, a flight line's first camera "
        "replaced by its second (radiant.data.synth.held_out_views)",
        "cameras": cameras,
        "width": width,
        "height": height,
        "supersample": supersample,
        "survey": {
            "strips": survey.strips,
            "per_strip": survey.per_strip,
            "altitude_above_terrain_max": survey.altitude,
            "tilt_deg": survey.tilt_deg,
            "hfov_deg": survey.hfov_deg,
        },
        "buildings": len(world.buildings),
        "points": int(len(pts)),
        "sun_direction": SUN_DIRECTION.tolist(),
        "ambient": AMBIENT,
        "format": "bin" if binary else "txt",
    }
    write_json_atomic(out / "split.json", {"test": held_out_views(survey)})
    write_json_atomic(out / "scene.json", meta)
    return out
