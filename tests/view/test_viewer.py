"""``radiant view``: the server serves viser's client over loopback, and the scene it sends a browser
holds the model's splats, one frustum per scene camera and the plan's regions.

The scene is read the way the browser gets it: a websocket client receives the server's messages
(viser's wire format: two little-endian sizes, zstd-compressed msgpack, then the raw arrays).
"""

from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import viser
import zstandard
from websockets.sync.client import connect

from radiant.cli import main
from radiant.data import load_scene
from radiant.gaussians import GaussianModel, load_ply, save_ply
from radiant.plan import make_plan, parse_system
from radiant.view import GLOBAL_MODEL, ViewerError, check_port, load_view_content, start_viewer

SYSTEM = {
    "arp": {"step": "auto", "threshold": 0.05, "max_iterations": 50},
    "cloud": {"fusion": "aggregate", "epochs": 1, "aggregate_s": [1.0, 0.1]},
    "classes": {"fast": {"train_s": [5.0, 1.0], "init_s": [1.0, 0.1], "model_bytes": [1.0e5, 1.0e4]}},
    "edges": [
        {"name": "ea", "position_frac": [0.25, 0.5], "uplink": 1.0e6, "aggregate_s": [1.0, 0.2],
         "devices": [{"name": "ea-d0", "class": "fast", "uplink": 5.0e5},
                     {"name": "ea-d1", "class": "fast", "uplink": 5.0e5}]},
        {"name": "eb", "position_frac": [0.75, 0.5], "uplink": 1.0e6, "aggregate_s": [1.0, 0.2],
         "devices": [{"name": "eb-d0", "class": "fast", "uplink": 5.0e5}]},
    ],
}
MODEL_SIZES = {GLOBAL_MODEL: 300, "ea": 170, "eb": 130}


def _model(n: int, seed: int) -> GaussianModel:
    rng = np.random.default_rng(seed)
    return GaussianModel.from_points(rng.uniform(-20, 20, (n, 3)), rng.uniform(0, 1, (n, 3)), sh_degree=1)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run folder as ``radiant run`` writes it: plan.json (with the scene), global.ply, edge_models/."""
    from radiant.data.synth import make_synthetic_scene

    root = tmp_path_factory.mktemp("view")
    scene_dir = make_synthetic_scene(root / "scene", seed=2, cameras=16, width=32, height=24, points=400,
                                     supersample=1)
    scene = load_scene(scene_dir)
    train = scene.train_cameras
    plan = make_plan(scene.ground_xy(train), parse_system(SYSTEM, "<test>"), "radiant")
    doc = plan.to_json([c.name for c in train])
    doc["scene"] = str(scene_dir.resolve())
    run = root / "run"
    (run / "edge_models").mkdir(parents=True)
    (run / "plan.json").write_text(json.dumps(doc))
    save_ply(_model(MODEL_SIZES[GLOBAL_MODEL], 0), run / "global.ply")
    for seed, edge in enumerate(("ea", "eb"), start=1):
        save_ply(_model(MODEL_SIZES[edge], seed), run / "edge_models" / f"{edge}.ply")
    return run


@dataclass
class ServedScene:
    """What the server sent one client, up to the end of its scene replay."""

    messages: list[dict[str, Any]] = field(default_factory=list)
    buffers: list[bytes] = field(default_factory=list)

    def of_type(self, kind: str) -> list[dict[str, Any]]:
        return [m for m in self.messages if m["type"] == kind]

    def array(self, placeholder: dict[str, Any]) -> np.ndarray:
        return np.frombuffer(self.buffers[placeholder["__binary_index"]], dtype=np.dtype(placeholder["dtype"]))


def fetch_scene(port: int, timeout: float = 30.0) -> ServedScene:
    out = ServedScene()
    deadline = time.monotonic() + timeout
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
                 max_size=None) as ws:
        while time.monotonic() < deadline:
            raw = ws.recv(timeout=deadline - time.monotonic())
            assert isinstance(raw, bytes)
            size, packed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
            doc = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(raw[16:16 + packed],
                                                                                max_output_size=size))
            offset = 16 + packed
            base = len(out.buffers)
            for n in doc["binaryBufferLengths"]:
                offset += -offset % 8  # each buffer starts 8-byte aligned
                out.buffers.append(raw[offset:offset + n])
                offset += n
            for m in doc["messages"]:
                _rebase(m, base)
                out.messages.append(m)
            if any(m["type"] == "ReplayDoneMessage" for m in doc["messages"]):
                return out
    raise AssertionError("the server never finished sending its scene")


def _rebase(obj: Any, base: int) -> None:
    """Buffer indices count from each frame's first buffer; make them index ServedScene.buffers."""
    if isinstance(obj, dict):
        if "__binary_index" in obj and "dtype" in obj:
            obj["__binary_index"] += base
        for v in obj.values():
            _rebase(v, base)
    elif isinstance(obj, list):
        for v in obj:
            _rebase(v, base)


def _splat_centres(served: ServedScene) -> np.ndarray:
    (splats,) = served.of_type("GaussianSplatsMessage")
    # viser's splat record: 8 uint32 per Gaussian, the first three the centre as float32
    return served.array(splats["props"]["buffer"]).reshape(-1, 8)[:, :3].copy().view(np.float32)


def test_viewer_serves_client_and_scene(run_dir: Path) -> None:
    content = load_view_content(run_dir)
    assert list(content.models) == [GLOBAL_MODEL, "ea", "eb"]
    scene = load_scene(content.scene)  # type: ignore[arg-type]
    plan = json.loads((run_dir / "plan.json").read_text())
    viewer = start_viewer(content, host="127.0.0.1", port=0, log=lambda _: None)
    try:
        # the page: viser's client from its wheel, one self-contained file that loads nothing from the internet
        with urllib.request.urlopen(viewer.url, timeout=30) as resp:
            assert resp.status == 200
            page = resp.read().decode()
        assert "<html" in page.lower() and "<script" in page and len(page) > 100_000
        assert not re.search(r'(src|href)="(https?:)?//', page)

        served = fetch_scene(viewer.port)
        centres = _splat_centres(served)
        np.testing.assert_array_equal(centres, load_ply(run_dir / "global.ply").means.numpy())

        frustums = served.of_type("CameraFrustumMessage")
        assert len(frustums) == len(scene.cameras)
        # trained cameras take their device's colour, held-out ones grey: one colour per device + grey
        n_devices = sum(len(r["devices"]) for r in plan["regions"])
        colours = Counter(tuple(f["props"]["color"]) for f in frustums)
        assert len(colours) == n_devices + (1 if scene.test_cameras else 0)
        assert sorted(colours.values()) == sorted(
            [len(d["cameras"]) for r in plan["regions"] for d in r["devices"]]
            + ([len(scene.test_cameras)] if scene.test_cameras else []))
        regions = [m for m in served.of_type("LineSegmentsMessage") if m["name"].startswith("/regions/")]
        assert sorted(m["name"] for m in regions) == sorted(f"/regions/{r['edge']}" for r in plan["regions"])

        # the switch: an edge's model replaces the global one
        viewer.show_model("ea")
        np.testing.assert_array_equal(_splat_centres(fetch_scene(viewer.port)),
                                      load_ply(run_dir / "edge_models" / "ea.ply").means.numpy())
    finally:
        viewer.stop()


def test_region_outlines_lie_on_the_plan_ground(run_dir: Path) -> None:
    content = load_view_content(run_dir)
    plan = json.loads((run_dir / "plan.json").read_text())
    from radiant.data import to_ground

    for region, doc in zip(content.regions, plan["regions"], strict=True):
        assert region.edge == doc["edge"]
        outline = region.rings[0]
        np.testing.assert_allclose(outline[0], outline[-1])  # closed
        np.testing.assert_allclose(to_ground(outline[:-1], content.up), doc["parts"][0][0], atol=1e-9)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_port_in_use_is_an_error(run_dir: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(ViewerError, match=f"port {port} on 127.0.0.1 is in use"):
            check_port("127.0.0.1", port)
        with pytest.raises(ViewerError, match="is in use"):
            start_viewer(load_view_content(run_dir / "global.ply"), port=port, log=lambda _: None)
    check_port("127.0.0.1", _free_port())


def test_a_host_that_is_not_this_machine_s_is_an_error_with_any_port() -> None:
    """With --port 0 (any free port) too: viser waited for ever on such a host."""
    for port in (0, _free_port()):
        with pytest.raises(ViewerError, match="nosuchhost.invalid: not an address of this machine"):
            check_port("nosuchhost.invalid", port)
        with pytest.raises(ViewerError, match="cannot listen on 192.0.2.1"):  # TEST-NET-1: routable, not ours
            check_port("192.0.2.1", port)
    check_port("127.0.0.1", 0)
    with pytest.raises(ViewerError, match="a port is 1..65535"):
        check_port("127.0.0.1", 70000)


def test_a_host_that_is_no_address_is_refused_without_the_exposure_warning(tmp_path: Path,
                                                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["view", str(tmp_path / "m.ply"), "--host", "999.0.0.1"]) == 2
    err = capsys.readouterr().err
    assert "--host 999.0.0.1: not an address of this machine" in err and "warning" not in err


@pytest.mark.parametrize("case", ["missing", "not_3dgs", "unknown_model", "not_ply", "no_global", "bad_plan",
                                  "damaged_region", "wrong_scene"])
def test_bad_input_errors(run_dir: Path, tmp_path: Path, case: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["view", "--port", "0"]
    if case == "missing":
        argv.append(str(tmp_path / "nothing.ply"))
        expect = "nothing.ply not found"
    elif case == "not_3dgs":  # a point cloud PLY, not Gaussians
        from plyfile import PlyData, PlyElement

        pts = np.zeros(4, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
        PlyData([PlyElement.describe(pts, "vertex")]).write(str(tmp_path / "cloud.ply"))
        argv.append(str(tmp_path / "cloud.ply"))
        expect = "cloud.ply: not a 3DGS model"
    elif case == "unknown_model":
        argv += [str(run_dir), "--model", "ez"]
        expect = "--model ez: .* has the models global, ea, eb"
    elif case == "not_ply":
        (tmp_path / "model.txt").write_text("hello")
        argv.append(str(tmp_path / "model.txt"))
        expect = "model.txt: not a .ply model or a run folder"
    elif case == "no_global":
        argv.append(str(tmp_path))
        expect = r"not a run folder \(no global\.ply\)"
    elif case == "bad_plan":
        run = tmp_path / "run"
        run.mkdir()
        (run / "global.ply").write_bytes((run_dir / "global.ply").read_bytes())
        (run / "plan.json").write_text("{not json")
        argv.append(str(run))
        expect = "plan.json: not a readable plan"
    elif case == "damaged_region":  # the same check as radiant extend's (radiant.plan.plan_file)
        run = tmp_path / "run"
        run.mkdir()
        (run / "global.ply").write_bytes((run_dir / "global.ply").read_bytes())
        plan = json.loads((run_dir / "plan.json").read_text())
        plan["regions"][0]["parts"][0][0][1] = [0.0, float("nan")]
        (run / "plan.json").write_text(json.dumps(plan))
        argv.append(str(run))
        expect = r"plan\.json: regions\[0\] \(\w+\)\.parts\[0\]\[0\]\[1\]: must be a finite \[x, y\]"
    else:  # a scene that is not the one the run was planned on
        from radiant.data.synth import make_synthetic_scene

        other = make_synthetic_scene(tmp_path / "other", seed=3, cameras=4, width=16, height=16, points=10,
                                     supersample=1)
        for p in (other / "images").iterdir():
            p.rename(p.with_name("x" + p.name))
        text = (other / "sparse" / "0" / "images.txt").read_text()
        (other / "sparse" / "0" / "images.txt").write_text(text.replace("img_", "ximg_"))
        (other / "split.json").unlink()
        argv += [str(run_dir), "--scene", str(other)]
        expect = "that scene .* does not have"
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert re.search(expect, err), err
    assert err.startswith("radiant view: error: ")


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM])
def test_view_command_serves_until_stopped(run_dir: Path, stop: signal.Signals) -> None:
    """The command as a user runs it: it prints the address, serves the page, stops on Ctrl-C or kill."""
    proc = subprocess.Popen([sys.executable, "-m", "radiant", "view", str(run_dir), "--port", "0", "--model", "eb"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # (as in test_ray_run)
    try:
        assert proc.stdout is not None
        url = None
        deadline = time.monotonic() + 120
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            if m := re.search(r"open (http://127\.0\.0\.1:\d+/)", line):
                url = m.group(1)
        assert url, f"no address printed; stderr: {proc.stderr.read() if proc.stderr else ''}"
        with urllib.request.urlopen(url, timeout=30) as resp:
            assert resp.status == 200
        served = fetch_scene(int(url.rsplit(":", 1)[1].strip("/")))
        assert len(_splat_centres(served)) == MODEL_SIZES["eb"]  # --model: the edge's model first
        proc.send_signal(stop)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_the_start_camera_looks_at_the_model_shown_first(run_dir: Path) -> None:
    """`radiant view RUNDIR --model EDGE` opens aimed at that edge's model (it was aimed at the
    global model's middle whatever was shown)."""
    content = load_view_content(run_dir)
    for label, ply in ((GLOBAL_MODEL, run_dir / "global.ply"), ("eb", run_dir / "edge_models" / "eb.ply")):
        viewer = start_viewer(content, host="127.0.0.1", port=0, log=lambda _: None, model=label)
        try:
            want = np.median(load_ply(ply).means.numpy().astype(np.float64), axis=0)
            np.testing.assert_allclose(np.asarray(viewer.server.initial_camera.look_at), want, rtol=1e-5, atol=1e-5)
        finally:
            viewer.stop()
    a = np.median(load_ply(run_dir / "global.ply").means.numpy(), axis=0)
    b = np.median(load_ply(run_dir / "edge_models" / "eb.ply").means.numpy(), axis=0)
    assert np.linalg.norm(a - b) > 1e-3  # (the two aims differ, so the check above tells them apart)
