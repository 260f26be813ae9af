"""Table II's privacy and scalability columns, derived from what ran (never typed in).

- **privacy**: the transport audit of the method's own run — no pixels crossed a tier and the
  cloud received no device-level camera assignment (``runtime.transport.Transport.audit``).
- **scalability**: whether a new area can be added without retraining the regions already built.
  For the hierarchical methods that is ``radiant extend`` (new edges, seam-only cloud fusion):
  "yes" only while that command exists. The Fed3DGS-style update folds one more device model into
  the global model by construction (``SequentialFusion.add``). The centralized model must be
  retrained on every image.
"""

from __future__ import annotations

import importlib.util

HIERARCHICAL = ("radiant", "even", "merge-camera", "merge-footprint")
METHODS = ("centralized", *HIERARCHICAL, "fed3dgs")


def privacy_of(audit: dict) -> bool:
    """True when the run's transport audit found no violation."""
    return bool(audit.get("ok")) and not audit.get("violations")


def extend_command_exists() -> bool:
    """``radiant extend``'s pipeline (``runtime.extend.ExtensionPipeline``) is installed. (The cli
    sits above this layer; the command is the thin shell over that pipeline, tested with it.)"""
    if importlib.util.find_spec("radiant.runtime.extend") is None:
        return False
    from radiant.runtime import extend

    return hasattr(extend, "ExtensionPipeline")


def scalability_of(method: str) -> tuple[bool, str]:
    """(scalable, why) for one of :data:`METHODS`."""
    if method in HIERARCHICAL:
        if extend_command_exists():
            return True, "radiant extend adds new edges' regions and retrains only the seam of the old model"
        return False, "no command adds a region to a finished run"
    if method == "fed3dgs":
        return True, "the sequential update folds a new device model into the global model, the rest untouched"
    if method == "centralized":
        return False, "a new area means retraining the one model on every image"
    raise ValueError(f"unknown method {method!r} (one of {', '.join(METHODS)})")
