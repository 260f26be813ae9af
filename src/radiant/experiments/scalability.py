"""The scalability experiment (issue 14; Table II's scalability column): a finished run grown by a
newly surveyed area with ``radiant extend``, against a full run of the grown survey from scratch.

    radiant experiment scalability --out DIR [--cameras 120] [--fraction 0.5] [--quick]

Devices follow the per-image step rule of the other experiments (``radiant.experiments.scale``,
docs/decisions.md "Step rule"): ``steps_per_image × steps_scaler`` steps per image a device is
given, so a device's time follows its share and the extension, which trains only the new area's
images, costs what its share of the work is. At the default size (120 base cameras, fraction 0.5,
the new area holding out every 4th camera, one new edge) the three runs have 105 + 45 + 150
training views over 4 + 2 + 6 devices; 100 steps per image give their mean devices 2,625, 2,250
and 2,500 steps. A device's held-out quality follows its share as its time does, so the new area
gets devices of about a full-run device's share (``ScalabilityConfig.new_edges``).

The three plans share one cost profile: by default the base run calibrates this host
(``profile="calibrate"``, measured once for its configuration and kept in the profile cache) and
the extension and the full run read the same profiles file, so RTP splits every edge's images by
what a device here actually costs per image and the plans compare. The system file's assumed
profile (``--profile assumed``) charges every device a 60 s fixed cost that the slower class pays
at 1/0.42 of the speed, which pushed the small edges' images onto the fast devices (4-5 images for
a ``v100``).

In ``DIR``: the synthetic scene ``base_scene`` and its extension east ``extended_scene``
(``radiant scene synth --extend-of``); the two system files (``base_system.yaml``: two edges;
``extended_system.yaml``: the same two plus ``new_edges`` new ones); ``base_run`` (``radiant run`` of the base
scene), ``extension`` (``radiant extend`` of it over the new area) and ``full_run`` (``radiant run``
of the extended scene with the extended system, the reference). The full run's model is scored
by the extension's own evaluator on the same test views and the same area groups (old area, new
area, seam), so the comparison is view for view. Writes ``scalability.json``, ``scalability.md``
and ``plans.png`` (the regions before and after the extension). Every run reuses its device
results when the experiment is run again with the same options.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from radiant._atomic import write_text_atomic
from radiant.experiments.scalability_report import (
    paired_difference,
    per_view,
    plot_plans,
    report_lines,
    scalability_figures,
    work_figures,
)
from radiant.experiments.scale import ExperimentSettings
from radiant.runtime.calibration import ProfileChoice
from radiant.runtime.pipeline import Log, print_log
from radiant.runtime.store import write_json

_CLASSES = """\
classes:
  rtx4090:
    train_s: [60.0, 9.0, 0.01]
    init_s: [10.0, 0.6, 0.002]
    model_bytes: [2.0e6, 1.5e6]
    max_images: 550
  v100: {derive: rtx4090, speed: 0.42, max_images: 750}
"""


def _edge(name: str, x: float, y: float, prefix: str) -> str:
    return f"""\
  - name: {name}
    position_frac: [{x}, {y}]
    uplink: 12.5e6
    aggregate_s: [20.0, 1.2]
    devices:
      - {{name: {prefix}-d0, class: rtx4090, uplink: 7.5e6}}
      - {{name: {prefix}-d1, class: v100, uplink: 5.0e6}}
"""


def new_edge_names(new_edges: int) -> list[tuple[str, str]]:
    """(edge name, device prefix) of the edges the extended system adds: ``east`` for one, else
    ``east-1`` ... ``east-N`` (south to north)."""
    if new_edges < 1:
        raise ValueError(f"the extended system must add at least one edge, got {new_edges}")
    if new_edges == 1:
        return [("east", "e")]
    return [(f"east-{i + 1}", f"e{i + 1}") for i in range(new_edges)]


def system_files(epochs: int, new_edges: int = 1) -> tuple[str, str]:
    """The base system (edges ``west`` and ``centre``) and the extended one (the same two, unused by
    the extension, plus ``new_edges`` edges for the new area, stacked south to north), two devices of
    unequal speed per edge."""
    head = ("arp: {step: auto, threshold: 0.05, max_iterations: 200}\n"
            f"cloud: {{fusion: aggregate, epochs: {epochs}, aggregate_s: [20.0, 0.6]}}\n" + _CLASSES + "edges:\n")
    base = head + _edge("west", 0.25, 0.30, "west") + _edge("centre", 0.75, 0.70, "centre")
    added = "".join(_edge(name, 0.5, (i + 0.5) / new_edges, prefix)
                    for i, (name, prefix) in enumerate(new_edge_names(new_edges)))
    return base, base + added


@dataclass(frozen=True)
class ScalabilityConfig:
    cameras: int = 120
    """Cameras of the base synthetic survey."""
    fraction: float = 0.5
    """New area as a fraction of the base survey's area (and camera count)."""
    steps_per_image: int = 100
    """Device steps per image it is given, before ``steps_scaler`` (per-image step rule)."""
    steps_scaler: float = 1.0
    """Every device's step count × this."""
    downscale: float = 1.0
    """Train and evaluate at 1/this of the 160×120 synthetic images."""
    epochs: int = 3
    """Aggregation epochs at edges and cloud."""
    new_edges: int = 1
    """Edges the extended system adds for the new area, two devices each. One gives the new area's
    devices about the share of a full-run device (22 images against 25); two halve it, which takes
    the extension from 66 % to 41 % of the full run's latency and costs the new area 1.2 dB
    (docs/hierarchy.md, session 9)."""
    new_test_every: int = 4
    """The new survey holds out every this-th camera (BASE's own split, every 8th, is unchanged)."""
    new_test_between: bool = True
    """Also score on test-only views halfway between the new lines' consecutive cameras (no training
    image given up): with every 4th camera alone the new area had 4 test views."""
    seed: int = 0
    profile: str = "calibrate"
    """Cost profile of all three runs' plans: ``calibrate`` (the base run's calibration on this host,
    the same file for the other two), ``assumed`` (the system file's) or a profiles.json."""
    with_lpips: bool = False
    num_threads: int | None = None
    """CPU threads per role (None: all cores)."""
    backend: str = "auto"
    """Rasterizer backend of the three runs (auto, native or torch)."""


#: ``--quick``: small sizes, a first look in minutes (30 steps per image at 80×60; a mean device
#: of its three runs, 10 images, about 300 steps).
QUICK = ScalabilityConfig(cameras=64, steps_scaler=0.3, downscale=2.0, epochs=1)


def _run_config(cfg: ScalabilityConfig, scene: Path, system: Path, out: Path, profile: str | None = None) -> Any:
    from radiant.runtime.config import RunConfig

    return RunConfig(scene=scene, system=system, out=out, steps_scaler=cfg.steps_scaler, step_rule="per_image",
                     steps_per_image=cfg.steps_per_image, downscale=cfg.downscale, epochs=cfg.epochs, seed=cfg.seed,
                     schedule="short", profile=profile or cfg.profile, executor="local", with_lpips=cfg.with_lpips,
                     num_threads=cfg.num_threads, backend=cfg.backend, progress=False)


def shared_profile(cfg: ScalabilityConfig, base_choice: ProfileChoice) -> str:
    """The profile of the extension and the full run: with ``calibrate``, the base run's profiles
    file (one calibration for the three plans); otherwise what ``cfg.profile`` names."""
    if cfg.profile == "calibrate" and base_choice.path:
        return str(base_choice.path)
    return cfg.profile


def _scenes(out: Path, cfg: ScalabilityConfig, log: Log) -> tuple[Path, Path]:
    from radiant.data.synth import made_with, make_synthetic_scene
    from radiant.data.synth.extend import extend_synthetic_scene

    base, extended = out / "base_scene", out / "extended_scene"
    made = made_with(base)
    remade = made != (cfg.cameras, cfg.seed)  # (a quick survey of 64 cameras served the default's 120)
    if remade:
        was = "" if made is None else f" (the one there has {made[0]} cameras, seed {made[1]})"
        log(f"scalability: making the base synthetic survey ({cfg.cameras} cameras, seed {cfg.seed}) in {base}{was}")
        make_synthetic_scene(base, seed=cfg.seed, cameras=cfg.cameras, progress=False)
    if remade or not _extension_matches(extended, cfg, base):
        log(f"scalability: surveying a new area east of it (fraction {cfg.fraction}) in {extended}")
        extend_synthetic_scene(base, extended, fraction=cfg.fraction, test_every=cfg.new_test_every,
                               test_between=cfg.new_test_between)
    return base, extended


def _extension_matches(extended: Path, cfg: ScalabilityConfig, base: Path) -> bool:
    """Whether ``extended`` holds the extension ``cfg`` asks for, of the base survey ``base`` (a scene
    of other settings, or of another base, is made again)."""
    try:
        ext = json.loads((extended / "scene.json").read_text())["extension"]
    except (OSError, ValueError, KeyError):
        return False
    return (float(ext.get("fraction", -1)) == cfg.fraction and int(ext.get("test_every", -1)) == cfg.new_test_every
            and bool(ext.get("test_between")) == cfg.new_test_between
            and int(ext.get("base_cameras", -1)) == cfg.cameras
            and Path(str(ext.get("base", ""))).resolve() == base.resolve())


def run_scalability(out: Path, cfg: ScalabilityConfig = ScalabilityConfig(), log: Log = print_log) -> dict[str, Any]:
    """Base run, extension, full run from scratch; the figures of issue 14 (see the module doc)."""
    from radiant.gaussians.ply import load_ply
    from radiant.runtime.executor import LocalExecutor
    from radiant.runtime.extend import ExtensionPipeline

    t_all = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base_scene, extended_scene = _scenes(out, cfg, log)
    base_text, extended_text = system_files(cfg.epochs, cfg.new_edges)
    base_system, extended_system = out / "base_system.yaml", out / "extended_system.yaml"
    write_text_atomic(base_system, base_text)
    write_text_atomic(extended_system, extended_text)

    log("scalability: the base run")
    base = LocalExecutor(_run_config(cfg, base_scene, base_system, out / "base_run"), log=log)
    try:
        base.run()
    finally:
        base.runner.shutdown()
    profile = shared_profile(cfg, base.profile_choice)
    log(f"scalability: extending it over the new area (profile {profile})")
    ext = ExtensionPipeline(_run_config(cfg, extended_scene, extended_system, out / "extension", profile),
                            out / "base_run", log=log)
    ext_res = ext.run()
    log("scalability: the extended survey from scratch (the reference)")
    full = LocalExecutor(_run_config(cfg, extended_scene, extended_system, out / "full_run", profile), log=log)
    try:
        full_res = full.run()
    finally:
        full.runner.shutdown()
    # the full run's model on the extension's test views and area groups: view for view
    groups = ext.view_groups()
    full_metrics = ext.area_metrics(load_ply(out / "full_run" / "global.ply"), groups)
    doc = scalability_figures(ext_res["metrics"], full_metrics, ext_res["latency"], full_res["latency"])
    doc["work"] = work_figures(ext_res["latency"], full_res["latency"])
    views = per_view(ext_res["metrics"], full_metrics, groups)
    doc["new_area"]["per_view_difference"] = paired_difference(views, "new_area")
    doc["seam_views"]["per_view_difference"] = paired_difference(views, "seam")
    doc.update({"config": asdict(cfg), "seconds": time.perf_counter() - t_all, "profile": profile,
                "per_view": views,
                "runs": {k: str(out / k) for k in ("base_run", "extension", "full_run")},
                "seam": ext_res["latency"]["cloud"].get("seam")})
    plot_plans(json.loads((out / "base_run" / "plan.json").read_text()),
               json.loads((out / "extension" / "plan.json").read_text()), out / "plans.png")
    write_json(out / "scalability.json", doc)
    write_text_atomic(out / "scalability.md", "\n".join(report_lines(doc)) + "\n")
    log(f"scalability: old area {doc['old_area']['change_db']:+.2f} dB, new area {doc['new_area']['gap_db']:+.2f} dB "
        f"and seam {doc['seam_views']['gap_db']:+.2f} dB against the full run, latency "
        f"{100 * doc['latency']['ratio']:.0f} % of it; wrote {out / 'scalability.md'}")
    return doc


def run_for_paper(settings: ExperimentSettings, log: Log, runs: object = None) -> dict[str, Any]:
    """``experiment paper``'s scalability step, in ``OUT/scalability`` (the evidence of Table II's
    scalability column, ``columns.scalability_evidence``), at the quick or the default sizes as the
    paper runs; the paper's scene plays no part (the pair of surveys is synthetic). At any other
    scale it does not run (the column then says so)."""
    from dataclasses import replace

    sizes = {"quick": QUICK, "default": ScalabilityConfig()}.get(settings.scale.name)
    if sizes is None:
        log(f"scalability: not run at the custom scale {settings.scale.name!r} (only at quick and default)")
        return {"skipped": f"custom scale {settings.scale.name!r}"}
    from radiant.experiments.kept import keep, load_kept, stage_key

    # the paper's options that reach its runs reach these three too (the profile and the backend were
    # left at calibrate and auto whatever the paper was given)
    cfg = replace(sizes, seed=settings.seed, with_lpips=settings.with_lpips, num_threads=settings.num_threads,
                  profile=settings.profile, backend=settings.backend)
    d = Path(settings.out) / "scalability"
    key = stage_key(method="scalability", **{k: v for k, v in asdict(cfg).items() if k != "num_threads"})
    kept = load_kept(d, key)
    if kept is not None:
        log(f"scalability: reusing the finished experiment in {d}")
        return kept
    return keep(d, key, run_scalability(d, cfg, log))
