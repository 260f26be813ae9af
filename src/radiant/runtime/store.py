"""Files of a run: atomic JSON, and messages kept in the run folder so that work survives a crash.

A kept message is the message's own pickle-free encoding (``runtime.codec``) with the fingerprint
of the inputs it was made from, written atomically. Loading never unpickles anything: a file that
is not a Radiant message (a pickle, say) is refused with an error naming it; a message made from
other inputs is ignored (the work is redone and the file replaced).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from radiant._atomic import json_safe, write_bytes_atomic, write_json_atomic, write_text_atomic
from radiant.runtime import codec
from radiant.runtime.messages import Message

M = TypeVar("M", bound=Message)
STORED = "stored:"


class RunFileError(ValueError):
    """A file in a run folder that cannot be used (not ours, or damaged)."""


def write_json(path: str | Path, doc: Any) -> None:
    """Write ``doc`` as indented JSON atomically (non-finite floats as null)."""
    write_json_atomic(path, doc)


def write_text(path: str | Path, text: str) -> None:
    write_text_atomic(path, text)


def fingerprint(doc: Any) -> str:
    """A stable digest of a JSON-able description (what a saved result was made from)."""
    return hashlib.sha256(json.dumps(json_safe(doc), sort_keys=True).encode()).hexdigest()[:24]


def save_message(path: Path, message: Message, key: str = "") -> None:
    fields, arrays = message.pack()
    write_bytes_atomic(path, codec.encode(STORED + message.KIND, {"key": key, "message": fields}, arrays))


def load_message(path: Path, cls: type[M], key: str | None = None) -> M | None:
    """The message kept at ``path``; None if absent or (with ``key``) made from other inputs.
    RunFileError if the file is not a kept Radiant message of type ``cls``."""
    if not path.is_file():
        return None
    try:
        p = codec.decode(path.read_bytes(), STORED + cls.KIND)
        if key is not None and p.fields.get("key") != key:
            return None
        return cls.unpack(codec.Packet(cls.KIND, dict(p.fields["message"]), p.arrays))
    except (codec.CodecError, KeyError, TypeError, ValueError) as exc:
        raise RunFileError(f"{path}: not a usable kept {cls.KIND} ({exc}); it was not loaded. "
                           "Delete it to redo that work.") from None


def cached_initializer(path: Path, initializer: Callable[..., Any] | None) -> Callable[..., Any]:
    """``initializer`` (default ``radiant.sfm.initialize_points``) whose result is kept at ``path``
    (``.npz``, no pickle) and returned from there on a later call: a restarted device does not
    redo its SfM."""

    def init(cameras: list, images: list, **kw: Any) -> Any:
        from radiant.sfm import initialize_points
        from radiant.sfm.result import InitResult

        if path.is_file():
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                for role_only in ("cpu_seconds", "long_side", "wall_seconds"):  # the role's record (kept_init)
                    meta.pop(role_only, None)
                return InitResult(points=np.array(z["points"]), colors=np.array(z["colors"]), **meta)
        c0, w0 = time.process_time(), time.perf_counter()
        res = (initializer or initialize_points)(cameras, images, **kw)
        wall = time.perf_counter() - w0
        meta = {k: getattr(res, k) for k in ("seconds", "method", "message", "n_images", "n_features", "n_matches",
                                              "n_verified_pairs", "n_triangulated", "n_sfm_points",
                                              "n_fallback_points", "matcher", "matching") if hasattr(res, k)}
        meta["cpu_seconds"] = time.process_time() - c0  # the process's, as the roles' clock counts
        meta["wall_seconds"] = wall  # the call's, as the device's init stage times it
        meta["long_side"] = max((max(int(c.width), int(c.height)) for c in cameras), default=0)  # SfM's size
        import io

        buf = io.BytesIO()
        np.savez(buf, points=np.asarray(res.points, np.float32), colors=np.asarray(res.colors, np.uint8),
                 meta=np.array(json.dumps(json_safe(meta))))
        write_bytes_atomic(path, buf.getvalue())
        return res

    return init


@dataclass(frozen=True)
class KeptInit:
    """What :func:`cached_initializer` kept of an initialisation (a resumed device reports it)."""

    seconds: float
    """The wall time of the initialisation call, as the device timed its init stage (for a file kept
    before session 27: the initialiser's own ``seconds``)."""
    method: str
    points: int
    cpu_seconds: float | None
    """The process's CPU time it took (None: kept before this was recorded)."""
    verified_pairs: int | None = None
    """The image pairs SfM verified (None: not SfM's, or not recorded)."""
    long_side: int = 0
    """The long side in pixels of the images SfM saw (0: not recorded, kept before session 25)."""


def kept_init(path: Path) -> KeptInit | None:
    """The initialisation kept at ``path`` by :func:`cached_initializer`, or None."""
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        cpu, pairs = meta.get("cpu_seconds"), meta.get("n_verified_pairs")
        seconds = meta.get("wall_seconds", meta.get("seconds", 0.0))
        return KeptInit(float(seconds), str(meta.get("method", "")), int(z["points"].shape[0]),
                        None if cpu is None else float(cpu), None if pairs is None else int(pairs),
                        int(meta.get("long_side") or 0))


class Inbox(Generic[M]):
    """The messages a role received, by sender, kept in memory and (with a folder) on disk, so that
    a restarted role finds what it had received. ``all()`` lists them in ``order``."""

    def __init__(self, folder: Path | None, cls: type[M], order: Sequence[str]) -> None:
        self.folder = folder
        self.cls = cls
        self.order = list(order)
        self._got: dict[str, M] = {}

    def clear(self) -> None:
        """Forget everything received (a new round: nothing of an earlier run may be fused)."""
        self._got.clear()
        if self.folder is not None:
            for name in self.order:
                (self.folder / f"{name}.rdnt").unlink(missing_ok=True)

    def put(self, sender: str, message: M) -> None:
        self._got[sender] = message
        if self.folder is not None:
            save_message(self.folder / f"{sender}.rdnt", message)

    def all(self) -> list[M]:
        for name in self.order:
            if name not in self._got and self.folder is not None:
                kept = load_message(self.folder / f"{name}.rdnt", self.cls)
                if kept is not None:
                    self._got[name] = kept
        return [self._got[n] for n in self.order if n in self._got]


def clear_run_results(out: Path, names: Sequence[str]) -> list[str]:
    """Remove the files and folders ``names`` at the top of the run folder ``out``; the names removed.

    A run writes them again (global.ply, metrics.json, ...): left from an earlier run, a rerun with
    other settings that stopped early would show them beside its own plan, looking like its own. The
    roles' finished work (devices/, edges/, cloud/) is not among them: it is kept by task and reused
    where it still fits."""
    import shutil

    stale = [n for n in names if (out / n).exists()]
    for n in stale:
        if (out / n).is_dir():
            shutil.rmtree(out / n)
        else:
            (out / n).unlink()
    return stale
