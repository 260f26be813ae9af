"""Ray casting in the synthetic world, independent of any Gaussian rasterizer.

Terrain: along a downward ray the height above ground is strictly decreasing when the ray is
steeper than the steepest terrain slope, so its single root between the planes ``z = h_max`` and
``z = h_min`` is found by the Illinois variant of regula falsi. Buildings: Cyrus–Beck clipping
against each prism's planes, for the rays of a view only those inside the building's projected
bounding rectangle. :func:`render` averages ``supersample²`` rays per pixel in row bands of
bounded size; :func:`covisible_observations` checks which views see a point unoccluded.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from radiant.data.camera import Camera
from radiant.data.synth.shading import shade
from radiant.data.synth.world import FLAT_ROOF, PITCHED_ROOF, SKY, TERRAIN, WALL, Building, SyntheticWorld


def intersect_prism(building: Building, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entry distance ``t`` [R] (inf on a miss) and entry plane index [R] for rays ``o + t d``.

    Cyrus–Beck: the prism is ``∩ {n_k · p <= d_k}``; a ray enters at the largest ``t`` over
    planes it moves into and leaves at the smallest over planes it moves out of.
    """
    # rays of one view share their origin (a stride-0 broadcast): its plane terms once, [1, P]
    lo = building.to_local(o[:1] if o.strides[0] == 0 else o)  # [R, 3]
    ld = d @ building.rotation
    denom = ld @ building.planes_n.T  # [R, P]
    num = building.planes_d[None, :] - lo @ building.planes_n.T  # [R, P]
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


def intersect_terrain(world: SyntheticWorld, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distance to the terrain hit [R] for rays ``o + t d`` (inf for rays not going down).

    Along a ray, f(t) = z(t) - h(xy(t)) has f' <= d_z + L |d_xy| with L the slope bound;
    for the survey's rays (steeper than any terrain slope) f' < 0, so f has exactly one
    root between the planes z = h_max and z = h_min, found by the Illinois variant of
    regula falsi. Rays too shallow for that guarantee are bisected instead (first root not
    guaranteed, but none occur in the generated surveys).
    """
    R = len(o)
    t_out = np.full(R, np.inf)
    down = np.flatnonzero(d[:, 2] < -1e-6)
    if len(down) == 0:
        return t_out
    dd = d if len(down) == R else d.take(down, axis=0)
    dx, dy, dzs = dd[:, 0].copy(), dd[:, 1].copy(), dd[:, 2].copy()
    dz = -dzs
    # rays of one view share their origin: keep it as scalars (nothing to gather or compact)
    if o.strides[0] == 0 or np.all(o == o[0]):
        ox, oy, oz = o[0, 0], o[0, 1], o[0, 2]
    else:
        oo = o.take(down, axis=0)
        ox, oy, oz = oo[:, 0], oo[:, 1], oo[:, 2]
    ta = np.maximum((oz - world.h_max) / dz, 0.0)
    tb = np.maximum((oz - world.h_min) / dz, 0.0)

    def f(t: np.ndarray) -> np.ndarray:
        return oz + t * dzs - world.terrain_height(ox + t * dx, oy + t * dy)

    fa, fb = f(ta), f(tb)
    monotone = dz > world.slope_bound * np.hypot(dx, dy)
    act: np.ndarray = down  # the rays still iterating; every per-ray array below holds only those
    prev_above: np.ndarray | None = None  # per ray, whether its last step moved the upper end
    live = np.ones(len(act), dtype=bool)  # not yet converged
    riders = False  # whether some of the rays iterating have converged
    for _ in range(60):
        # a ray is frozen once its own bracket or residual is tiny, so its result does not
        # depend on which other rays share the batch
        denom = fa - fb
        secant = denom > 0
        secant &= monotone
        if secant.all():
            t_new = ta + fa * (tb - ta) / denom
        else:  # bisect where regula falsi has no guarantee
            t_new = ta + fa * (tb - ta) / np.where(denom > 0, denom, 1.0)
            np.copyto(t_new, 0.5 * (ta + tb), where=~secant)
        fc = f(t_new)
        above = fc > 0
        below = ~above
        if prev_above is not None:
            # Illinois: halve the stale end's value when the same end moves twice in a row
            np.multiply(fb, 0.5, out=fb, where=above & prev_above)
            np.multiply(fa, 0.5, out=fa, where=below & ~prev_above)
        np.copyto(ta, t_new, where=above)
        np.copyto(fa, fc, where=above)
        np.copyto(tb, t_new, where=below)
        np.copyto(fb, fc, where=below)
        prev_above = above
        done = np.abs(fc) < 1e-9
        done |= tb - ta < 1e-9
        if riders:
            done &= live
        if not done.any():
            continue
        t_out[act[done]] = t_new[done]
        live &= ~done
        n_live = np.count_nonzero(live)
        if n_live == 0:
            return t_out
        riders = bool(n_live < len(live))
        if n_live > 0.75 * len(live):
            continue  # finished rays ride along (their results are taken) until a quarter are
        act, t_new, ta, tb, fa, fb, prev_above, monotone, dx, dy, dzs = (
            a[live] for a in (act, t_new, ta, tb, fa, fb, above, monotone, dx, dy, dzs)
        )
        if np.ndim(ox):
            ox, oy, oz = ox[live], oy[live], oz[live]
        live = np.ones(n_live, dtype=bool)
        riders = False
    t_out[act[live]] = t_new[live]  # not converged in 60 steps: the last estimate
    return t_out


def trace(
    world: SyntheticWorld,
    o: np.ndarray,
    d: np.ndarray,
    *,
    rays_of: dict[int, np.ndarray] | None = None,
    colours: bool = True,
) -> dict[str, np.ndarray]:
    """First hits of rays ``o + t d`` (o, d: [R, 3], d unit): keys ``t`` [R], ``kind`` [R]
    (SKY/TERRAIN/WALL/FLAT_ROOF/PITCHED_ROOF), ``building`` [R] (-1 for none), ``plane`` [R],
    ``point`` [R, 3], ``rgb`` [R, 3] (shaded colour in [0, 1]; left out with ``colours=False``).

    ``rays_of`` (building index -> ray indices) limits each building to the rays that can hit
    it, a conservative cull (:func:`trace_pixels`); a building it leaves out is never hit."""
    o = np.asarray(o, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(d, dtype=np.float64).reshape(-1, 3)
    R = len(o)
    t_b = np.full(R, np.inf)
    b_id = np.full(R, -1, dtype=np.int64)
    plane = np.zeros(R, dtype=np.int64)
    for k, b in enumerate(world.buildings):
        sel: np.ndarray | None = None
        if rays_of is None:
            tk, pk = intersect_prism(b, o, d)
        else:
            sel = rays_of.get(k)
            if sel is None or len(sel) == 0:
                continue
            tk, pk = intersect_prism(b, o[sel], d[sel])
        closer = tk < (t_b if sel is None else t_b[sel])  # strict: the first of equally near wins
        hit = np.flatnonzero(closer) if sel is None else sel[closer]
        t_b[hit] = tk[closer]
        b_id[hit] = k
        plane[hit] = pk[closer]
    return _finish(world, o, d, t_b, b_id, plane, colours=colours)


def trace_pixels(
    world: SyntheticWorld, camera: Camera, uv: np.ndarray, *, colours: bool = True
) -> dict[str, np.ndarray]:
    """:func:`trace` of the rays through pixel positions ``uv`` [k, 2] of ``camera``
    (:func:`trace_views` of one view)."""
    return trace_views(world, [(camera, uv)], colours=colours)


def trace_views(
    world: SyntheticWorld, views: Sequence[tuple[Camera, np.ndarray]], *, colours: bool = True
) -> dict[str, np.ndarray]:
    """:func:`trace` of the rays through pixel positions ``uv`` [k, 2] of each view ``(camera,
    uv)``, concatenated in order. Each building is tested only against the rays inside its
    projected bounding rectangle in their view (as in :func:`render`): most rays of a view are
    near none of the town's buildings. Several small views at once save per-call overhead."""
    if not views:
        return trace(world, np.zeros((0, 3)), np.zeros((0, 3)), colours=colours)
    origins, dirs = [], []
    rays_of: dict[int, list[np.ndarray]] = {}
    n = 0
    for camera, uv in views:
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        o, d = pixel_rays(camera, uv)
        u, v = uv[:, 0], uv[:, 1]
        if np.all((u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)):
            for k, (a0, a1, c0, c1) in _building_rects(world, camera, 1):
                rays_of.setdefault(k, []).append(n + np.flatnonzero((u >= c0) & (u < c1) & (v >= a0) & (v < a1)))
        else:  # the rectangles are clipped to the image: every building for every ray
            for k in range(len(world.buildings)):
                rays_of.setdefault(k, []).append(n + np.arange(len(uv)))
        origins.append(o)
        dirs.append(d)
        n += len(uv)
    return trace(
        world,
        np.concatenate(origins),
        np.concatenate(dirs),
        rays_of={k: np.concatenate(sel) for k, sel in rays_of.items()},
        colours=colours,
    )


def _finish(
    world: SyntheticWorld,
    o: np.ndarray,
    d: np.ndarray,
    t_b: np.ndarray,
    b_id: np.ndarray,
    plane: np.ndarray,
    *,
    colours: bool = True,
) -> dict[str, np.ndarray]:
    R = len(o)
    t = t_b.copy()
    need = ~np.isfinite(t_b)
    if need.any():
        ni = np.flatnonzero(need)
        # a shared origin (stride 0) stays a broadcast: intersect_terrain keeps it as scalars
        o_need = np.broadcast_to(o[0], (len(ni), 3)) if o.strides[0] == 0 else o.take(ni, axis=0)
        t[ni] = intersect_terrain(world, o_need, d.take(ni, axis=0))
    kind = np.full(R, SKY, dtype=np.int64)
    kind[need & np.isfinite(t)] = TERRAIN
    hitb = b_id >= 0
    n_planes = np.array([len(b.planes_d) for b in world.buildings] or [0])
    is_roof = np.zeros(R, dtype=bool)
    if hitb.any():
        is_roof[hitb] = plane[hitb] >= 5
        gable = np.array([b.ridge > 0 for b in world.buildings])
        kind[hitb] = np.where(is_roof[hitb], np.where(gable[b_id[hitb]], PITCHED_ROOF, FLAT_ROOF), WALL)
        assert np.all(plane[hitb] < n_planes[b_id[hitb]])
    point = o + np.where(np.isfinite(t), t, 0.0)[:, None] * d
    out = {"t": t, "kind": kind, "building": b_id, "plane": plane, "point": point}
    if colours:
        out["rgb"] = shade(world, point, d, kind, b_id, plane)
    return out


def render(
    world: SyntheticWorld, camera: Camera, *, supersample: int = 2, max_rays: int = 1 << 14
) -> tuple[np.ndarray, np.ndarray]:
    """Image [H, W, 3] float in [0, 1] (supersample² rays per pixel, averaged) and depth
    [H, W] (camera-z of the hits, averaged the same way). Rays go in row bands of at most
    ``max_rays`` so memory stays bounded at any image size; the default (~16k rays) is the
    fastest: a band's temporaries stay in cache and malloc reuses their memory (whole-image
    bands grow and trim the heap each time, and the page faults cost as much as the ray
    casting)."""
    img, depth = _render(world, camera, supersample, max_rays, with_depth=True)
    assert depth is not None
    return img, depth


def render_image(
    world: SyntheticWorld, camera: Camera, *, supersample: int = 2, max_rays: int = 1 << 14
) -> np.ndarray:
    """The image of :func:`render` alone (no depth pass)."""
    return _render(world, camera, supersample, max_rays, with_depth=False)[0]


def _render(
    world: SyntheticWorld, camera: Camera, supersample: int, max_rays: int, *, with_depth: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    s = int(supersample)
    W, H = camera.width, camera.height
    Ws, Hs = W * s, H * s
    K = camera.K
    Rwc = camera.R.T  # camera -> world
    C = camera.center
    band = max(s, (max_rays // Ws) // s * s)
    rects = _building_rects(world, camera, s)
    img = np.zeros((H, W, 3))
    depth = np.zeros((H, W)) if with_depth else None
    us = (np.arange(Ws) + 0.5) / s  # pixel-space x of sub-ray centres
    for r0 in range(0, Hs, band):
        r1 = min(Hs, r0 + band)
        vs = (np.arange(r0, r1) + 0.5) / s
        uu, vv = np.meshgrid(us, vs)
        dc = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], axis=-1)
        dw = dc @ Rwc.T
        # |dw| summed in the order np.linalg.norm does, without its slow reduction
        dw /= np.sqrt(dw[..., 0] * dw[..., 0] + dw[..., 1] * dw[..., 1] + dw[..., 2] * dw[..., 2])[..., None]
        nb = r1 - r0
        t_b = np.full((nb, Ws), np.inf)
        b_id = np.full((nb, Ws), -1, dtype=np.int64)
        plane = np.zeros((nb, Ws), dtype=np.int64)
        for k, (a0, a1, c0, c1) in rects:
            a0c, a1c = max(a0, r0), min(a1, r1)
            if a0c >= a1c:
                continue
            sub = dw[a0c - r0 : a1c - r0, c0:c1].reshape(-1, 3)
            tk, pk = intersect_prism(world.buildings[k], np.broadcast_to(C, sub.shape), sub)
            tk = tk.reshape(a1c - a0c, c1 - c0)
            pk = pk.reshape(a1c - a0c, c1 - c0)
            win = (slice(a0c - r0, a1c - r0), slice(c0, c1))
            closer = tk < t_b[win]
            t_b[win] = np.where(closer, tk, t_b[win])
            b_id[win] = np.where(closer, k, b_id[win])
            plane[win] = np.where(closer, pk, plane[win])
        flat_d = dw.reshape(-1, 3)
        hits = _finish(
            world, np.broadcast_to(C, flat_d.shape), flat_d, t_b.ravel(), b_id.ravel(), plane.ravel()
        )
        sub_rgb = hits["rgb"].reshape(nb // s, s, W, s, 3)
        # the mean of each pixel's sub-rays summed in row-major order (as ndarray.mean(axis=(1, 3))
        # does here, without its slow strided reduction)
        rgb = sub_rgb[:, 0, :, 0].copy()
        for i, j in [(i, j) for i in range(s) for j in range(s)][1:]:
            rgb += sub_rgb[:, i, :, j]
        rgb /= s * s
        img[r0 // s : r1 // s] = rgb
        if depth is not None:
            zc = (hits["point"] - C) @ camera.R[2]
            depth[r0 // s : r1 // s] = zc.reshape(nb // s, s, W, s).mean(axis=(1, 3))
    return img, depth


def _building_rects(world: SyntheticWorld, camera: Camera, s: int) -> list[tuple[int, tuple[int, int, int, int]]]:
    """Per building in view: (index, (row0, row1, col0, col1)) of the supersampled ray grid
    its projection can cover (whole image when it reaches behind the camera)."""
    Hs, Ws = camera.height * s, camera.width * s
    if not world.buildings:
        return []
    verts = [b.vertices() for b in world.buildings]
    n = max(len(v) for v in verts)  # pad with repeats of a vertex: same bounds
    pc = np.stack([np.concatenate([v, np.repeat(v[:1], n - len(v), axis=0)]) for v in verts]) @ camera.R.T
    pc += camera.t  # [B, n, 3]
    behind = np.any(pc[..., 2] <= 1e-3, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = pc[..., :2] / pc[..., 2:3] * np.array([camera.K[0, 0], camera.K[1, 1]]) + camera.K[:2, 2]
    # the grid cells each projection's bounding box touches, one cell of margin
    c0 = np.floor(uv[..., 0].min(axis=1) * s) - 1
    c1 = np.ceil(uv[..., 0].max(axis=1) * s) + 1
    a0 = np.floor(uv[..., 1].min(axis=1) * s) - 1
    a1 = np.ceil(uv[..., 1].max(axis=1) * s) + 1
    out: list[tuple[int, tuple[int, int, int, int]]] = []
    for k in range(len(verts)):
        if behind[k]:
            out.append((k, (0, Hs, 0, Ws)))
            continue
        r = (max(int(a0[k]), 0), min(int(a1[k]), Hs), max(int(c0[k]), 0), min(int(c1[k]), Ws))
        if r[0] < r[1] and r[2] < r[3]:
            out.append((k, r))
    return out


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
    batch: list[tuple[Camera, np.ndarray, np.ndarray]] = []  # (camera, uv, point indices)

    def flush() -> None:  # trace the batch's views at once (views of ~10^3 rays each)
        if not batch:
            return
        hits = trace_views(world, [(cam, uv) for cam, uv, _ in batch], colours=False)
        r0 = 0
        for cam, uv, idx in batch:
            t, kind = hits["t"][r0 : r0 + len(idx)], hits["kind"][r0 : r0 + len(idx)]
            r0 += len(idx)
            dist = np.linalg.norm(points[idx] - cam.center, axis=1)
            seen = (kind != SKY) & (np.abs(t - dist) < 1e-4 * dist + 1e-4)
            out.append((uv[seen], idx[seen].astype(np.int64)))
        batch.clear()

    for ci, cam in enumerate(cameras):
        pc = points @ cam.R.T + cam.t
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = pc[:, :2] / pc[:, 2:3] * np.array([cam.K[0, 0], cam.K[1, 1]]) + cam.K[:2, 2]
        cand = (pc[:, 2] > 1e-6) & (source != (ci if camera_ids is None else camera_ids[ci]))
        cand &= (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        idx = np.nonzero(cand)[0]
        batch.append((cam, uv[idx], idx))
        if sum(len(i) for _, _, i in batch) >= 1 << 14:  # about render's band size
            flush()
    flush()
    return out
