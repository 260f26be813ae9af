"""Figures of a plan: regions and cameras (paper Figs. 6/10) and ARP convergence (Fig. 13).

matplotlib (Agg backend) is imported inside the functions so that importing
:mod:`radiant.plan` stays light; images are written atomically (:func:`radiant.figures.save_figure`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import shapely

from radiant.figures import save_figure
from radiant.plan.planner import Plan

#: Above this many cameras :func:`plot_plan` draws them as one image (a pixel per camera position)
#: instead of markers: a marker is then smaller than a pixel (100k cameras: plan.png drew in 0.35-0.46 s
#: instead of 0.49-0.55 s, docs/plan.md).
RASTER_CAMERAS = 20000
#: Pixels of the camera image along the longer side of the bounds (the axes are ~600 px wide).
RASTER_PIXELS = 700


def _seconds(t: float) -> str:
    """Seconds to the figure's precision: whole ones from 10 s, tenths below (1.79 and 1.25 s both
    read "1 s" and "2 s" before)."""
    return f"{t:.0f} s" if abs(t) >= 10 else f"{t:.1f} s"


def camera_image(camera_xy: npt.NDArray[np.float64], groups: Sequence[npt.NDArray[np.int64]],
                 colours: Sequence[tuple[float, float, float, float]],
                 bounds: tuple[float, float, float, float], pixels: int = RASTER_PIXELS) -> npt.NDArray[np.float32]:
    """RGBA image (H, W, 4) over ``bounds``, row 0 at ``miny``: each pixel holding a camera takes
    its group's colour (the later group where two share a pixel, as later markers overdraw),
    every other pixel is transparent. Equivalent to a scatter of one-pixel markers."""
    minx, miny, maxx, maxy = bounds
    span = max(maxx - minx, maxy - miny, 1e-12)
    w = max(1, int(round(pixels * (maxx - minx) / span)))
    h = max(1, int(round(pixels * (maxy - miny) / span)))
    img = np.zeros((h, w, 4), dtype=np.float32)
    for ids, colour in zip(groups, colours, strict=True):
        xy = camera_xy[ids]
        ix = np.clip(((xy[:, 0] - minx) / max(maxx - minx, 1e-12) * w).astype(np.int64), 0, w - 1)
        iy = np.clip(((xy[:, 1] - miny) / max(maxy - miny, 1e-12) * h).astype(np.int64), 0, h - 1)
        img[iy, ix] = colour
    return img


def plot_plan(plan: Plan, camera_xy: npt.NDArray[np.float64], path: str | Path,
              emulated: Mapping[str, float] | None = None, emulated_latency: float | None = None) -> None:
    """Cameras coloured by edge, region polygons, edge positions, predicted T^m per region; after a
    run, ``emulated`` (edge -> emulated T^m) is shown beside each prediction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 6.5))
    cmap = plt.get_cmap("tab20" if len(plan.edges) > 10 else "tab10")
    n = camera_xy.shape[0]
    size = float(np.clip(4000.0 / max(n, 1), 0.2, 18.0))
    colours = [cmap(m % cmap.N) for m in range(len(plan.edges))]
    if n > RASTER_CAMERAS:
        # a marker is then about one pixel: one image of the cameras draws like the scatter, in less time
        ax.imshow(camera_image(camera_xy, [e.cameras for e in plan.edges], colours, plan.bounds),
                  extent=(plan.bounds[0], plan.bounds[2], plan.bounds[1], plan.bounds[3]), origin="lower",
                  interpolation="nearest", zorder=0)
    for m, (geom, e) in enumerate(zip(plan.regions, plan.edges, strict=True)):
        colour = colours[m]
        if n <= RASTER_CAMERAS:
            ax.scatter(camera_xy[e.cameras, 0], camera_xy[e.cameras, 1], s=size, color=colour, linewidths=0)
        for part in shapely.get_parts(geom):
            if part.geom_type != "Polygon" or part.is_empty:
                continue
            x, y = part.exterior.xy
            ax.plot(x, y, color="black", linewidth=1.0)
        px, py = plan.edge_xy[m]
        ax.plot(px, py, marker="o", markersize=9, markerfacecolor=colour, markeredgecolor="black")
        t = e.times.total
        label = f"{e.edge}\n{len(e.cameras)} cams\n{_seconds(t)}" if math.isfinite(t) else f"{e.edge}\ninfeasible"
        if emulated is not None and e.edge in emulated:
            label = (f"{e.edge}\n{len(e.cameras)} cams\npredicted {_seconds(t)}\nemulated {_seconds(emulated[e.edge])}"
                     if math.isfinite(t) else f"{label}\nemulated {_seconds(emulated[e.edge])}")
        ax.annotate(label,
                    (px, py), textcoords="offset points", xytext=(8, 8), fontsize=8,
                    bbox={"boxstyle": "round", "fc": "white", "alpha": 0.7})
    minx, miny, maxx, maxy = plan.bounds
    ax.set_xlim(minx, maxx)
    ax.set_ylim(miny, maxy)
    ax.set_aspect("equal")
    title = f"{plan.planner}: predicted latency {_seconds(plan.predicted_latency)}, imbalance {plan.final_imbalance:.1%}"
    if emulated:
        idle = set(plan.idle_edges)  # left out, as in the plan's own imbalance
        times = np.array([v for k, v in emulated.items() if k not in idle] or list(emulated.values()), dtype=np.float64)
        em_imb = float(np.max(np.abs(times - times.mean())) / times.mean()) if times.mean() > 0 else 0.0
        title += (f"\nemulated{'' if emulated_latency is None else f' latency {_seconds(emulated_latency)},'} "
                  f"region imbalance {em_imb:.1%}")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("ground x")
    ax.set_ylabel("ground y")
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def plot_convergence(plan: Plan, path: str | Path, threshold: float | None = None) -> None:
    """``max_m |T^m − T̄| / T̄`` per ARP iteration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    vals = np.array([v if math.isfinite(v) else np.nan for v in plan.imbalance])
    ax.plot(np.arange(vals.size), vals, marker="." if vals.size < 80 else None, color="tab:blue")
    if threshold is not None:
        ax.axhline(threshold, color="tab:red", linestyle="--", linewidth=1, label=f"threshold {threshold:g}")
        ax.legend()
    ax.set_xlabel("iteration")
    ax.set_ylabel(r"max$_m|T^m-\bar T|/\bar T$")
    ax.set_title(f"{plan.planner}: convergence")
    ax.grid(alpha=0.3)
    save_figure(fig, path, dpi=120)
    plt.close(fig)
