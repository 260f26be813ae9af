"""The training-step cases of ``python -m radiant.bench raster`` (``train-synth48-*``).

One step of ``radiant.train``'s loop on ``bench-synth48``: render one view at 256x192 with the split
SH bands, the trainer's loss ``photometric_loss`` (0.8 L1 + 0.2 (1 - SSIM), fused), backward, the
trainer's per-parameter Adam through its native step, from the scene's 5,000 initial points; timed
part by part, wall and CPU, on the thread counts of the case (by phases that hold one count:
:func:`thread_phases`), beside OpenSplat's reference step.
"""

from __future__ import annotations

import time
from pathlib import Path
from statistics import median
from typing import Any

import torch
from torch import Tensor

from radiant.bench.host import peak_mib

#: OpenSplat 1.1.5 ``--cpu`` on bench-synth48, one thread, on the project's 2-core Xeon (AVX-512)
#: machine kind: the range of its median step over several alternating runs (minima 137-149 ms).  A
#: reference figure measured once (issue 16), not by this benchmark; ``--opensplat BIN`` times a
#: built OpenSplat on this machine in the same run (radiant.bench.opensplat).
OPENSPLAT_CPU_STEP_MS = (174.0, 192.0)
TARGET_STEP_MS = 9.0


def qvec_to_rotmat(q: list[float]) -> Tensor:
    from radiant.render.reference import quat_to_rotmat

    return quat_to_rotmat(torch.tensor(q, dtype=torch.float64)).float()


def read_colmap_text(scene: Path) -> dict[str, Any]:
    """Minimal COLMAP text reader (PINHOLE / SIMPLE_PINHOLE cameras) for the benchmark only."""
    sparse = scene / "sparse" / "0"
    cams: dict[int, tuple[int, int, Tensor]] = {}
    for line in (sparse / "cameras.txt").read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        p = line.split()
        cid, model, w, h = int(p[0]), p[1], int(p[2]), int(p[3])
        vals = [float(v) for v in p[4:]]
        if model == "PINHOLE":
            fx, fy, cx, cy = vals[:4]
        elif model == "SIMPLE_PINHOLE":
            fx, cx, cy = vals[:3]
            fy = fx
        else:
            raise ValueError(f"{sparse / 'cameras.txt'}: camera model {model} not supported by the benchmark")
        cams[cid] = (w, h, torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]))
    views = []
    lines = [ln for ln in (sparse / "images.txt").read_text().splitlines() if not ln.startswith("#")]
    for i in range(0, len(lines), 2):
        p = lines[i].split()
        if len(p) < 10:
            continue
        q, t = [float(v) for v in p[1:5]], [float(v) for v in p[5:8]]
        vm = torch.eye(4)
        vm[:3, :3] = qvec_to_rotmat(q)
        vm[:3, 3] = torch.tensor(t)
        views.append((p[9], vm, cams[int(p[8])]))
    views.sort(key=lambda v: v[0])
    xyz, rgb = [], []
    for line in (sparse / "points3D.txt").read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        p = line.split()
        xyz.append([float(v) for v in p[1:4]])
        rgb.append([float(v) / 255.0 for v in p[4:7]])
    return {"views": views, "xyz": torch.tensor(xyz), "rgb": torch.tensor(rgb)}


def thread_phases(counts: tuple[int, ...], steps: int, warm: int, phases: int = 1) -> list[tuple[int, bool]]:
    """(thread count, timed) of each step: ``phases`` rounds over ``counts``, each count a run of
    ``warm`` untimed steps and then ``steps // phases`` timed ones (one round for a single count)."""
    if not counts or steps < 1 or warm < 0 or phases < 1:
        raise ValueError(f"thread_phases: need counts, steps >= 1, warm >= 0, phases >= 1; "
                         f"got {counts}, {steps}, {warm}, {phases}")
    rounds = phases if len(counts) > 1 else 1
    per = max(1, steps // rounds)
    return [(t, i >= warm) for _ in range(rounds) for t in counts for i in range(warm + per)]


def run_train(spec: dict[str, Any], scene_dir: Path) -> dict[str, Any]:
    """The loop body of ``radiant.train``'s trainer on one view per step, timed part by part."""
    import numpy as np
    from PIL import Image
    from scipy.spatial import cKDTree

    from radiant._malloc import retain_freed_memory
    from radiant.render import rasterize, set_num_threads
    from radiant.train.adam import CpuAdam, step_and_zero_grad
    from radiant.train.losses import photometric_loss

    retain_freed_memory()  # as the trainer: each step reallocates its gradients from the heap
    sc = read_colmap_text(scene_dir)
    images = []
    for name, _, _ in sc["views"]:
        with Image.open(scene_dir / "images" / name) as im:
            images.append(torch.from_numpy(np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0))
    xyz = sc["xyz"]
    n = xyz.shape[0]
    dist, _ = cKDTree(xyz.numpy()).query(xyz.numpy(), k=4)
    mean_d = torch.from_numpy(np.mean(dist[:, 1:] ** 2, axis=1) ** 0.5).float().clamp_min(1e-7)
    sh = torch.zeros(n, 16, 3)
    sh[:, 0] = (sc["rgb"] - 0.5) / 0.28209479177387814
    params = {
        "means": torch.nn.Parameter(xyz.clone()),
        "scales": torch.nn.Parameter(mean_d.log()[:, None].repeat(1, 3)),
        "quats": torch.nn.Parameter(torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1)),
        "opacities": torch.nn.Parameter(torch.logit(torch.full((n,), 0.1))),
        "sh0": torch.nn.Parameter(sh[:, :1].clone()),
        "shN": torch.nn.Parameter(sh[:, 1:].clone()),
    }
    cam_centres = torch.stack([torch.linalg.inv(vm)[:3, 3] for _, vm, _ in sc["views"]])
    extent = float((cam_centres - cam_centres.mean(0)).norm(dim=1).max()) * 1.1
    lrs = {"means": 1.6e-4 * extent, "scales": 5e-3, "quats": 1e-3, "opacities": 5e-2, "sh0": 2.5e-3,
           "shN": 2.5e-3 / 20}  # fmt: skip
    # one Adam per parameter, the trainer's (radiant.train.adam), stepped natively as it steps them
    opts = {k: CpuAdam([{"params": [p], "lr": lrs[k], "name": k}], eps=1e-15) for k, p in params.items()}
    counts: tuple[int, ...] = spec.get("thread_counts", (spec["threads"],))
    keys = ("render", "loss", "backward", "adam", "step")
    parts: dict[int, dict[str, list[float]]] = {t: {k: [] for k in keys} for t in counts}
    cpu_parts: dict[int, dict[str, list[float]]] = {t: {k: [] for k in keys} for t in counts}
    # Thread counts alternate by phases of consecutive steps, as a training run holds one count: each
    # phase is `warm` untimed steps, then its share of `steps` timed ones. (Alternating every step
    # measured the switch instead: with torch.set_num_threads called before every step, the same
    # two-thread step took 17.6 ms against 9.2-9.5 ms.)
    steps, warm = spec["steps"], 5
    schedule = thread_phases(counts, steps, warm, spec.get("phases", 1))
    current = None
    for it, (threads, timed) in enumerate(schedule):
        if len(counts) > 1 and threads != current:
            torch.set_num_threads(spec.get("torch_threads", threads))
            set_num_threads(threads)
            current = threads
        name, vm, (w, h, K) = sc["views"][it % len(sc["views"])]
        gt = images[it % len(images)]
        c0 = time.process_time()
        t0 = time.perf_counter()
        render, _, _ = rasterize(
            params["means"], params["quats"], params["scales"].exp(), torch.sigmoid(params["opacities"]),
            params["sh0"], vm[None], K[None], w, h, sh_degree=3, sh_rest=params["shN"], backend="native",
        )  # fmt: skip
        t1, c1 = time.perf_counter(), time.process_time()
        loss, _, _ = photometric_loss(render.squeeze(0), gt, 0.2)  # as the trainer
        t2, c2 = time.perf_counter(), time.process_time()
        loss.backward()
        t3, c3 = time.perf_counter(), time.process_time()
        step_and_zero_grad(opts.values())
        t4 = time.perf_counter()
        c4 = time.process_time()
        if timed:
            for k, v in zip(keys, [t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0], strict=True):
                parts[threads][k].append(v * 1000.0)
            for k, v in zip(keys, [c1 - c0, c2 - c1, c3 - c2, c4 - c3, c4 - c0], strict=True):
                cpu_parts[threads][k].append(v * 1000.0)
    by_threads = {
        str(t): {"step_ms": median(parts[t]["step"]), "step_min_ms": min(parts[t]["step"]),
                 "step_cpu_ms": median(cpu_parts[t]["step"])}
        for t in counts
    }  # fmt: skip
    main = spec["threads"]
    w, h = sc["views"][0][2][0], sc["views"][0][2][1]
    step_ms = median(parts[main]["step"])
    extra: dict[str, Any] = {}
    if len(counts) > 1:
        extra["by_threads"] = by_threads
        extra["speedup_threads"] = (
            by_threads[str(counts[0])]["step_ms"] / by_threads[str(counts[-1])]["step_ms"]
        )
    return {
        "case": spec["name"],
        "gaussians": n,
        "width": w,
        "height": h,
        "views": len(sc["views"]),
        "threads": spec["threads"],
        "torch_threads": torch.get_num_threads(),
        "sh_degree": 3,
        "step_ms": step_ms,
        "step_cpu_ms": median(cpu_parts[main]["step"]),
        # minima: the least-disturbed steps, the better guide on a loaded machine
        "step_min_ms": min(parts[main]["step"]),
        "step_cpu_min_ms": min(cpu_parts[main]["step"]),
        "cpu_ms_parts": {k: median(v) for k, v in cpu_parts[main].items() if k != "step"},
        "render_ms": median(parts[main]["render"]),
        "loss_ms": median(parts[main]["loss"]),
        "backward_ms": median(parts[main]["backward"]),
        "adam_ms": median(parts[main]["adam"]),
        "final_loss": float(loss.detach()),
        "opensplat_cpu_step_ms_reference": list(OPENSPLAT_CPU_STEP_MS),
        "speedup_vs_opensplat": [OPENSPLAT_CPU_STEP_MS[0] / step_ms, OPENSPLAT_CPU_STEP_MS[1] / step_ms],
        "target_step_ms": TARGET_STEP_MS,
        "peak_mib": peak_mib(),
        **extra,
    }
