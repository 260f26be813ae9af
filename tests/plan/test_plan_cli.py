import json
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from plan_testlib import lawnmower

from radiant.cli import main
from radiant.cli.plan import read_scene_ground
from radiant.data.ground import estimate_up
from radiant.data.ground import to_ground as ground_coordinates
from radiant.plan import load_profiles


def _write_csv(path: Path, xy: np.ndarray) -> list[str]:
    names = [f"img_{i:04d}.png" for i in range(xy.shape[0])]
    lines = ["name,x,y"] + [f"{n},{x!r},{y!r}" for n, (x, y) in zip(names, xy.tolist(), strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return names


@pytest.mark.parametrize("planner", ["radiant", "even"])
def test_plan_command_writes_plan_and_figures(tmp_path: Path, planner: str, capsys) -> None:  # type: ignore[no-untyped-def]
    names = _write_csv(tmp_path / "cams.csv", lawnmower())
    out = tmp_path / "out" / "plan.json"
    rc = main(["plan", "--scene", str(tmp_path / "cams.csv"), "--system", "system2", "--out", str(out),
               "--planner", planner, "--seed", "3"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["planner"] == planner
    assert {"planner", "regions", "imbalance", "predicted_latency"} <= set(doc)
    assert len(doc["regions"]) == 4
    # absolute, as a run's: `radiant run --resume` on this folder reads them from wherever it runs
    assert doc["scene"] == str((tmp_path / "cams.csv").resolve())
    assert Path(doc["system"]).is_absolute() and Path(doc["system"]).name == "system2.yaml"
    seen: list[str] = []
    for region in doc["regions"]:
        assert {"edge", "polygon", "cameras", "predicted", "devices"} <= set(region)
        assert set(region["predicted"]) == {"train", "aggregate", "com", "total"}
        assert len(region["polygon"]) >= 3 and all(len(p) == 2 for p in region["polygon"])
        dev_cams = []
        for d in region["devices"]:
            assert {"device", "cameras", "predicted"} <= set(d)
            assert set(d["predicted"]) == {"init", "train", "com", "total"}
            dev_cams += d["cameras"]
        assert sorted(dev_cams) == sorted(region["cameras"])
        seen += region["cameras"]
    assert sorted(seen) == sorted(names)
    slowest = max(r["predicted"]["total"] for r in doc["regions"])
    assert doc["predicted_latency"] == pytest.approx(slowest + doc["cloud"]["aggregate"])
    assert all(isinstance(v, float) for v in doc["imbalance"])
    assert (out.parent / "plan.png").stat().st_size > 1000
    text = capsys.readouterr().out
    assert "predicted latency" in text and "region4" in text
    if planner == "radiant":
        assert (out.parent / "convergence.png").stat().st_size > 1000 and "convergence.png" in text
    else:  # the even baseline does not iterate: no figure, and none left from an earlier ARP plan
        assert not (out.parent / "convergence.png").exists() and "convergence.png" not in text
        (out.parent / "convergence.png").write_bytes(b"an earlier plan's")
        assert main(["plan", "--scene", str(tmp_path / "cams.csv"), "--system", "system2", "--out", str(out),
                     "--planner", "even"]) == 0
        assert not (out.parent / "convergence.png").exists()
        assert "removed" in capsys.readouterr().out
    # without figures, none of an earlier plan's is left beside this one
    assert main(["plan", "--scene", str(tmp_path / "cams.csv"), "--system", "system2", "--out", str(out),
                 "--planner", planner, "--no-figures"]) == 0
    assert not (out.parent / "plan.png").exists() and not (out.parent / "convergence.png").exists()


def _write_colmap(folder: Path, centres: np.ndarray) -> None:
    """A minimal COLMAP text model: nadir cameras (R = diag(1, -1, -1)) at the given centres."""
    sparse = folder / "sparse" / "0"
    sparse.mkdir(parents=True)
    (sparse / "cameras.txt").write_text("1 PINHOLE 160 120 100 100 80 60\n")
    rot = np.diag([1.0, -1.0, -1.0])  # quaternion (w, x, y, z) = (0, 1, 0, 0)
    lines = []
    for i, c in enumerate(centres):
        t = [float(v) for v in -rot @ c]
        lines.append(f"{i + 1} 0 1 0 0 {t[0]!r} {t[1]!r} {t[2]!r} 1 img_{i:04d}.png")
        lines.append("")
    (sparse / "images.txt").write_text("\n".join(lines) + "\n")
    (sparse / "points3D.txt").write_text("")


def test_colmap_scene_ground_positions(tmp_path: Path) -> None:
    xy = lawnmower(6, 20.0)
    centres = np.concatenate([xy, np.full((xy.shape[0], 1), 30.0)], axis=1)
    _write_colmap(tmp_path / "scene", centres)
    names, got, _ = read_scene_ground(tmp_path / "scene")
    assert names == sorted(names) and len(names) == xy.shape[0]
    order = [int(n[4:8]) for n in names]
    np.testing.assert_allclose(got, xy[order], atol=1e-9)
    names2, got2, _ = read_scene_ground(tmp_path / "scene", up="auto")
    np.testing.assert_allclose(got2, xy[order], atol=1e-6)
    rc = main(["plan", "--scene", str(tmp_path / "scene"), "--system", "system1", "--out",
               str(tmp_path / "p.json"), "--no-figures"])
    assert rc == 0 and not (tmp_path / "plan.png").exists()


def test_plan_of_a_damaged_colmap_model_names_the_line(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    _write_colmap(tmp_path / "scene", np.array([[0.0, 0.0, 30.0], [10.0, 0.0, 30.0]]))
    cameras = tmp_path / "scene" / "sparse" / "0" / "cameras.txt"
    cameras.write_text("1 PINHOLE 160 120 abc 100 80 60\n")
    assert main(["plan", "--scene", str(tmp_path / "scene"), "--system", "system1",
                 "--out", str(tmp_path / "p.json")]) == 2
    assert f"{cameras}:1: camera 1: fx is not a number ('abc')" in capsys.readouterr().err
    (tmp_path / "scene" / "sparse" / "0" / "points3D.txt").unlink()
    cameras.write_text("1 PINHOLE 160 120 100 100 80 60\n")
    assert main(["plan", "--scene", str(tmp_path / "scene"), "--system", "system1",
                 "--out", str(tmp_path / "p.json")]) == 2
    assert "points3D.txt: COLMAP points file is missing" in capsys.readouterr().err
    assert not (tmp_path / "p.json").exists()


def test_ground_projection_of_a_tilted_capture() -> None:
    rng = np.random.default_rng(0)
    up = np.array([0.3, -0.2, 1.0])
    up /= np.linalg.norm(up)
    e1 = np.cross(up, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    uv = rng.uniform(-10, 10, size=(50, 2))
    centres = uv[:, :1] * e1 + uv[:, 1:] * e2 + 5.0 * up
    est = estimate_up(centres)
    np.testing.assert_allclose(est, up, atol=1e-9)
    g = ground_coordinates(centres, est)
    d_in = np.linalg.norm(uv[:, None] - uv[None], axis=2)
    d_out = np.linalg.norm(g[:, None] - g[None], axis=2)
    np.testing.assert_allclose(d_out, d_in, atol=1e-9)  # an isometry of the ground plane


def test_plan_command_errors(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    _write_csv(tmp_path / "cams.csv", lawnmower())
    assert main(["plan", "--scene", str(tmp_path / "cams.csv"), "--system", str(tmp_path / "none.yaml"),
                 "--out", str(tmp_path / "p.json")]) == 2
    assert "none.yaml not found" in capsys.readouterr().err
    (tmp_path / "bad.csv").write_text("a,1,2\nb,x,3\n")
    assert main(["plan", "--scene", str(tmp_path / "bad.csv"), "--system", "system1",
                 "--out", str(tmp_path / "p.json")]) == 2
    assert "bad.csv:2" in capsys.readouterr().err
    (tmp_path / "latin1.csv").write_bytes(b"a,1,2\nb,2,3\nc\xff,3,4\n")
    assert main(["plan", "--scene", str(tmp_path / "latin1.csv"), "--system", "system1",
                 "--out", str(tmp_path / "p.json")]) == 2
    assert "latin1.csv:3: not UTF-8 text (byte 0xff)" in capsys.readouterr().err
    for option in (["--all-cameras"], ["--up", "auto"]):  # a scene folder's options, dropped for a CSV
        assert main(["plan", "--scene", str(tmp_path / "cams.csv"), "--system", "system1",
                     "--out", str(tmp_path / "p.json"), *option]) == 2
        assert f"{option[0]}: " in capsys.readouterr().err
    for option, value, message in (("--threshold", "-1", "positive fraction"), ("--step", "0", "positive distance"),
                                   ("--max-iterations", "-3", "must be >= 0")):
        assert main(["plan", "--scene", str(tmp_path / "cams.csv"), "--system", "system1",
                     "--out", str(tmp_path / "p.json"), option, value]) == 2
        assert message in capsys.readouterr().err
    assert main(["plan", "--scene", str(tmp_path / "cams.csv"), "--system", "system1", "--out", str(tmp_path / "p.json"),
                 "--steps-scaler", "0.1", "--executor", "local"]) == 2  # nothing would read them
    assert "--executor, --steps-scaler: the run's options set what --calibrate measures" in capsys.readouterr().err
    assert not (tmp_path / "p.json").exists()


def _profiles(tmp_path: Path) -> Path:
    from radiant.plan import fit_profile, write_json_atomic

    k = [8, 16, 32]
    points = {"k": k, "train_s": [30 + 3 * x for x in k], "init_s": [2 + 0.2 * x for x in k],
              "model_bytes": [1e6 * x for x in k], "aggregate_s": [5 + x for x in k]}
    path = tmp_path / "profiles.json"
    write_json_atomic(path, {"host": "host", "classes": {"host": fit_profile(points, max_images=400)}})
    return path


def test_profile_derive(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _profiles(tmp_path)
    rc = main(["profile", "--derive", "rtx2080ti", "--speed", "0.35", "--from", str(path), "--out", str(path)])
    assert rc == 0
    prof = load_profiles(path)
    host, slow = prof.classes["host"], prof.classes["rtx2080ti"]
    assert slow.train_s.at(20) == pytest.approx(host.train_s.at(20) / 0.35)
    assert slow.init_s.at(20) == pytest.approx(host.init_s.at(20) / 0.35)
    assert slow.model_bytes == host.model_bytes and slow.max_images == 400
    doc = json.loads(path.read_text())
    assert doc["classes"]["rtx2080ti"]["derived_from"] == "host"
    assert "points" in doc["classes"]["host"] and "fit_error" in doc["classes"]["host"]
    capsys.readouterr()

    def refused(args: list[str], message: str) -> None:
        assert main([*args, "--from", str(path), "--out", str(path)]) == 2
        assert message in capsys.readouterr().err, message

    refused(["profile", "--derive", "x", "--speed", "0.5", "--base", "ghost"], "no class 'ghost' to derive from")
    # deriving under the measured class's own name replaced it (its points and fit lost, its times scaled)
    before = path.read_text()
    refused(["profile", "--derive", "host", "--speed", "0.5"],
            "--derive host: would replace the class it is derived from or the measured host class")
    refused(["profile", "--derive", "rtx2080ti", "--base", "rtx2080ti", "--speed", "0.5"],
            "--derive rtx2080ti: would replace the class it is derived from or the measured host class")
    refused(["profile", "--derive", "y", "--speed", "0.5", "--max-images", "0"],
            "--max-images must be a positive image count, got 0")
    assert path.read_text() == before


def test_profile_derive_never_writes_over_another_file(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """--out that holds something else (a scene's JSON, a model) was replaced by a profiles file; a
    folder or a bad --speed was found only at the write. A profiles file there gets the class added."""
    from radiant.plan import write_json_atomic

    path = _profiles(tmp_path)
    victim = tmp_path / "scene.json"
    victim.write_text('{"survey": {}}')
    derive = ["profile", "--derive", "slow", "--from", str(path)]
    assert main([*derive, "--speed", "0.5", "--out", str(victim)]) == 2
    assert "scene.json: not a profiles file" in capsys.readouterr().err and victim.read_text() == '{"survey": {}}'
    (tmp_path / "folder").mkdir()
    assert main([*derive, "--speed", "0.5", "--out", str(tmp_path / "folder")]) == 2
    assert "--out " in capsys.readouterr().err
    for speed, message in (("1e-300", "--speed must be between"), ("0.5", "")):
        args = [*derive, "--speed", speed, "--out", str(tmp_path / "new.json")]
        assert main(args) == (2 if message else 0)
        assert message in capsys.readouterr().err
    assert main(["profile", "--derive", "", "--speed", "0.5", "--from", str(path), "--out", str(path)]) == 2
    assert "--derive must name the class" in capsys.readouterr().err
    # an existing profiles file as --out: the new class is added to it, its own classes kept
    other = tmp_path / "other.json"
    write_json_atomic(other, {"host": "host", "classes": {"host": json.loads(path.read_text())["classes"]["host"],
                                                          "mine": json.loads(path.read_text())["classes"]["host"]}})
    assert main([*derive, "--speed", "0.25", "--out", str(other)]) == 0
    assert set(json.loads(other.read_text())["classes"]) == {"host", "mine", "slow"}


def test_profile_measure_without_trainer_fails_clearly(tmp_path: Path, monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setitem(sys.modules, "radiant.experiments.profiling", None)
    rc = main(["profile", "--scene", str(tmp_path), "--out", str(tmp_path / "p.json")])
    assert rc == 2
    assert "radiant.experiments.profiling" in capsys.readouterr().err


def test_profile_measure_fits_the_measured_points(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    calls = {}

    def measure_points(scene_dir, counts, steps_scaler, epochs=10):  # type: ignore[no-untyped-def]
        calls["args"] = (scene_dir, list(counts), steps_scaler)
        calls["epochs"] = epochs
        k = np.array(counts, dtype=float)
        return {"k": k.tolist(), "train_s": (4 + 2 * k + 0.01 * k**2).tolist(), "init_s": (1 + 0.5 * k).tolist(),
                "model_bytes": (1e5 + 2e5 * k).tolist(), "aggregate_s": (3 + 0.25 * k).tolist()}

    fake = types.ModuleType("radiant.experiments.profiling")
    fake.measure_points = measure_points  # type: ignore[attr-defined]
    fake.AGGREGATE_EPOCHS = 7  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "radiant.experiments.profiling", fake)
    out = tmp_path / "profiles.json"
    rc = main(["profile", "--scene", str(tmp_path), "--out", str(out), "--counts", "4,8,16,32",
               "--steps-scaler", "0.5"])
    assert rc == 0
    assert calls["args"] == (tmp_path, [4, 8, 16, 32], 0.5)
    prof = load_profiles(out)
    host = prof.classes[prof.host]
    assert host.train_s.coeffs == pytest.approx((4, 2, 0.01), rel=1e-6)
    assert host.aggregate_s is not None and host.aggregate_s.at(10) == pytest.approx(5.5)
    doc = json.loads(out.read_text())
    assert doc["classes"]["host"]["points"]["k"] == [4, 8, 16, 32]
    assert doc["classes"]["host"]["fit_error"]["train_s"]["relative"] < 1e-6
    # the epochs the aggregation was timed at, so that a run of other epochs is priced in proportion
    assert calls["epochs"] == 7 and doc["aggregate_epochs"] == 7.0


@pytest.mark.parametrize(("text", "vectorised"), [
    ("name,x,y\na,1.5,-2\nb, 3 ,4e1\n", True),    # header, spaces
    ("a,1.5,-2,extra\nb,3,40\n", True),            # no header, extra column
    ("# survey\na,1.5,-2\n\nb,3,40\n", False),     # comment and blank line: row by row
    ('"a",1.5,-2\n"b",3,40\n', False),             # quoted names: row by row
])
def test_csv_readers_agree(tmp_path: Path, text: str, vectorised: bool) -> None:
    from radiant.cli.plan import _parse_plain_csv, read_positions_csv

    path = tmp_path / "cams.csv"
    path.write_text(text)
    assert (_parse_plain_csv(text) is not None) == vectorised
    names, xy = read_positions_csv(path)
    assert names == ["a", "b"]
    np.testing.assert_array_equal(xy, [[1.5, -2.0], [3.0, 40.0]])


@pytest.mark.parametrize(("text", "message"), [
    ("a,1,2\nb,1\n", "cams.csv:2: expected name,x,y"),
    ("a,1,2\nb,nan,3\n", "cams.csv:2: x and y must be finite"),
    ("a,1,2\na,3,4\n", "duplicate camera names"),
    ("name,x,y\n", "no camera positions"),
])
def test_csv_errors_name_the_line(tmp_path: Path, text: str, message: str) -> None:
    from radiant.cli.plan import read_positions_csv

    path = tmp_path / "cams.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        read_positions_csv(path)


def test_plan_of_a_scene_plans_what_a_run_trains(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """A scene folder's test views are left out, as `radiant run` leaves them out (its split file, else
    every 8th image by name); --all-cameras plans them too."""
    import json

    xy = lawnmower(6, 20.0)
    centres = np.concatenate([xy, np.full((xy.shape[0], 1), 30.0)], axis=1)
    scene = tmp_path / "scene"
    _write_colmap(scene, centres)
    n = xy.shape[0]

    def planned(*extra: str) -> list[str]:
        out = tmp_path / "p.json"
        assert main(["plan", "--scene", str(scene), "--system", "system1", "--out", str(out), "--no-figures",
                     *extra]) == 0
        return [c for r in json.loads(out.read_text())["regions"] for c in r["cameras"]]

    every_8th = {f"img_{i:04d}.png" for i in range(0, n, 8)}  # names sort as their indices here
    assert sorted(planned()) == sorted({f"img_{i:04d}.png" for i in range(n)} - every_8th)
    assert f"({len(every_8th)} test views left out" in capsys.readouterr().out
    assert len(planned("--all-cameras")) == n
    (scene / "split.json").write_text(json.dumps({"test": ["img_0001.png", "img_0002.png"]}))
    assert len(planned()) == n - 2 and "img_0001.png" not in planned()


def test_a_final_imbalance_over_fewer_edges_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Four cameras at one point: one edge can have them, and the final 0 % is over it alone (it was
    printed as if over all three, beside a history that ends at 100 %)."""
    csv = tmp_path / "same.csv"
    csv.write_text("name,x,y\na,1,2\nb,1,2\nc,1,2\nd,1,2\n")
    assert main(["plan", "--scene", str(csv), "--system", "system1", "--out", str(tmp_path / "p.json"),
                 "--no-figures"]) == 0
    assert "-> 0.0% over the 1 edge given cameras" in capsys.readouterr().out
