"""The synthetic world of one seed: terrain height field, road grid and land use, buildings.

The world is z up, its ground area ``[-extent, extent]²`` centred at the origin. The terrain is a
smooth height function (Gaussian hills plus long sinusoidal swells) sampled on a grid whose
bilinear interpolation *is* the surface; it extends beyond the area, so every downward ray hits
ground. Roads at irregular spacing split the land into blocks of one land use each; town blocks
hold buildings, convex prisms described by their bounding planes (ray casting in
:mod:`radiant.data.synth.raycast`, colours in :mod:`radiant.data.synth.shading`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from radiant.data.synth.noise import ValueNoise, hash01

ROAD_HALF_WIDTH = 1.8
SIDEWALK_WIDTH = 1.1

# Surface kinds of a ray hit.
SKY, TERRAIN, WALL, FLAT_ROOF, PITCHED_ROOF = 0, 1, 2, 3, 4
# Land-use kinds of a block.
TOWN, FIELD, MEADOW, FOREST = 0, 1, 2, 3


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
        return self._vertices.copy()

    @cached_property
    def _vertices(self) -> np.ndarray:  # every view culls with them: computed once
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


@dataclass
class SyntheticWorld:
    """The procedural world of one seed (rays: :func:`radiant.data.synth.raycast.trace`, images:
    :func:`radiant.data.synth.raycast.render`)."""

    seed: int
    extent: float
    noise: ValueNoise = field(repr=False)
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
        noise = ValueNoise(rng.random((256, 256)))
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
        self.__dict__.pop("_height_cells", None)  # a table of an earlier grid
        self.grid_origin = -span
        self.grid_cell = float(g[1] - g[0])
        # the bilinear patch's gradient is bounded by its steepest cell edges
        sx = np.abs(np.diff(self.grid, axis=1)).max() / self.grid_cell
        sy = np.abs(np.diff(self.grid, axis=0)).max() / self.grid_cell
        self.slope_bound = float(math.hypot(sx, sy))
        self.h_min = float(self.grid.min()) - 0.05
        self.h_max = float(self.grid.max()) + 0.05

    def _place_buildings(
        self, rng: np.random.Generator, area: tuple[float, float, float, float] | None = None
    ) -> list[Building]:
        """Buildings in the town blocks inside ``area`` (x0, x1, y0, y1; default the ground area)."""
        E = self.extent
        ax0, ax1, ay0, ay1 = (-E, E, -E, E) if area is None else area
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
                if x1 <= ax0 or x0 >= ax1 or y1 <= ay0 or y0 >= ay1:
                    continue
                x0, x1 = max(x0, ax0 + 1.0), min(x1, ax1 - 1.0)
                y0, y1 = max(y0, ay0 + 1.0), min(y1, ay1 - 1.0)
                if x1 - x0 < 6.0 or y1 - y0 < 6.0:
                    continue
                if self.block_kind(np.array(i + 1), np.array(j + 1)).item() != TOWN:
                    continue
                # split the block into a grid of lots about 8-11 units wide, with jittered cuts
                nlx = max(1, int(round((x1 - x0) / rng.uniform(8.0, 11.0))))
                nly = max(1, int(round((y1 - y0) / rng.uniform(8.0, 11.0))))

                def cuts(n: int) -> np.ndarray:
                    inner = (np.arange(1, n) + rng.uniform(-0.2, 0.2, n - 1)) / n
                    return np.concatenate([[0.0], inner, [1.0]])

                ex, ey = cuts(nlx), cuts(nly)
                # taller towards the area's centre
                dist_c = math.hypot((x0 + x1) / 2 - (ax0 + ax1) / 2, (y0 + y1) / 2 - (ay0 + ay1) / 2) / E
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
        """Terrain surface height: bilinear interpolation of the height grid (as :meth:`_bilinear`,
        the same arithmetic, with the cell values of :attr:`_height_cells`)."""
        G = self.grid.shape[0]
        u = np.asarray(x, np.float64) - self.grid_origin
        v = np.asarray(y, np.float64) - self.grid_origin
        if self.grid_cell != 1.0:  # x / 1.0 == x: no pass for the default extent's unit cells
            u, v = u / self.grid_cell, v / self.grid_cell
        u = np.clip(u, 0.0, G - 1.000001)
        v = np.clip(v, 0.0, G - 1.000001)
        iu, iv = np.floor(u), np.floor(v)
        c = self._height_cells.take((iv * G + iu).astype(np.int64), axis=0)
        fu = u - iu
        a = c[..., 1] * fu + c[..., 0]  # h00 + (h01 - h00) fu
        b = c[..., 3] * fu + c[..., 2]
        return a + (b - a) * (v - iv)

    @cached_property
    def _height_cells(self) -> np.ndarray:
        """Per grid cell ``iy * G + ix`` [G², 4]: h00, h01 - h00, h10, h11 - h10, one gather of
        adjacent values for :meth:`terrain_height` (some ten calls per terrain ray)."""
        G = self.grid.shape[0]
        flat = np.concatenate([self.grid.ravel(), np.zeros(G + 1)])  # the last row, column: no cell
        n = G * G
        h00, h01, h10, h11 = flat[:n], flat[1 : n + 1], flat[G : n + G], flat[G + 1 : n + G + 1]
        return np.stack([h00, h01 - h00, h10, h11 - h10], axis=-1)

    def terrain_normal(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Shading normal [..., 3]: from the smooth function's gradient, bilinearly interpolated."""
        gx, gy = self._bilinear(
            (self.grid_gx, self.grid_gy), np.asarray(x, np.float64), np.asarray(y, np.float64)
        )
        # |(-gx, -gy, 1)| summed in the order np.linalg.norm does, without its slow reduction
        norm = np.sqrt(gx * gx + gy * gy + 1.0)
        return np.stack([-gx / norm, -gy / norm, 1.0 / norm], axis=-1)

    # ---- land use

    @cached_property
    def block_kinds(self) -> np.ndarray:
        """:meth:`block_kind` of every block [len(roads_x) + 1, len(roads_y) + 1] (the block
        indices ``np.searchsorted`` gives), tabulated once for shading."""
        i, j = np.meshgrid(np.arange(len(self.roads_x) + 1), np.arange(len(self.roads_y) + 1), indexing="ij")
        return self.block_kind(i, j)

    def block_kind(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Land-use kind of block (i, j) (indices into the road arrays, block i between roads i-1, i)."""
        xs, ys = self.roads_x, self.roads_y
        ic = np.clip(i, 1, len(xs) - 1)
        jc = np.clip(j, 1, len(ys) - 1)
        cx = (xs[ic - 1] + xs[ic]) / 2
        cy = (ys[jc - 1] + ys[jc]) / 2
        r = np.hypot(cx, cy) / self.extent
        u = hash01(i, j, salt=self.seed * 7 + 1)
        town = (r < 0.9) & (u < 1.0 - 0.6 * r) & (np.abs(cx) < self.extent) & (np.abs(cy) < self.extent)
        v = hash01(i, j, salt=self.seed * 7 + 2)
        kind = np.where(v < 0.5, FIELD, np.where(v < 0.8, MEADOW, FOREST))
        return np.where(town, TOWN, kind)
