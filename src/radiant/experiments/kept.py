"""Finished experiment stages kept on disk, so that a rerun in the same folder redoes nothing done.

A stage (one method on one system, the centralized baseline, ...) writes ``DIR/result.json`` with
the digest of everything it was made from; a rerun whose digest matches reads it back instead of
running the stage. Device training is kept separately by the runtime (``RUNDIR/devices/``), so a
stage whose fusion changed still reuses its trained devices.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from radiant.runtime.store import fingerprint, write_json

RESULT = "result.json"


def stage_key(**parts: Any) -> str:
    return fingerprint(parts)


def system_identity(system_path: Path) -> dict[str, str]:
    """A system file by its path and content (an edited file is another system)."""
    p = Path(system_path)
    return {"system": str(p.resolve()), "system_text": p.read_text()}


def load_kept(stage_dir: Path, key: str) -> dict | None:
    """The kept result of the stage in ``stage_dir`` if it was made from ``key``; else None."""
    path = Path(stage_dir) / RESULT
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None  # a torn or hand-edited file is redone, not trusted
    if not isinstance(doc, dict) or doc.get("key") != key:
        return None
    result = doc.get("result")
    return relocated(result, Path(stage_dir)) if isinstance(result, dict) else None


#: The fields of a kept result that name a file of its own stage folder.
STAGE_FILES = ("model", "latency_file", "plan_file", "plan_figure")


def relocated(result: dict, stage_dir: Path) -> dict:
    """``result`` with its own files (:data:`STAGE_FILES`) named in ``stage_dir`` as it is now: the
    paths were written as the run's ``--out`` was given, so a later command from another folder, or
    on a moved or copied experiment folder, read no file or another folder's."""
    out = dict(result)
    for name in STAGE_FILES:
        if isinstance(out.get(name), str):
            out[name] = str(stage_dir / Path(out[name]).name)
    return out


def keep(stage_dir: Path, key: str, result: dict) -> dict:
    write_json(Path(stage_dir) / RESULT, {"key": key, "result": result})
    return result
