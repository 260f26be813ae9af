"""PLY I/O in the original 3DGS layout: bit-exact round trips, third-party files, malformed files."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch
from plyfile import PlyData, PlyElement

from radiant.gaussians import GaussianModel, PlyFormatError, load_ply, save_ply
from radiant.gaussians.ply import property_names

FIELDS = ("means", "scales", "quats", "opacities", "sh0", "shN")


def random_model(n: int, degree: int, seed: int = 0) -> GaussianModel:
    g = torch.Generator().manual_seed(seed)
    k1 = (degree + 1) ** 2 - 1
    m = GaussianModel(
        means=torch.randn(n, 3, generator=g) * 100,
        scales=torch.randn(n, 3, generator=g) - 3,
        quats=torch.randn(n, 4, generator=g),
        opacities=torch.randn(n, generator=g) * 5,
        sh0=torch.randn(n, 1, 3, generator=g),
        shN=torch.randn(n, k1, 3, generator=g) * 0.1,
    )
    if n >= 2:  # values whose bits a sloppy writer would lose
        m.means[0, 0] = -0.0
        m.scales[1, 2] = 1e-40  # float32 subnormal
        m.opacities[0] = 3.4e38
    return m


def assert_bit_exact(a: GaussianModel, b: GaussianModel) -> None:
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype == torch.float32 and x.shape == y.shape, f
        assert x.numpy().tobytes() == y.numpy().tobytes(), f


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_round_trip_bit_exact(tmp_path: Path, degree: int) -> None:
    model = random_model(37, degree, seed=degree)
    path = save_ply(model, tmp_path / "sub" / "model.ply")
    back = load_ply(path)
    assert back.sh_degree == degree
    assert_bit_exact(model, back)
    assert os.listdir(tmp_path / "sub") == ["model.ply"]  # no temporary file left behind


def test_empty_model_round_trip(tmp_path: Path) -> None:
    back = load_ply(save_ply(GaussianModel.empty(sh_degree=2), tmp_path / "e.ply"))
    assert len(back) == 0 and back.sh_degree == 2


def test_file_layout_is_the_original_3dgs_one(tmp_path: Path) -> None:
    degree, n = 3, 5
    k1 = 15
    model = random_model(n, degree)
    # shN[n, j, c] = 1000 n + 100 c + j, so every f_rest slot is identifiable
    idx = torch.arange(n)[:, None, None] * 1000 + torch.arange(3)[None, None, :] * 100 + torch.arange(k1)[None, :, None]
    model.shN = idx.float()
    path = save_ply(model, tmp_path / "m.ply")
    head = path.read_bytes()[:4000].split(b"end_header")[0].decode()
    assert "format binary_little_endian 1.0" in head
    props = [ln.split()[-1] for ln in head.splitlines() if ln.startswith("property")]
    assert all(ln.split()[1] == "float" for ln in head.splitlines() if ln.startswith("property"))
    original = (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{i}" for i in range(45)]
                + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])
    assert props == original == property_names(3)
    v = PlyData.read(str(path))["vertex"].data
    for c in range(3):
        for j in range(k1):  # channel-major, as 3DGS writes features_rest.transpose(1, 2).flatten(1)
            np.testing.assert_array_equal(v[f"f_rest_{c * k1 + j}"], np.arange(n) * 1000 + 100 * c + j)
    np.testing.assert_array_equal(v["nx"], 0)
    np.testing.assert_array_equal(v["rot_0"], model.quats[:, 0].numpy())  # w first
    np.testing.assert_array_equal(v["opacity"], model.opacities.numpy())  # logit, as stored


def _third_party_ply(path: Path, model: GaussianModel, *, extra: bool, text: bool = False,
                     normals: bool = True) -> None:
    """A PLY written the way the original 3DGS code does it (plain numpy + plyfile), optionally
    with extra properties other tools add."""
    n = len(model)
    k1 = model.shN.shape[1]
    names = [p for p in property_names(model.sh_degree) if normals or p not in ("nx", "ny", "nz")]
    cols = [model.means.numpy()]
    if normals:
        cols.append(np.zeros((n, 3), np.float32))
    cols += [model.sh0.numpy().reshape(n, 3), model.shN.numpy().transpose(0, 2, 1).reshape(n, 3 * k1),
             model.opacities.numpy()[:, None], model.scales.numpy(), model.quats.numpy()]
    attrs = np.concatenate(cols, axis=1)
    dtype = [(p, "f4") for p in names]
    if extra:
        dtype += [("filter_3D", "f4"), ("red", "u1")]
    el = np.empty(n, dtype=dtype)
    for i, p in enumerate(names):
        el[p] = attrs[:, i]
    if extra:
        el["filter_3D"] = 0.5
        el["red"] = 7
    PlyData([PlyElement.describe(el, "vertex")], text=text).write(str(path))


@pytest.mark.parametrize("extra,text,normals", [(False, False, True), (True, False, True), (True, True, True),
                                                (False, False, False)])
def test_loads_third_party_style_ply(tmp_path: Path, extra: bool, text: bool, normals: bool) -> None:
    model = random_model(20, 3, seed=5)
    if text:  # ASCII PLYs print floats in decimal: keep values short and exactly representable
        model.opacities[0] = 2.5
        for f in FIELDS:
            setattr(model, f, torch.round(getattr(model, f) * 64) / 64)
    path = tmp_path / "other.ply"
    _third_party_ply(path, model, extra=extra, text=text, normals=normals)
    assert_bit_exact(model, load_ply(path))


def test_loads_gsplat_export(tmp_path: Path) -> None:
    exporter = pytest.importorskip("gsplat.exporter")
    model = random_model(9, 2, seed=7)
    exporter.export_splats(model.means, model.scales, model.quats, model.opacities, model.sh0, model.shN,
                           format="ply", save_to=str(tmp_path / "gs.ply"))
    assert_bit_exact(model, load_ply(tmp_path / "gs.ply"))


def test_truncated_ply(tmp_path: Path) -> None:
    path = save_ply(random_model(50, 3), tmp_path / "m.ply")
    data = path.read_bytes()
    for cut in (len(data) - 5, len(data) // 2, 40):
        bad = tmp_path / f"cut{cut}.ply"
        bad.write_bytes(data[:cut])
        with pytest.raises(PlyFormatError, match=rf"cut{cut}\.ply: not a readable PLY file"):
            load_ply(bad)


def test_a_ply_that_goes_on_past_its_records_is_refused(tmp_path: Path) -> None:
    """plyfile reads the records the header counts and ignores the rest: a count too small loaded a
    model short of Gaussians without a word."""
    path = save_ply(random_model(50, 3), tmp_path / "m.ply")
    data = path.read_bytes()
    (tmp_path / "junk.ply").write_bytes(data + b"\0" * 17)
    with pytest.raises(PlyFormatError, match=r"junk\.ply: 17 byte\(s\) after the last record"):
        load_ply(tmp_path / "junk.ply")
    (tmp_path / "short.ply").write_bytes(data.replace(b"element vertex 50\n", b"element vertex 49\n", 1))
    with pytest.raises(PlyFormatError, match=r"short\.ply: \d+ byte\(s\) after the last record.*wrong vertex count"):
        load_ply(tmp_path / "short.ply")


def test_malformed_plys(tmp_path: Path) -> None:
    def write(name: str, props: list[str], n: int = 3, special: dict[str, float] | None = None) -> Path:
        el = np.zeros(n, dtype=[(p, "f4") for p in props])
        if "rot_0" in props:
            el["rot_0"] = 1.0  # the identity rotation (a zero quaternion is refused, below)
        for p, value in (special or {}).items():
            el[p][1] = value
        PlyData([PlyElement.describe(el, "vertex")]).write(str(tmp_path / name))
        return tmp_path / name

    full = property_names(1)
    with pytest.raises(PlyFormatError, match=r"missing\.ply: PLY file is missing"):
        load_ply(tmp_path / "missing.ply")
    (tmp_path / "text.ply").write_text("hello\n")
    with pytest.raises(PlyFormatError, match=r"text\.ply: not a readable PLY"):
        load_ply(tmp_path / "text.ply")
    with pytest.raises(PlyFormatError, match=r"no_opacity\.ply.*missing: \['opacity'\]"):
        load_ply(write("no_opacity.ply", [p for p in full if p != "opacity"]))
    with pytest.raises(PlyFormatError, match=r"rest10\.ply: 12 f_rest.*0, 9, 24 or 45"):
        load_ply(write("rest10.ply", full + ["f_rest_9", "f_rest_10", "f_rest_11"]))
    with pytest.raises(PlyFormatError, match="not numbered"):
        load_ply(write("gap.ply", [p for p in full if p != "f_rest_4"] + ["f_rest_9"]))
    with pytest.raises(PlyFormatError, match=r"nan\.ply: 1 non-finite value\(s\) in the opacity"):
        load_ply(write("nan.ply", full, special={"opacity": float("nan")}))
    with pytest.raises(PlyFormatError, match=r"inf\.ply: 2 non-finite value\(s\) in the f_rest"):
        load_ply(write("inf.ply", full, special={"f_rest_3": float("inf"), "f_rest_8": -float("inf")}))
    with pytest.raises(PlyFormatError, match=r"zero_rot\.ply: 1 Gaussian\(s\) with a zero rotation quaternion"):
        load_ply(write("zero_rot.ply", full, special={"rot_0": 0.0}))
    good = write("good.ply", full, special={"x": 1.0, "nx": float("nan")})  # normals are ignored
    assert load_ply(good).means[1, 0] == 1.0
    el = np.zeros(2, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    PlyData([PlyElement.describe(el, "points")]).write(str(tmp_path / "novertex.ply"))
    with pytest.raises(PlyFormatError, match="no 'vertex' element"):
        load_ply(tmp_path / "novertex.ply")


def test_save_refuses_non_finite_and_keeps_old_file(tmp_path: Path) -> None:
    path = save_ply(random_model(4, 0), tmp_path / "m.ply")
    before = path.read_bytes()
    bad = random_model(4, 0, seed=1)
    bad.means[2, 1] = float("inf")
    with pytest.raises(ValueError, match="non-finite"):
        save_ply(bad, path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["m.ply"]
    # overwriting replaces the file whole
    new = random_model(6, 1, seed=2)
    save_ply(new, path)
    assert_bit_exact(new, load_ply(path))
