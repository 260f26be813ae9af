"""``radiant extend``: add a newly surveyed area to a finished run without retraining its regions (issue 14).

From a finished run (its ``plan.json`` and ``global.ply``), a scene holding the run's cameras plus
new ones, and a system file that adds edges: the new training cameras (in the scene, in no old
region) are planned with ARP + RTP among the *new* edges only; the new regions are that tiling
minus the old regions' union (the old regions keep their polygons and owners); the new devices
train and the new edges aggregate as in any run (the :class:`Pipeline` stages on a
:class:`LocalRunner`); the cloud then fuses the new edge models with the old global model by
:func:`radiant.aggregate.seam.fuse_at_seam`, which keeps the old Gaussians away from the seam
bit-identical. The cloud's step reads no image. The new run folder holds ``plan.json`` (old and
new regions, ``new`` flags), ``latency.json`` (the extension only), ``metrics.json`` (the whole
extended scene, with ``old_area``, ``new_area`` and ``seam`` beside ``overall``, and the old model's
``old_area`` score before the extension), ``global.ply`` and ``report.md``.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import shapely

from radiant._text import counted
from radiant.aggregate.regions import ground_height
from radiant.aggregate.retrain import AggregationPart
from radiant.aggregate.seam import fuse_at_seam, seam_margin
from radiant.data.scene import Scene
from radiant.gaussians import GaussianModel
from radiant.runtime.config import RunConfig
from radiant.runtime.evaluation import Evaluator, summarize
from radiant.runtime.extend_plan import ExtensionError, read_old_plan
from radiant.runtime.messages import CloudResult
from radiant.runtime.pipeline import FusionOutcome, Log, Pipeline, print_log, save_edge_models
from radiant.runtime.runner import LocalRunner
from radiant.runtime.settings import device_settings_changes, recorded_device_settings
from radiant.runtime.store import write_json


class ExtensionPipeline(Pipeline):
    """The pipeline over the new training cameras and the new edges only."""

    def __init__(self, config: RunConfig, run_dir: Path, log: Log = print_log) -> None:
        super().__init__(config, LocalRunner(), log)
        self.run_dir = Path(run_dir)
        self.old_plan, self.old_regions = read_old_plan(self.run_dir)
        if not (self.run_dir / "global.ply").is_file():  # the cloud's last step needs it: say so now
            raise ExtensionError(f"{self.run_dir}: no global.ply: not a finished run (the same radiant run "
                                 "command again finishes it)")
        from radiant.gaussians.ply import load_ply

        # read now, not at the seam: a damaged model is refused before the new devices train
        self.old_model = load_ply(self.run_dir / "global.ply")

    def prepare(self) -> None:
        from radiant.data import load_scene
        from radiant.data.images import ImageLoader
        from radiant.plan import check_system_capacity, load_system

        cfg = self.cfg
        self.scene = load_scene(cfg.scene)
        full = load_system(cfg.system)
        old_cams = {c for r in self.old_plan["regions"] for c in r["cameras"]}
        missing = sorted(old_cams - set(self.scene.names))
        if missing:
            raise ExtensionError(f"{cfg.scene}: lacks cameras of the old run ({missing[:3]}...): not its extension")
        self.check_old_cameras(old_cams)
        self.check_old_test_views()
        new_edges = tuple(e for e in full.edges if e.name not in self.old_regions)
        if not new_edges:
            raise ExtensionError(f"{full.source}: adds no edge to the old plan's ({sorted(self.old_regions)}); "
                                 "an extension needs new edges for the new area")
        old_devices = {d["device"] for r in self.old_plan["regions"] for d in r.get("devices", [])}
        reused = sorted(d.name for e in new_edges for d in e.devices if d.name in old_devices)
        if reused:
            raise ExtensionError(f"{full.source}: new edges name devices of the old plan ({', '.join(reused)}); "
                                 "a device trains for one edge: give the new ones their own names")
        self.full_system = full
        self.system = replace(full, edges=new_edges)
        self.loader = ImageLoader(self.scene, cfg.downscale)  # the experimenter's: test views only
        self.up = np.asarray(self.scene.up, dtype=np.float64)
        self.old_train_names = sorted(old_cams)
        self.train_names = [c.name for c in self.scene.train_cameras if c.name not in old_cams]
        if not self.train_names:
            raise ExtensionError(f"{cfg.scene}: no new training cameras beyond those of {self.run_dir / 'plan.json'}")
        self.note_device_settings()
        self.check_inputs()
        self.train_xy = self.scene.ground_xy(self.scene.select(self.train_names))
        old_union = shapely.union_all(list(self.old_regions.values()))
        inside = shapely.contains_xy(old_union, self.train_xy[:, 0], self.train_xy[:, 1])
        if inside.any():
            raise ExtensionError(f"{cfg.scene}: {int(inside.sum())} new camera(s) stand inside the old regions "
                                 f"(e.g. {self.train_names[int(np.argmax(inside))]}); survey new ground")
        self.old_union = old_union
        check_system_capacity(self.system, len(self.train_names), memory_caps=False)  # as radiant run's
        t_cal = time.perf_counter()
        self.system, self.profile_choice = self.calibrate(self.system)
        self.timings["calibrate_s"] = time.perf_counter() - t_cal
        check_system_capacity(self.system, len(self.train_names))
        self.device_specs = {d.name: (e.name, d) for e in self.system.edges for d in e.devices}

    def note_device_settings(self) -> None:
        """Say so when the new devices train otherwise than the base run's did (its latency.json's
        ``device_training``): the extension goes on as asked, but its new area is then trained unlike
        the old (``radiant run``'s default steps per image changed from 100 to 220 in session 20)."""
        path = self.run_dir / "latency.json"
        old = recorded_device_settings(path)
        differ = device_settings_changes(old, self.settings.device_settings()) if old is not None else []
        if differ:
            self.log(f"extend: the new devices train otherwise than the base run's ({', '.join(differ)}; {path}); "
                     "give the base run's options to train the new area as the old")

    def check_old_cameras(self, old_cams: set[str]) -> None:
        """The extension scene's old cameras are the old run's: each stands in the region that held it
        (the old plan's ground frame), and, where the old run's scene is still there, where it stood
        in it. Names alone matched a survey of another world, whose "old" cameras then scored the
        old model against other images."""
        cfg = self.cfg
        names = sorted(old_cams)
        xy = self.scene.ground_xy(self.scene.select(names))
        where = dict(zip(names, xy, strict=True))
        b = self.old_plan.get("bounds") or [0.0, 0.0, 1.0, 1.0]
        diagonal = float(np.hypot(b[2] - b[0], b[3] - b[1]))
        tol = 0.01 * diagonal  # a region's border, drawn on ARP's grid, may pass by a camera
        for r in self.old_plan["regions"]:
            region = self.old_regions[r["edge"]].buffer(tol)
            pts = np.array([where[c] for c in r["cameras"]]).reshape(-1, 2)
            outside = ~shapely.contains_xy(region, pts[:, 0], pts[:, 1])
            if outside.any():
                name = r["cameras"][int(np.argmax(outside))]
                raise ExtensionError(f"{cfg.scene}: camera {name} of the old run stands outside the region "
                                     f"{r['edge']} that held it ({int(outside.sum())} such): not an extension of "
                                     f"the scene of {self.run_dir}")
        base = self.old_scene()
        if base is not None and set(names) <= set(base.names):
            moved = np.linalg.norm(base.ground_xy(base.select(names)) - xy, axis=1)
            if moved.max() > 1e-3 * diagonal:  # (the same cameras: equal up to rounding)
                name = names[int(np.argmax(moved))]
                raise ExtensionError(f"{cfg.scene}: camera {name} of the old run stands {moved.max():.3g} "
                                     f"from where it stood in the old run's scene {base.root}: not its extension")

    def old_scene(self) -> Scene | None:
        """The old run's scene (its plan's ``scene``), read once, where it is still on disk, readable
        and another folder than the extension's; None otherwise (nothing to compare with)."""
        if not hasattr(self, "_old_scene"):
            from radiant.data import load_scene

            path = self.old_plan.get("scene")
            self._old_scene: Scene | None = None
            if path and Path(path).is_dir() and Path(path).resolve() != Path(self.cfg.scene).resolve():
                try:
                    self._old_scene = load_scene(path)
                except ValueError:
                    pass  # the old scene changed since the run; the regions' check still holds
        return self._old_scene

    def check_old_test_views(self) -> None:
        """The old run's test views (its metrics.json) are in the extension scene, still held out,
        and, where the old run's scene is still there, show the same images: the old area's
        "before" and "after" are scored on them, and another image under the same name would
        report the old model worse (or better) than its run measured it, without a word. (The old
        training images are not read: the old model is kept, and the cloud touches no image.)"""
        from radiant.data.images import ImageLoader

        path = self.run_dir / "metrics.json"
        try:
            views = json.loads(path.read_text())["views"]
            names = sorted({str(v["name"]) for v in views})
        except (OSError, ValueError, KeyError, TypeError) as e:
            self.log(f"extend: the old run's test views not checked ({path}: {type(e).__name__})")
            return
        cfg = self.cfg
        missing = sorted(set(names) - set(self.scene.names))
        if missing:
            raise ExtensionError(f"{cfg.scene}: lacks {counted(len(missing), 'test view')} of the old run "
                                 f"({', '.join(missing[:3])}; {path}): not its extension")
        trained = sorted(set(names) & {c.name for c in self.scene.train_cameras})
        if trained:
            raise ExtensionError(f"{cfg.scene}: {counted(len(trained), 'test view')} of the old run "
                                 f"({', '.join(trained[:3])}) {'is a training view' if len(trained) == 1 else 'are training views'} "
                                 "here: an extension keeps the old run's split")
        old_scene = self.old_scene()
        if old_scene is None:
            return
        base, here = ImageLoader(old_scene), ImageLoader(self.scene)
        for name in names:
            try:
                same = np.array_equal(base.load(name), here.load(name))
            except (OSError, ValueError):
                continue  # an image the old scene no longer has (the new one's is read as usual)
            if not same:
                raise ExtensionError(f"{cfg.scene}: image {name} (a test view of the old run) differs from the "
                                     f"old run's scene {old_scene.root}: the old area would be scored against other "
                                     "images")

    def clip_new_regions(self) -> None:
        """New regions = the new tiling minus the old union (every new camera stays covered)."""
        rp = self.region_plan
        clipped = tuple(shapely.difference(g, self.old_union) for g in rp.regions)
        for m, g in enumerate(clipped):
            ids = np.flatnonzero(rp.labels == m)
            if len(ids) and not shapely.intersects_xy(g, self.train_xy[ids, 0], self.train_xy[ids, 1]).all():
                raise ExtensionError(f"region of {rp.edge_names[m]}: a new camera fell outside it after clipping")
        self.region_plan = replace(rp, regions=clipped)
        self.plan_obj.regions = list(clipped)
        self.plan_json = self.plan_obj.to_json(self.train_names)

    def fuse_new_edges(self) -> FusionOutcome:
        """Devices -> new edges -> the cloud's inbox (the usual transport), then the seam fusion."""
        r = self.runner
        dev = self.train_devices()
        edge_handles = {}
        for e in self.system.edges:
            for d in e.devices:
                r.call(e.name, "receive", r.send(d.name, e.name, dev[d.name]))
            edge_handles[e.name] = r.call(e.name, "fuse")
            r.call("cloud", "receive", r.send(e.name, "cloud", edge_handles[e.name]))
        for name, h in {**dev, **edge_handles}.items():
            if (err := r.error(h)) is not None:
                raise RuntimeError(f"{name} failed: {err}")
        r.flush()
        devices = {n: r.delivered(n, self.device_specs[n][0]) for n in dev}
        edges = {e.name: r.delivered(e.name, "cloud") for e in self.system.edges}
        cloud = self.seam_fusion([edges[e.name] for e in self.system.edges])  # type: ignore[misc]
        return FusionOutcome(edges, cloud, self.transport, devices)  # type: ignore[arg-type]

    def seam_fusion(self, edge_results: list) -> CloudResult:
        """The cloud's step: the old global model, the new edge models, cameras only (no image)."""
        t0, cpu0 = time.perf_counter(), time.process_time()
        new_union = shapely.union_all(list(self.region_plan.regions))
        height = ground_height(self.scene.points, self.up)
        self.reach = self.footprint_reach()
        new_cams = [c for res in edge_results for c in res.cameras]
        self.margin = seam_margin(new_cams, new_union, self.up, height, self.reach)
        self.zone = new_union.buffer(self.margin)
        old_cams = self.scene.select(self.old_train_names)
        parts = [AggregationPart(res.edge, res.model, res.cameras) for res in edge_results]
        s = self.settings
        # the seam retrains on all its views, the new area's inner ones too, not only those over the
        # overlap: those alone let the new Gaussians they see drift from what the new interior views
        # need (session 20: new-area views +0.29 / +0.44 dB, seam +0.15 / +0.18, old area the same,
        # on two default-size runs). And it retrains the plain concatenation of the old seam Gaussians
        # and the new models, without ownership dropping either side's first: +0.20 / +0.23 dB on the
        # seam views, the new area within 0.04 dB, for 8 % more Gaussians (session 21; docs/hierarchy.md)
        seam_config = replace(s.aggregation(s.cloud_epochs(), tier="cloud"), retrain="all", ownership="none")
        self.fusion = fuse_at_seam(self.old_model, old_cams, parts, self.zone, self.up, height, self.reach,
                                   seam_config)
        f = self.fusion
        self.log(f"cloud seam fusion: margin {self.margin:.1f}, {f.kept} old Gaussians kept as they are, "
                 f"{f.retrained_old} old + {f.new_in - f.dropped_new} new retrained on {f.old_views} old and "
                 f"{f.new_views} new synthetic views ({f.dropped_new} new ones outside the seam zone dropped), "
                 f"{f.pruned} removed (ownership and compaction, or pruning)")
        return CloudResult(f.model, time.perf_counter() - t0, "seam", cpu_s=time.process_time() - cpu0,
                           gaussians_in=f.kept + f.retrained_old + f.new_in, pruned=f.pruned,
                           parts=len(edge_results))

    def footprint_reach(self) -> float:
        c = self.scene.centers()
        h = ground_height(self.scene.points, self.up)
        return float(4.0 * max(np.max(np.abs((c @ self.up) - h)), 1.0))

    def area_metrics(self, model: GaussianModel, with_groups: dict[str, list[str]] | None = None) -> dict:
        """The evaluator's metrics plus ``old_area``, ``new_area`` and ``seam`` (see :meth:`view_groups`)."""
        metrics = self.evaluate(model)
        groups = with_groups or self.view_groups()
        by_name = {v["name"]: v for v in metrics["views"]}
        for key, names in groups.items():
            metrics[key] = summarize([by_name[n] for n in names], metrics.get("lpips_reason"))
        return metrics

    def view_groups(self) -> dict[str, list[str]]:
        """Test views by area: ``seam`` when the footprint meets both an old and a new region,
        else ``old_area`` / ``new_area`` by the region holding the footprint centre."""
        ev = self.evaluator()
        old = set(self.old_regions)
        groups: dict[str, list[str]] = {"old_area": [], "new_area": [], "seam": []}
        for name, cls in ev.classes.items():
            touches = set(cls["touches"])
            if touches & old and touches - old:
                groups["seam"].append(name)
            else:
                groups["old_area" if cls["region"] in old else "new_area"].append(name)
        return groups

    def evaluator(self) -> Evaluator:  # over old and new regions
        if not hasattr(self, "_evaluator"):
            test = self.scene.test_cameras
            if not test:
                raise ExtensionError(f"{self.cfg.scene}: the scene has no test views to evaluate on")
            names = [c.name for c in test]
            regions = {**self.old_regions, **dict(zip(self.region_plan.edge_names, self.region_plan.regions,
                                                      strict=True))}
            self._evaluator = Evaluator([self.loader.camera(n) for n in names], [self.loader.load(n) for n in names],
                                        regions, self.up, self.scene.points,
                                        background=self.settings.background(),
                                        backend=self.cfg.backend, with_lpips=self.cfg.with_lpips)
        return self._evaluator

    def combined_plan(self) -> dict:
        old = [{**r, "new": False} for r in self.old_plan["regions"]]
        new = [{**r, "new": True} for r in self.plan_json["regions"]]
        return {**self.plan_json, "regions": old + new, "scene": str(Path(self.cfg.scene).resolve()),
                "extension": {"base_run": str(self.run_dir.resolve()), "base_plan_planner": self.old_plan.get("planner"),
                              "new_edges": [e.name for e in self.system.edges],
                              "unused_edges": [e.name for e in self.full_system.edges
                                               if e.name not in self.old_regions and e not in self.system.edges],
                              "seam_margin": self.margin, "seam_zone_area": float(self.zone.area),
                              "kept_gaussians": self.fusion.kept, "retrained_old_gaussians": self.fusion.retrained_old}}

    def run(self) -> dict:
        from radiant.gaussians.ply import save_ply

        out = Path(self.cfg.out)
        t_start = time.perf_counter()
        try:
            self.setup()  # checks the run, scene and system before anything is written
            out.mkdir(parents=True, exist_ok=True)
            self.plan()
            self.clip_new_regions()
            t0 = time.perf_counter()
            outcome = self.fuse_new_edges()
            self.timings["devices_and_fusion_s"] = time.perf_counter() - t0
        except BaseException:
            self.runner.cancel_all()
            raise
        write_json(out / "plan.json", self.combined_plan())
        save_ply(outcome.model, out / "global.ply")
        save_edge_models(outcome, out)  # the new edges' (the old ones' are in the base run)
        t0 = time.perf_counter()
        groups = self.view_groups()
        metrics = self.area_metrics(outcome.model, groups)
        before = self.area_metrics(self.old_model, groups)
        metrics["before_extension"] = {k: before[k] for k in ("overall", "old_area", "new_area", "seam")}
        metrics["area_definition"] = ("seam: a test view whose ground footprint meets an old and a new region; "
                                      "old_area / new_area: the others, by the region holding the footprint centre")
        self.timings["evaluate_s"] = time.perf_counter() - t0
        write_json(out / "metrics.json", metrics)
        self.timings["total_s"] = time.perf_counter() - t_start
        latency = self.latency(outcome)
        latency["cloud"]["seam"] = {"margin": self.margin, "kept": self.fusion.kept,
                                    "retrained_old": self.fusion.retrained_old, "new": self.fusion.new_in,
                                    "old_views": self.fusion.old_views, "new_views": self.fusion.new_views,
                                    "render_s": self.fusion.render_s, "retrain_s": self.fusion.retrain_s,
                                    "dropped_new": self.fusion.dropped_new,
                                    "aggregation": "paper" if not self.fusion.details else "owned",
                                    "fusion": self.fusion.details}
        write_json(out / "latency.json", latency)
        write_extension_report(out, self, metrics, latency)
        self.log(f"extension: old area {fmt(before['old_area']['psnr'])} -> {fmt(metrics['old_area']['psnr'])} dB, "
                 f"new area {fmt(metrics['new_area']['psnr'])} dB, seam {fmt(metrics['seam']['psnr'])} dB; "
                 f"emulated end-to-end {latency['end_to_end']['emulated_s']:.1f} s; wrote {out}")
        return {"metrics": metrics, "latency": latency}


def fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def write_extension_report(out: Path, p: ExtensionPipeline, metrics: dict, latency: dict) -> None:
    from radiant._atomic import write_text_atomic

    b = metrics["before_extension"]
    rows = [f"| {k} | {fmt(b[k]['psnr'])} | {fmt(metrics[k]['psnr'])} | {metrics[k]['n_views']} |"
            for k in ("overall", "old_area", "new_area", "seam")]
    lines = [
        "# Radiant extension", "",
        f"Base run `{p.run_dir}`, scene `{p.cfg.scene}`, system `{p.full_system.source}`.", "",
        f"Old regions: {', '.join(sorted(p.old_regions))} (kept). New regions: "
        f"{', '.join(p.region_plan.edge_names)} over {len(p.train_names)} new training cameras.", "",
        f"Seam margin {p.margin:.2f} (how far the new views' footprints reach past the new regions); "
        f"{p.fusion.kept} old Gaussians kept bit-identical, {p.fusion.retrained_old} old and "
        f"{p.fusion.new_in - p.fusion.dropped_new} new retrained on {p.fusion.old_views} old and {p.fusion.new_views} "
        f"new synthetic views ({p.fusion.dropped_new} new ones outside the seam zone dropped).", "",
        "| test views | PSNR before | PSNR after | views |", "|---|---|---|---|", *rows, "",
        f"Emulated end-to-end latency of the extension: {latency['end_to_end']['emulated_s']:.1f} s.", "",
    ]
    write_text_atomic(out / "report.md", "\n".join(lines))
