"""Training checkpoints: one file holding everything needed to continue a run exactly.

A checkpoint is a ``torch.save`` archive (loaded with ``weights_only=True``: tensors, and plain
JSON-able values) with the parameters, the Adam states, the densification state, every RNG
state (torch, numpy, python, the view-order generator and the background generator), the view
permutation and position in it, the step, the history, the configuration and fingerprints of the
initial model and the training views, so a mismatched resume is refused. Writes are atomic.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from radiant._atomic import atomic_path

FORMAT = "radiant-train-checkpoint"
VERSION = 1
FILENAME = "checkpoint.pt"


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


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` to ``path`` atomically and durably (synced before the rename: a checkpoint
    exists to survive a crash)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        torch.save({"format": FORMAT, "version": VERSION, **payload}, f)
        f.flush()
        os.fsync(f.fileno())


def load_checkpoint(path: Path | str) -> dict[str, Any]:
    """Read a checkpoint; :class:`CheckpointError` if the file is missing, unreadable or not ours."""
    path = Path(path)
    if path.is_dir():
        path = path / FILENAME
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    with open(path, "rb") as fh:
        head = fh.read(4)
    if head != b"PK\x03\x04":  # a torch.save archive is a zip file
        what = f" (it is a PLY model; a checkpoint is OUT.ckpt/{FILENAME})" if head[:3] == b"ply" else ""
        raise CheckpointError(f"{path}: not a Radiant training checkpoint{what}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds (zip, pickle, EOF, runtime) for a damaged file
        # (only the first sentence of torch's message: the rest advises weights_only=False, which
        # would let a crafted file run code)
        first = (str(exc).strip().splitlines() or [""])[0].split(". ")[0]
        raise CheckpointError(f"{path}: not a readable training checkpoint (corrupt or truncated?): "
                              f"{type(exc).__name__}: {first}") from None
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
