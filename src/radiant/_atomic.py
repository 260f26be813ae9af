"""Atomic file writes shared by every layer (stdlib only, so ``radiant.plan`` stays torch-free).

A write goes to a temporary file in the destination folder and is renamed over the target with
``os.replace``, so a reader sees the old file or the new one, never half of one, and a failed
write leaves nothing behind. A process killed outright (SIGKILL, a lost machine) cannot remove its
temporaries: they are named by the target, the process id and the host
(``.NAME.pid123@host.XXXX.tmp``), and the next write to the same target on that host removes those
of processes that no longer run (:func:`temporary_prefix`).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import socket
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def _umask_mode(mode: int) -> int:
    """``mode`` as the process umask leaves it (what ``open()`` would have given the file)."""
    try:  # Linux: read it without changing it (os.umask would, for a moment, for every thread)
        with open("/proc/self/status", encoding="ascii") as fh:
            umask = next(int(line.split()[1], 8) for line in fh if line.startswith("Umask:"))
    except (OSError, StopIteration, ValueError, IndexError):
        umask = os.umask(0)
        os.umask(umask)
    return mode & ~umask


#: This host in a temporary's name (a shared file system sees other hosts' processes: their ids mean
#: nothing here, so only this host's temporaries are ever removed).
_HOST = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname()) or "host"


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def temporary_prefix(target: Path) -> str:
    """The prefix of this process's temporaries for ``target`` (``.NAME.pid123@host.``), after
    removing those beside it that a process of this host which no longer runs left (a killed
    run's half-written model, an interrupted scene folder). A process id that another process now
    holds keeps its leftovers: never a live process's temporary removed."""
    mine = f".{target.name}.pid"
    try:
        entries = list(os.scandir(target.parent))
    except OSError:
        entries = []
    dead = []
    for e in entries:
        if not e.name.startswith(mine):
            continue
        pid, at, rest = e.name[len(mine):].partition("@")
        if not at or not pid.isdigit() or not rest.startswith(_HOST + ".") or int(pid) == os.getpid() \
                or _running(int(pid)):
            continue
        dead.append(e)
    # a process killed between atomic_directory's two renames left the target missing and its only
    # copy in a ".old" folder: put it back before anything is removed
    if not os.path.lexists(target):
        for e in dead:
            kept = Path(e.path) / target.name
            if e.name.endswith(".old") and e.is_dir(follow_symlinks=False) and os.path.lexists(kept):
                os.replace(kept, target)
                break
    for e in dead:
        if e.is_dir(follow_symlinks=False):
            shutil.rmtree(e.path, ignore_errors=True)
        else:
            Path(e.path).unlink(missing_ok=True)
    return f"{mine}{os.getpid()}@{_HOST}."


def _sync_folder(folder: Path) -> None:
    """fsync ``folder`` (a rename in it survives a crash), where the system allows it."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _sync_file(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


def check_output(path: str | Path, option: str, *, folder: bool = False, replaced: bool = False) -> None:
    """``ValueError`` naming ``option`` unless ``path`` can be written as a file (``folder``: as a
    folder): it is not the other kind, no folder above it is a file, and the folder its first write
    goes into is writable (``replaced``: a folder made beside ``path`` and moved in place,
    :func:`atomic_directory`, so the one above it). Called before a command's work, so that a wrong
    path is not found only when the result is written."""
    p = Path(path)
    if p.exists() and p.is_dir() != folder:
        raise ValueError(f"{option} {p}: is a {'file' if folder else 'folder'}; give the "
                         f"{'folder' if folder else 'file'} to write")
    # the folder the first write creates its entry in: the output folder itself where it exists
    # (and is written into), else the nearest one above it that does (the rest is made below it)
    where = p if folder and not replaced and p.is_dir() else None
    for parent in p.parents if where is None else ():
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{option} {p}: {parent} is a file, not a folder")
            where = parent
            break
    if where is not None and not os.access(where, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {p}: {where} is not writable")


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=temporary_prefix(p), suffix=".tmp", dir=p.parent)
    try:
        os.chmod(tmp, _umask_mode(0o666))  # mkstemp makes 0600; the file should read as one written in place
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())  # the data on disk before the name points at it (a lost machine)
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _sync_folder(p.parent)
    return p


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_bytes_atomic(path, text.encode("utf-8"))


def json_safe(obj: Any) -> Any:
    """``obj`` with numpy scalars/arrays as plain lists and numbers, non-finite floats as None
    (strict JSON has no NaN or Infinity)."""
    kind = type(obj)
    if kind is str or kind is int or kind is bool or obj is None:  # most leaves (a plan names 1e5 cameras)
        return obj
    if kind is float:
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        if all(type(v) is str for v in obj):  # a list of names: nothing to convert
            return list(obj)
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist") and callable(obj.tolist):  # numpy arrays and scalars, torch tensors
        return json_safe(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


_SCALARS = (str, int, float, bool, type(None))


def dumps_indented(doc: Any, indent: int = 2) -> str:
    """``json.dumps(doc, indent=indent, allow_nan=False)``, except that a list of scalars (names,
    coordinates, per-iteration figures) is written on one line.

    ``json.dumps`` with ``indent`` runs the pure-Python encoder over every leaf; here every such
    list goes through the C encoder in one call, which makes a 100,000-camera plan.json ~5x
    faster to write (and easier to read: a point is one ``[x, y]`` line)."""
    out: list[str] = []
    enc = json.JSONEncoder(allow_nan=False).encode

    def emit(obj: Any, level: int) -> None:
        if isinstance(obj, dict):
            if not obj:
                out.append("{}")
                return
            pad = "\n" + " " * (indent * (level + 1))
            out.append("{")
            for i, (k, v) in enumerate(obj.items()):
                out.append(("," if i else "") + pad + enc(str(k)) + ": ")
                emit(v, level + 1)
            out.append("\n" + " " * (indent * level) + "}")
        elif isinstance(obj, list | tuple):
            if all(isinstance(v, _SCALARS) for v in obj):
                out.append(enc(list(obj)))
                return
            pad = "\n" + " " * (indent * (level + 1))
            out.append("[")
            for i, v in enumerate(obj):
                out.append(("," if i else "") + pad)
                emit(v, level + 1)
            out.append("\n" + " " * (indent * level) + "]")
        else:
            out.append(enc(obj))

    emit(doc, 0)
    return "".join(out)


def write_json_atomic(path: str | Path, doc: Any) -> Path:
    """Write ``doc`` as indented strict JSON (see :func:`json_safe`, :func:`dumps_indented`)
    atomically."""
    return write_text_atomic(path, dumps_indented(json_safe(doc)) + "\n")


@contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """A temporary path beside ``path`` for writers that want a file name (``savefig``,
    ``torch.save``, PIL, PLY writers); renamed over ``path`` when the block exits normally,
    removed when it raises. ``suffix`` (default: ``path``'s own) keeps format sniffing by
    extension working.

    Equivalent to writing ``path`` directly, except that readers never see half a file."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=temporary_prefix(p), suffix=(p.suffix if suffix is None else suffix),
                                    dir=p.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        os.chmod(tmp, _umask_mode(0o666))
        yield tmp
        _sync_file(tmp)
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _sync_folder(p.parent)


@contextmanager
def atomic_directory(path: str | Path) -> Iterator[Path]:
    """A fresh temporary folder beside ``path``; when the block exits normally it replaces
    ``path`` (an existing folder is moved aside first and deleted after the swap), when it raises
    it is deleted and ``path`` is left as it was."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    prefix = temporary_prefix(p)
    tmp = Path(tempfile.mkdtemp(prefix=prefix, suffix=".tmp", dir=p.parent))
    os.chmod(tmp, _umask_mode(0o777))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old: Path | None = None
    if p.exists():
        old = Path(tempfile.mkdtemp(prefix=prefix, suffix=".old", dir=p.parent))
        os.replace(p, old / p.name)
    # between the two renames the target is missing; a process killed there leaves it in ".old",
    # which the next write's temporary_prefix puts back
    settled = old is None
    try:
        os.replace(tmp, p)
        settled = True
    except BaseException:
        if old is not None:
            os.replace(old / p.name, p)
            settled = True
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if old is not None and settled:  # never the only copy removed
            shutil.rmtree(old, ignore_errors=True)
    _sync_folder(p.parent)
