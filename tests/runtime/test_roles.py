"""Roles: privacy by construction, synthetic views from the right model and camera, empty devices."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest
import shapely
import torch

from radiant.aggregate.retrain import (
    AggregateConfig,
    AggregationPart,
    aggregate_models,
    render_synthetic_views,
)
from radiant.data.camera import Camera
from radiant.gaussians import GaussianModel
from radiant.runtime.messages import DeviceResult, DeviceTask, RegionAssignment
from radiant.runtime.roles import Cloud, CloudConfig, Device, DeviceConfig, Edge, EdgeConfig, RoleFailure


def nadir(name: str, x: float, y: float, h: float = 10.0, w: int = 24, hh: int = 18) -> Camera:
    R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    V = np.eye(4)
    V[:3, :3] = R
    V[:3, 3] = -R @ np.array([x, y, h])
    return Camera(name, np.array([[20.0, 0, w / 2], [0, 20.0, hh / 2], [0, 0, 1]]), V, w, hh)


def blob(cx: float, rgb: tuple[float, float, float], n: int = 60, seed: int = 0) -> GaussianModel:
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(cx - 3, cx + 3, n), rng.uniform(-3, 3, n), np.zeros(n)].astype(np.float32)
    m = GaussianModel.from_points(pts, np.tile(np.array(rgb, np.float32), (n, 1)), sh_degree=1)
    m.opacities[:] = 3.0
    m.scales[:] = np.log(0.8)
    return m


def test_synthetic_views_come_from_the_right_model_and_camera() -> None:
    from radiant.train import render_views

    red, green = blob(-5, (1.0, 0.0, 0.0)), blob(5, (0.0, 1.0, 0.0), seed=1)
    ca = (nadir("a0", -5, 0), nadir("a1", -4, 1))
    cb = (nadir("b0", 5, 0),)
    views = render_synthetic_views([AggregationPart("A", red, ca), AggregationPart("B", green, cb)])
    assert [c.name for c in views.cameras] == ["a0", "a1", "b0"]
    assert views.source == ["A", "A", "B"]
    for cam, img, src in zip(views.cameras, views.images, views.source, strict=True):
        model = red if src == "A" else green
        expect = render_views(model, [cam])[0]
        assert torch.allclose(img, expect)
        # rendered by its own part alone: the other colour is absent
        other = 1 if src == "A" else 0
        assert float(img[..., other].max()) < 1e-6
        assert float(img.mean()) > 0.05


def test_aggregation_retrains_the_concatenation_and_prunes() -> None:
    red, green = blob(-5, (1.0, 0.0, 0.0)), blob(5, (0.0, 1.0, 0.0), seed=1)
    parts = [AggregationPart("A", red, (nadir("a0", -5, 0), nadir("a1", -3, 0))),
             AggregationPart("B", green, (nadir("b0", 5, 0),))]
    zero = aggregate_models(parts, AggregateConfig(epochs=0))
    assert len(zero.model) == len(red) + len(green) and zero.steps == 0
    res = aggregate_models(parts, AggregateConfig(epochs=2, backend="native"))
    assert res.steps == 2 * 3 and res.n_views == 3
    assert len(res.model) == res.gaussians_in - res.pruned
    assert not torch.equal(res.model.sh0[: len(red)], red.sh0)  # it was optimised
    frozen = aggregate_models(parts, AggregateConfig(epochs=1, optimise="appearance", prune_opacity=0.0))
    assert torch.equal(frozen.model.means, zero.model.means)  # appearance-only leaves geometry alone


def test_edge_and_cloud_have_no_image_access_at_all() -> None:
    for cfg in (EdgeConfig, CloudConfig):
        assert not any("image" in f.name or "loader" in f.name for f in dataclasses.fields(cfg)), cfg
    for cls in (Edge, Cloud):
        assert not any("image" in p for p in inspect.signature(cls.__init__).parameters), cls


def test_no_role_assigns_another_roles_attributes() -> None:
    """Roles meet only through constructors and messages: no code outside a role sets its state."""
    import ast
    from pathlib import Path

    import radiant.runtime as rt

    private_state = {"_results", "_assignment", "_plan", "assignment", "results", "region_plan", "edge_plan"}
    paths = sorted(Path(rt.__file__).parent.rglob("*.py"))
    assert any(p.parent.name == "roles" for p in paths)  # (the roles' own modules are checked too)
    for path in paths:
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Assign | ast.AnnAssign | ast.AugAssign):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                for t in targets:
                    if isinstance(t, ast.Attribute) and t.attr in private_state:
                        owner = t.value
                        assert isinstance(owner, ast.Name) and owner.id == "self", f"{path.name}:{node.lineno}"


def test_a_device_opens_only_its_own_images_and_names_what_is_missing(tmp_path) -> None:
    from radiant.runtime.roles import RoleFailure
    from radiant.train import TrainConfig

    (tmp_path / "a.png").write_bytes(b"")
    dev = Device(DeviceConfig("d0", "e0", tmp_path, TrainConfig(iters=10)))
    with pytest.raises(RoleFailure, match=r"device d0 .*missing under .*b\.png"):
        dev.run(DeviceTask("d0", "e0", (nadir("a.png", 0, 0), nadir("b.png", 1, 0))))
    with pytest.raises(RoleFailure, match="task of device d1"):
        dev.run(DeviceTask("d1", "e0", (nadir("a.png", 0, 0),)))


def assignment(names: tuple[str, ...]) -> RegionAssignment:
    cams = tuple(nadir(n, -5 + 10 * i, 0) for i, n in enumerate(names))
    return RegionAssignment("ea", shapely.box(-20, -20, 20, 20), cams, np.array([[c.center[0], 0.0] for c in cams]))


def test_edge_fusion_with_an_empty_device_model_and_after_a_restart(tmp_path, tiny_system) -> None:
    from radiant.plan import load_system

    system = load_system(tiny_system)
    spec = system.edges[0]
    up = (0.0, 0.0, 1.0)
    cfg = EdgeConfig(spec, up, fusion="aggregate", aggregation=AggregateConfig(epochs=1), workdir=tmp_path / "ea")
    edge = Edge(cfg)
    split = edge.assign(assignment(("a0", "a1")))
    assert {t.device for t in split.tasks} == {"ea-d0", "ea-d1"}
    red = blob(-5, (1.0, 0.0, 0.0))
    edge.receive(DeviceResult("ea-d0", "ea", red, (nadir("a0", -5, 0),), 1.0, 2.0))
    edge.receive(DeviceResult("ea-d1", "ea", GaussianModel.empty(1), (nadir("a1", 5, 0),), 1.0, 0.0,
                              message="device ea-d1: empty model: no points"))
    out = edge.fuse()
    assert len(out.model) > 0 and "ea-d1" in out.message and out.parts == 2
    assert [c.name for c in out.cameras] == ["a0"]  # the empty device's cameras teach nothing
    # a restarted edge (a fresh object with the same config) fuses again from what it kept
    again = Edge(cfg).fuse()
    assert again.parts == 2 and len(again.model) == len(out.model)
    # merge too
    merged = Edge(dataclasses.replace(cfg, fusion="merge")).fuse()
    assert 0 < len(merged.model) <= len(red) and merged.mode == "merge"
    # a model of its own device sent as another edge's, and one of a device it does not have: each refused
    with pytest.raises(RoleFailure, match=r"^edge ea: received the model of device ea-d0 of edge eb$"):
        edge.receive(DeviceResult("ea-d0", "eb", red, (), 0.0, 0.0))
    with pytest.raises(RoleFailure, match=r"^edge ea: received the model of device x of edge ea$"):
        edge.receive(DeviceResult("x", "ea", red, (), 0.0, 0.0))
    with pytest.raises(RoleFailure, match="no device results"):
        Edge(dataclasses.replace(cfg, workdir=None)).fuse()


def test_fusion_roles_warm_their_software_before_models_arrive_and_a_merge_needs_none(
        tiny_system, monkeypatch: pytest.MonkeyPatch) -> None:
    """An edge or cloud actor is a fresh process: it runs the trainer once (``radiant.train.warmup``,
    tested on its own) on its aggregation's threads before its first fusion, as a device does."""
    import radiant.train.warmup as warmup
    from radiant.plan import load_system
    from radiant.render import get_num_threads, set_num_threads
    from radiant.train import set_threads

    calls: list[int | None] = []
    monkeypatch.setattr(warmup, "warm_up", lambda threads=None, **kw: calls.append(threads) or 0.0)
    system = load_system(tiny_system)
    up = (0.0, 0.0, 1.0)
    agg = AggregateConfig(epochs=1, num_threads=1)
    kernel_threads, torch_threads = get_num_threads(), torch.get_num_threads()
    try:
        Edge(EdgeConfig(system.edges[0], up, fusion="aggregate", aggregation=agg)).prepare()
        assert calls == [1] and get_num_threads() == 1
        Cloud(CloudConfig(system, up, fusion="aggregate", aggregation=agg)).prepare()
        assert calls == [1, 1]
    finally:
        set_threads(torch_threads)
        set_num_threads(kernel_threads)
    Edge(EdgeConfig(system.edges[0], up, fusion="merge", aggregation=agg)).prepare()
    Cloud(CloudConfig(system, up, fusion="merge-footprint", aggregation=agg)).prepare()
    assert calls == [1, 1]  # nothing to warm for a merge


def test_a_device_restarted_before_its_first_checkpoint_reports_its_kept_sfm(tmp_path) -> None:
    """An attempt killed after its SfM but before a checkpoint leaves the initialisation kept and no
    checkpoint: the next attempt reads the SfM back (not run again) and reports it as it was, its CPU
    time counted once (it reported the read, ~0 s, as the device's whole initialisation)."""
    import time as _time

    from PIL import Image

    from radiant.sfm.result import InitResult
    from radiant.train import TrainConfig

    cams = (nadir("a.png", -1, 0), nadir("b.png", 1, 0))
    rng = np.random.default_rng(0)
    for c in cams:
        Image.fromarray(rng.integers(0, 255, (c.height, c.width, 3), dtype=np.uint8)).save(tmp_path / c.name)
    calls: list[int] = []

    def sfm(cameras, images, **kw):  # type: ignore[no-untyped-def]
        calls.append(1)
        t0 = _time.process_time()
        while _time.process_time() - t0 < 0.3:  # CPU time a real SfM would take
            pass
        pts = rng.uniform(-2, 2, (40, 3)).astype(np.float32)
        pts[:, 2] = 0.0
        return InitResult(points=pts, colors=np.full((40, 3), 128, np.uint8), seconds=0.3, method="sfm",
                          message="ok", n_images=2, n_verified_pairs=1)

    cfg = DeviceConfig("d0", "e0", tmp_path, TrainConfig(iters=5, densify=False, num_threads=1),
                       workdir=tmp_path / "work")
    task = DeviceTask("d0", "e0", cams)
    first = Device(cfg, initializer=sfm).run(task)
    (tmp_path / "work" / "result.rdnt").unlink()  # as if it had died before finishing, with no checkpoint
    dev = Device(cfg, initializer=sfm)
    again = dev.run(task)
    assert calls == [1] and again.resumed_from_step == 0
    # the SfM call's wall time as kept (about its 0.3 s of CPU; the first attempt's stage also paid the
    # SfM module's first import, which a prepared device has paid before its task)
    from radiant.runtime import store

    kept = store.kept_init(next((tmp_path / "work").glob("init-*.npz")))
    assert kept is not None and again.init_s == kept.seconds and 0.2 < kept.seconds <= first.init_s
    assert again.init_method == "sfm" and again.n_points == 40
    assert again.n_verified_pairs == 1
    assert again.cpu_s >= 0.3  # the kept SfM's CPU time, counted in
    assert any("reused its kept initialisation" in m for m in dev.log)


def test_a_device_training_again_is_not_read_as_finished_by_an_earlier_result(tmp_path) -> None:
    """A rerun with other settings leaves the earlier run's result.rdnt (another key) until it finishes:
    the device says at once that it trains, so the driver's progress does not count it finished (its
    thread stopped when every device was still in its SfM)."""
    from PIL import Image

    from radiant.runtime.progress import finished_devices
    from radiant.sfm.result import InitResult
    from radiant.train import TrainConfig

    cams = (nadir("a.png", -1, 0), nadir("b.png", 1, 0))
    rng = np.random.default_rng(1)
    for c in cams:
        Image.fromarray(rng.integers(0, 255, (c.height, c.width, 3), dtype=np.uint8)).save(tmp_path / c.name)
    work = tmp_path / "work"
    seen: list[set[str]] = []

    def sfm(cameras, images, **kw):  # type: ignore[no-untyped-def]
        seen.append(finished_devices({"d0": work}))  # what the driver sees while the device is in its SfM
        pts = rng.uniform(-2, 2, (30, 3)).astype(np.float32)
        pts[:, 2] = 0.0
        return InitResult(points=pts, colors=np.full((30, 3), 128, np.uint8), seconds=0.0, method="sfm",
                          message="ok", n_images=2)

    task = DeviceTask("d0", "e0", cams)
    first = DeviceConfig("d0", "e0", tmp_path, TrainConfig(iters=4, densify=False, num_threads=1), workdir=work)
    Device(first, initializer=sfm).run(task)
    assert finished_devices({"d0": work}) == {"d0"}
    other = dataclasses.replace(first, train=TrainConfig(iters=6, densify=False, num_threads=1))  # another key
    Device(other, initializer=sfm).run(task)
    assert seen == [set(), set()]  # training, both times: not finished
    assert finished_devices({"d0": work}) == {"d0"}
