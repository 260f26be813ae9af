"""Training checkpoints: one file holding everything needed to continue a run exactly.

A checkpoint holds the parameters, the Adam states, the densification state, every RNG state
(torch, numpy, python, the view-order generator and the background generator), the view
permutation and position in it, the step, the history, the configuration and fingerprints of the
initial model and the training views, so a mismatched resume is refused. Writes are atomic.

The file is pickle-free: a NumPy ``.npz`` archive (read with ``allow_pickle=False``) holding one
array per tensor and, as UTF-8 JSON in the array ``structure``, the payload with each tensor
replaced by a reference to its array (:func:`encode` / :func:`decode`). Until session 21 it was a
``torch.save`` archive; one of those is refused with a clear error (loading it would unpickle).
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from radiant._atomic import atomic_path

FORMAT = "radiant-train-checkpoint"
VERSION = 2
FILENAME = "checkpoint.npz"
STRUCTURE = "structure"


class CheckpointError(ValueError):
    """A checkpoint that cannot be read, or that belongs to another run."""


def model_digest(tensors: dict[str, torch.Tensor]) -> str:
    """Hex digest of a model's parameter values (names, shapes and bytes)."""
    h = hashlib.blake2b(digest_size=16)
    for name in sorted(tensors):
        t = tensors[name].detach().to("cpu", torch.float32).contiguous()
        h.update(name.encode())
        h.update(repr(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def views_digest(views: Sequence[Any]) -> str:
    """Hex digest of the training views: order, names, sizes, intrinsics, poses and pixels."""
    h = hashlib.blake2b(digest_size=16)
    for v in views:
        cam = v.camera
        h.update(cam.name.encode() + b"\0")
        h.update(f"{cam.width}x{cam.height}".encode())
        h.update(np.ascontiguousarray(cam.K, np.float64).tobytes())
        h.update(np.ascontiguousarray(cam.viewmat, np.float64).tobytes())
        h.update(v.image.detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
    return h.hexdigest()


def encode(value: Any, arrays: list[np.ndarray]) -> Any:
    """``value`` as JSON-able data, its tensors and arrays appended to ``arrays`` and replaced by
    ``{"__tensor__": i}`` / ``{"__array__": i}``; a dict whose keys are not all plain strings (Adam's
    state is keyed by integers) becomes ``{"__items__": [[key, value], ...]}``. Tuples become lists."""
    if isinstance(value, torch.Tensor):
        arrays.append(value.detach().to("cpu").contiguous().numpy())
        return {"__tensor__": len(arrays) - 1}
    if isinstance(value, np.ndarray):
        arrays.append(np.ascontiguousarray(value))
        return {"__array__": len(arrays) - 1}
    if isinstance(value, dict):
        if all(isinstance(k, str) and not k.startswith("__") for k in value):
            return {k: encode(v, arrays) for k, v in value.items()}
        return {"__items__": [[encode(k, arrays), encode(v, arrays)] for k, v in value.items()]}
    if isinstance(value, (list, tuple)):
        return [encode(v, arrays) for v in value]
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return value.item()
    if value is None or isinstance(value, (str, bool, int, float)):
        return value
    raise TypeError(f"a checkpoint cannot hold a {type(value).__name__}")


def decode(value: Any, arrays: Any) -> Any:
    """The inverse of :func:`encode` (``arrays[f"a{i}"]`` the i-th array)."""
    if isinstance(value, dict):
        if "__tensor__" in value:
            return torch.from_numpy(arrays[f"a{int(value['__tensor__'])}"])  # (each read is a fresh array)
        if "__array__" in value:
            return arrays[f"a{int(value['__array__'])}"]
        if "__items__" in value:
            return {decode(k, arrays): decode(v, arrays) for k, v in value["__items__"]}
        return {k: decode(v, arrays) for k, v in value.items()}
    if isinstance(value, list):
        return [decode(v, arrays) for v in value]
    return value


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` to ``path`` atomically and durably (``atomic_path`` syncs it before the
    rename: a checkpoint exists to survive a crash)."""
    arrays: list[np.ndarray] = []
    structure = encode({"format": FORMAT, "version": VERSION, **payload}, arrays)
    text = json.dumps(structure, allow_nan=True).encode()
    members = {f"a{i}": a for i, a in enumerate(arrays)}
    members[STRUCTURE] = np.frombuffer(text, dtype=np.uint8)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, allow_pickle=False, **members)  # type: ignore[arg-type]


def load_checkpoint(path: Path | str) -> dict[str, Any]:
    """Read a checkpoint; :class:`CheckpointError` if the file is missing, unreadable or not ours."""
    path = Path(path)
    if path.is_dir():
        path = path / FILENAME
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    with open(path, "rb") as fh:
        head = fh.read(4)
    if head != b"PK\x03\x04":  # an .npz archive is a zip file
        what = f" (it is a PLY model; a checkpoint is OUT.ckpt/{FILENAME})" if head[:3] == b"ply" else ""
        raise CheckpointError(f"{path}: not a Radiant training checkpoint{what}")
    try:
        with np.load(path, allow_pickle=False) as npz:
            if any(n.endswith("data.pkl") for n in npz.files):  # a torch.save archive: never unpickled
                raise CheckpointError(f"{path}: a checkpoint of the older, pickled format (torch.save), which is "
                                      "not read; start that training again (checkpoints are pickle-free since "
                                      "2026-12-25)")
            structure = json.loads(bytes(npz[STRUCTURE]).decode())
            data = decode(structure, npz)
    except CheckpointError:
        raise
    except (KeyError, ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise CheckpointError(f"{path}: not a readable training checkpoint (corrupt or truncated?): "
                              f"{type(exc).__name__}: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a Radiant training checkpoint")
    if data.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {data.get('version')} is not supported (expected {VERSION})")
    required = ("step", "config", "params", "optimizers", "strategy_state", "rng", "order", "fingerprint",
                "initial_model", "history", "seconds")
    missing = [k for k in required if k not in data]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {missing}")
    return data


def initial_model_from_checkpoint(path: Path | str) -> Any:
    """The model a checkpointed run started from (so a resume can skip re-initialisation)."""
    from radiant.gaussians import GaussianModel

    data = load_checkpoint(path)
    return GaussianModel(**data["initial_model"])


# -------------------------------------------------------------- RNG state <-> JSON-able values
def _rng_record(torch_state: torch.Tensor, np_state: tuple[Any, ...], py_state: tuple[Any, ...]) -> dict[str, Any]:
    return {
        "torch": torch_state,
        "numpy": [np_state[0], torch.from_numpy(np.asarray(np_state[1]).astype(np.int64)), int(np_state[2]),
                  int(np_state[3]), float(np_state[4])],
        "python": [py_state[0], list(py_state[1]), py_state[2]],
    }


def capture_global_rng() -> dict[str, Any]:
    """The process's torch, numpy and python global RNG states."""
    import random

    np_state: tuple[Any, ...] = tuple(np.random.get_state())  # noqa: NPY002 - libraries (gsplat) draw from it
    return _rng_record(torch.get_rng_state(), np_state, random.getstate())


def seeded_global_rng(seed: int) -> dict[str, Any]:
    """The states :func:`capture_global_rng` would return right after seeding all three with
    ``seed`` (computed on private generators: the process's RNGs are not touched)."""
    import random

    return _rng_record(torch.Generator().manual_seed(seed).get_state(),
                       tuple(np.random.RandomState(seed).get_state()),  # noqa: NPY002 - the legacy global RNG's kind
                       random.Random(seed).getstate())


def restore_global_rng(state: dict[str, Any]) -> None:
    import random

    torch.set_rng_state(state["torch"])
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, cached))  # noqa: NPY002
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
