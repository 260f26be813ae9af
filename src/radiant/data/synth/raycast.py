"""Ray casting in the synthetic world, independent of any Gaussian rasterizer.

Terrain: along a downward ray the height above ground is strictly decreasing when the ray is
steeper than the steepest terrain slope, so its single root between the planes ``z = h_max`` and
``z = h_min`` is found by the Illinois variant of regula falsi. Buildings: Cyrus–Beck clipping
against each prism's planes. :func:`render` averages ``supersample²`` rays per pixel in row bands
of bounded size; :func:`covisible_observations` checks which views see a point unoccluded.
"""

from __future__ import annotations

import math

import numpy as np

from radiant.data.camera import Camera
from radiant.data.synth.shading import shade
from radiant.data.synth.world import FLAT_ROOF, PITCHED_ROOF, SKY, TERRAIN, WALL, Building, SyntheticWorld


def intersect_prism(building: Building, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entry distance ``t`` [R] (inf on a miss) and entry plane index [R] for rays ``o + t d``.

    Cyrus–Beck: the prism is ``∩ {n_k · p <= d_k}``; a ray enters at the largest ``t`` over
    planes it moves into and leaves at the smallest over planes it moves out of.
    """
    lo = building.to_local(o)  # [R, 3]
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
    down = d[:, 2] < -1e-6
    if not down.any():
        return t_out
    oo, dd = o[down], d[down]
    dz = -dd[:, 2]
    ta = np.maximum((oo[:, 2] - world.h_max) / dz, 0.0)
    tb = np.maximum((oo[:, 2] - world.h_min) / dz, 0.0)

    ox, oy, oz = oo[:, 0], oo[:, 1], oo[:, 2]
    dx, dy, dzs = dd[:, 0], dd[:, 1], dd[:, 2]

    def f(t: np.ndarray, i: np.ndarray | slice) -> np.ndarray:
        return oz[i] + t * dzs[i] - world.terrain_height(ox[i] + t * dx[i], oy[i] + t * dy[i])

    every = slice(None)
    fa, fb = f(ta, every), f(tb, every)
    monotone = dz > world.slope_bound * np.hypot(dx, dy)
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


def trace(world: SyntheticWorld, o: np.ndarray, d: np.ndarray) -> dict[str, np.ndarray]:
    """First hits of rays ``o + t d`` (o, d: [R, 3], d unit): keys ``t`` [R], ``kind`` [R]
    (SKY/TERRAIN/WALL/FLAT_ROOF/PITCHED_ROOF), ``building`` [R] (-1 for none), ``plane`` [R],
    ``point`` [R, 3], ``rgb`` [R, 3] (shaded colour in [0, 1])."""
    o = np.asarray(o, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(d, dtype=np.float64).reshape(-1, 3)
    R = len(o)
    t_b = np.full(R, np.inf)
    b_id = np.full(R, -1, dtype=np.int64)
    plane = np.zeros(R, dtype=np.int64)
    for k, b in enumerate(world.buildings):
        tk, pk = intersect_prism(b, o, d)
        closer = tk < t_b
        t_b = np.where(closer, tk, t_b)
        b_id = np.where(closer, k, b_id)
        plane = np.where(closer, pk, plane)
    return _finish(world, o, d, t_b, b_id, plane)


def _finish(
    world: SyntheticWorld, o: np.ndarray, d: np.ndarray, t_b: np.ndarray, b_id: np.ndarray, plane: np.ndarray
) -> dict[str, np.ndarray]:
    R = len(o)
    t = t_b.copy()
    need = ~np.isfinite(t_b)
    if need.any():
        t_t = intersect_terrain(world, o[need], d[need])
        t[need] = t_t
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
    rgb = shade(world, point, d, kind, b_id, plane)
    return {"t": t, "kind": kind, "building": b_id, "plane": plane, "point": point, "rgb": rgb}


def render(
    world: SyntheticWorld, camera: Camera, *, supersample: int = 2, max_rays: int = 1 << 18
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
    rects = _building_rects(world, camera, s)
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
        rgb = hits["rgb"].reshape(nb // s, s, W, s, 3).mean(axis=(1, 3))
        zc = (hits["point"] - C) @ camera.R[2]
        img[r0 // s : r1 // s] = rgb
        depth[r0 // s : r1 // s] = zc.reshape(nb // s, s, W, s).mean(axis=(1, 3))
    return img, depth


def _building_rects(world: SyntheticWorld, camera: Camera, s: int) -> list[tuple[int, tuple[int, int, int, int]]]:
    """Per building in view: (index, (row0, row1, col0, col1)) of the supersampled ray grid
    its projection can cover (whole image when it reaches behind the camera)."""
    Hs, Ws = camera.height * s, camera.width * s
    out: list[tuple[int, tuple[int, int, int, int]]] = []
    for k, b in enumerate(world.buildings):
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
        hits = trace(world, o, d)
        dist = np.linalg.norm(points[idx] - cam.center, axis=1)
        seen = (hits["kind"] != SKY) & (np.abs(hits["t"] - dist) < 1e-4 * dist + 1e-4)
        out.append((uv[idx[seen]], idx[seen].astype(np.int64)))
    return out
