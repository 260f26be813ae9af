"""`python -m radiant.bench gpu`: the benchmark pack (a scene's views as one array file, read back
without pickles) equals the scene as `bench train` loads it; `run` without a CUDA device says so."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from radiant.bench import gpu
from radiant.bench.train import load_views


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from radiant.data.synth import make_synthetic_scene

    return make_synthetic_scene(tmp_path_factory.mktemp("g") / "scene", seed=3, cameras=10, width=24, height=16,
                                points=120, supersample=1)


def test_the_pack_holds_the_views_as_loaded(scene: Path, tmp_path: Path) -> None:
    views = load_views(scene, 1.0)
    gpu.pack(views, tmp_path / "p.npz", str(scene))
    again, meta = gpu.unpack(tmp_path / "p.npz")
    assert meta == {"version": gpu.PACK_VERSION, "scene": str(scene), "default_scene": False}
    for mine, theirs in ((again.train_cameras, views.train_cameras), (again.test_cameras, views.test_cameras)):
        assert [c.name for c in mine] == [c.name for c in theirs] and mine
        for a, b in zip(mine, theirs, strict=True):
            assert (a.width, a.height) == (b.width, b.height)
            assert np.array_equal(a.K, b.K) and np.array_equal(a.viewmat, b.viewmat)
    for mine, theirs in ((again.train_images, views.train_images), (again.test_images, views.test_images)):
        assert all(np.array_equal(a, b) for a, b in zip(mine, theirs, strict=True))  # 8-bit images: exact
    assert np.array_equal(again.points, views.points.astype(np.float32))
    assert np.array_equal(again.colors, views.colors) and again.background == views.background
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:  # no object arrays: nothing to unpickle
        assert all(z[k].dtype != object for k in z.files)


def test_a_file_that_is_no_pack_is_refused_by_name(tmp_path: Path) -> None:
    bad = tmp_path / "x.npz"
    bad.write_bytes(b"not an archive")
    with pytest.raises(ValueError, match=r"x\.npz: not a benchmark pack"):
        gpu.unpack(bad)
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match=r"other\.npz: not a benchmark pack"):
        gpu.unpack(tmp_path / "other.npz")
    assert gpu.main(["run", "--pack", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "o")]) == 2


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the answer of a machine without CUDA")
def test_run_without_cuda_records_the_machine_and_says_why(scene: Path, tmp_path: Path) -> None:
    gpu.pack(load_views(scene, 1.0), tmp_path / "p.npz", str(scene))
    assert gpu.main(["run", "--pack", str(tmp_path / "p.npz"), "--out", str(tmp_path / "o")]) == 2
    doc = json.loads((tmp_path / "o" / "gpu.json").read_text())
    assert doc["machine"]["cuda_available"] is False and doc["machine"]["torch"] == torch.__version__
    assert "no CUDA device" in doc["error"] and "train_gsplat" not in doc
