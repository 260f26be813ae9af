"""PLY save/load in the layout of the original 3DGS code (graphdeco-inria ``save_ply``).

One ``vertex`` element, binary little-endian, float32 properties in this order::

    x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 f_rest_0 … f_rest_{3(K-1)-1} opacity scale_0..2 rot_0..3

``f_dc_c`` is the DC SH coefficient of colour channel c; ``f_rest`` is channel-major, as the
original writes ``features_rest.transpose(1, 2).flatten(1)``: ``f_rest_{c·(K-1)+j}`` holds
coefficient j+1 of channel c (so ``shN[n, j, c]``). ``opacity`` is a logit, ``scale_*`` are
log standard deviations, ``rot_*`` the quaternion w, x, y, z (stored as is, not normalised);
normals are written as zeros and ignored on reading. The SH degree d comes from the
``f_rest`` count, 3((d+1)² - 1) ∈ {0, 9, 24, 45}; extra properties are ignored.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from radiant._atomic import atomic_path
from radiant.gaussians.model import GaussianModel, num_sh_bases, sh_degree_from_bases

if TYPE_CHECKING:
    from plyfile import PlyData


class PlyFormatError(ValueError):
    """A PLY file that is not a readable 3DGS model; the message names the file."""

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")

    def __reduce__(self) -> tuple:  # its own fields (the default would call __init__ with the message only)
        return (PlyFormatError, (str(self.path), self.problem))


def property_names(sh_degree: int) -> list[str]:
    """Vertex property names, in file order, for a model of SH degree ``sh_degree``."""
    n_rest = 3 * (num_sh_bases(sh_degree) - 1)
    return (
        ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
        + [f"f_rest_{i}" for i in range(n_rest)]
        + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    )


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().to("cpu", torch.float32).numpy()


def save_ply(model: GaussianModel, path: str | Path) -> Path:
    """Write ``model`` to ``path`` (atomically: a temporary file in the same folder, then rename).

    A model with non-finite parameters is a ValueError (nothing is written).
    """
    from plyfile import PlyData, PlyElement

    path = Path(path)
    n = len(model)
    k1 = model.shN.shape[1]
    columns = [
        _np(model.means),
        np.zeros((n, 3), np.float32),
        _np(model.sh0).reshape(n, 3),
        # [N, K-1, 3] -> [N, 3, K-1] -> channel-major flat, as the original 3DGS code
        np.ascontiguousarray(_np(model.shN).transpose(0, 2, 1)).reshape(n, 3 * k1),
        _np(model.opacities).reshape(n, 1),
        _np(model.scales),
        _np(model.quats),
    ]
    flat = np.concatenate(columns, axis=1)
    bad_rows = int(np.count_nonzero(~np.all(np.isfinite(flat), axis=1)))
    if bad_rows:  # we would not read such a file back (nor would most viewers)
        raise ValueError(f"{path}: refusing to save a model with non-finite parameters in {bad_rows} Gaussian(s)")
    names = property_names(model.sh_degree)
    assert flat.shape[1] == len(names)
    # a contiguous [N, P] float32 block viewed as N records of P float32 fields (no copy)
    vertex = np.ascontiguousarray(flat, dtype="<f4").view(np.dtype([(name, "<f4") for name in names])).reshape(n)
    ply = PlyData([PlyElement.describe(vertex, "vertex")], text=False, byte_order="<")

    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        ply.write(f)
    return path


def _check_binary_length(path: Path, ply: PlyData) -> None:
    """PlyFormatError where a binary PLY of fixed-size records goes on past them: its header's counts
    are then not the file's (plyfile reads the records the counts say and ignores the rest, so a
    count too small loaded a model short of Gaussians, without a word)."""
    from plyfile import PlyListProperty

    if ply.text or any(isinstance(p, PlyListProperty) for el in ply.elements for p in el.properties):
        return  # ASCII, or list properties (records of varying size): nothing to compare
    with open(path, "rb") as fh:  # the header as written (plyfile's .header is its own rendering of it)
        head = fh.read(1 << 20)
    end = head.find(b"end_header")
    newline = head.find(b"\n", end) if end >= 0 else -1
    if newline < 0:
        return  # (plyfile read it: a header longer than 1 MiB is not worth the check)
    header = newline + 1
    body = sum(len(el.data) * el.data.dtype.itemsize for el in ply.elements)
    extra = path.stat().st_size - header - body
    if extra > 0:
        raise PlyFormatError(path, f"{extra:,} byte(s) after the last record: the file does not end where its "
                                   "header's counts say (a wrong vertex count?)")


def load_ply(path: str | Path, device: torch.device | str = "cpu") -> GaussianModel:
    """Read a 3DGS PLY (ours or another tool's; binary or ASCII) into a :class:`GaussianModel`.

    Raises :class:`PlyFormatError` (a ValueError) for a missing, truncated or malformed file:
    not a PLY, no ``vertex`` element, a missing property, an ``f_rest`` count that is not
    3((d+1)²-1) for d in 0..3 or not numbered 0..n-1, non-finite values, or a zero quaternion.
    """
    from plyfile import PlyData

    path = Path(path)
    if path.is_dir():
        hint = f" (a run folder's model is {path / 'global.ply'})" if (path / "global.ply").is_file() else ""
        raise PlyFormatError(path, f"is a folder, not a PLY file{hint}")
    if not path.is_file():
        raise PlyFormatError(path, "PLY file is missing")
    try:
        # memory-mapped: plyfile's non-mmap binary path parses row by row (~100x slower); it
        # still checks the body length, so a truncated file fails here. Columns are copied below.
        ply = PlyData.read(str(path), mmap=True)
    except Exception as e:  # plyfile raises PlyParseError, ValueError, struct errors ... for bad files
        raise PlyFormatError(path, f"not a readable PLY file ({type(e).__name__}: {e})") from None
    if "vertex" not in [el.name for el in ply.elements]:
        raise PlyFormatError(path, "PLY has no 'vertex' element")
    _check_binary_length(path, ply)
    v = ply["vertex"].data
    names = list(v.dtype.names or ())
    required = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
                "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    missing = [p for p in required if p not in names]
    if missing:
        raise PlyFormatError(path, f"not a 3DGS model: vertex properties missing: {missing}")
    rest_idx = sorted(int(m.group(1)) for p in names if (m := re.fullmatch(r"f_rest_(\d+)", p)))
    if rest_idx != list(range(len(rest_idx))):
        raise PlyFormatError(path, f"f_rest properties are not numbered 0..{len(rest_idx) - 1}")
    n_rest = len(rest_idx)
    if n_rest % 3:
        raise PlyFormatError(path, f"{n_rest} f_rest properties is not a multiple of 3")
    try:
        degree = sh_degree_from_bases(n_rest // 3 + 1)
    except ValueError:
        raise PlyFormatError(path, f"{n_rest} f_rest properties is not 3((d+1)^2-1) for an SH degree d in 0..3 "
                                   "(expected 0, 9, 24 or 45)") from None
    k1 = num_sh_bases(degree) - 1
    n = len(v)

    dt = v.dtype
    all_f4 = all(dt.fields[p][0] == np.dtype("<f4") for p in names) and dt.itemsize == 4 * len(names)
    # the common case (every property little-endian float32): one [N, P] view of the records
    table = np.asarray(v).view("<f4").reshape(n, len(names)) if all_f4 and n else None
    column = {p: i for i, p in enumerate(names)}

    def cols(props: list[str]) -> np.ndarray:  # [N, len(props)] float32, a copy
        if table is not None:
            return np.ascontiguousarray(table[:, [column[p] for p in props]], dtype=np.float32)
        out = np.empty((n, len(props)), np.float32)
        for i, p in enumerate(props):
            col = v[p]
            if col.dtype.kind not in "fiu":
                raise PlyFormatError(path, f"property {p} is not numeric")
            out[:, i] = col.astype(np.float32)  # float32 input is copied bit-exactly
        return out

    means = cols(["x", "y", "z"])
    sh0 = cols(["f_dc_0", "f_dc_1", "f_dc_2"]).reshape(n, 1, 3)
    # channel-major f_rest -> [N, 3, K-1] -> [N, K-1, 3]
    shN = np.ascontiguousarray(cols([f"f_rest_{i}" for i in range(n_rest)]).reshape(n, 3, k1).transpose(0, 2, 1))
    opac = cols(["opacity"]).reshape(n)
    scales = cols(["scale_0", "scale_1", "scale_2"])
    quats = cols(["rot_0", "rot_1", "rot_2", "rot_3"])
    for label, arr in (("x/y/z", means), ("f_dc", sh0), ("f_rest", shN), ("opacity", opac),
                       ("scale", scales), ("rot", quats)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        if bad:
            raise PlyFormatError(path, f"{bad} non-finite value(s) in the {label} properties")
    zero_rot = int(np.count_nonzero(~np.any(quats != 0, axis=1)))
    if zero_rot:  # no rotation: normalising it gives NaN, and the Gaussian renders as nothing
        raise PlyFormatError(path, f"{zero_rot} Gaussian(s) with a zero rotation quaternion (rot_0..rot_3 all 0)")
    return GaussianModel(
        means=torch.from_numpy(means), scales=torch.from_numpy(scales), quats=torch.from_numpy(quats),
        opacities=torch.from_numpy(opac), sh0=torch.from_numpy(sh0), shN=torch.from_numpy(shN),
    ).to(device)
