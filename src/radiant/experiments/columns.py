"""Table II's privacy and scalability columns, derived from what ran (never typed in).

- **privacy**: the transport audit of the method's own run — no pixels crossed a tier and the
  cloud received no device-level camera assignment (``runtime.transport.Transport.audit``).
- **scalability**: whether a new area can be added without retraining the regions already built.
  For the hierarchical methods that is ``radiant extend`` (new edges, seam-only cloud fusion):
  "yes" only when ``radiant experiment scalability`` ran in the experiment folder (``OUT/scalability``,
  which ``experiment paper`` runs) and met its quality checks (the old area unchanged within 0.1 dB,
  the new area and the seam no more than 0.5 dB below a full run from scratch). The Fed3DGS-style
  update folds one more device model into the global model by construction
  (``SequentialFusion.add``). The centralized model must be retrained on every image.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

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


def scalability_evidence(out: str | Path) -> Path:
    """Where ``radiant experiment scalability`` writes its result inside an experiment folder."""
    return Path(out) / "scalability" / "scalability.json"


def _extension_shown(evidence: Path | None) -> tuple[bool, str]:
    from radiant.experiments.scalability_report import quality_checks_met

    if evidence is None or not evidence.is_file():
        where = "" if evidence is None else f" (no {evidence})"
        return False, f"not shown: radiant experiment scalability has not run here{where}"
    try:
        doc = json.loads(evidence.read_text())
        met = quality_checks_met(doc)
        o, n, s = doc["old_area"], doc["new_area"], doc["seam_views"]
    except (ValueError, KeyError, TypeError) as exc:
        return False, f"not shown: {evidence} is not a scalability result ({exc})"
    figures = (f"old area {o['change_db']:+.2f} dB, new area {n['gap_db']:+.2f} dB and seam {s['gap_db']:+.2f} dB "
               "against a full run")
    if met:
        return True, f"radiant extend added a new area, retraining only the seam ({figures}; {evidence})"
    return False, f"radiant extend ran but missed its quality checks ({figures}; {evidence})"


def scalability_of(method: str, evidence: Path | None = None) -> tuple[bool, str]:
    """(scalable, why) for one of :data:`METHODS`; ``evidence``: the experiment folder's
    scalability result (:func:`scalability_evidence`), which the hierarchical methods need."""
    if method in HIERARCHICAL:
        if not extend_command_exists():
            return False, "no command adds a region to a finished run"
        return _extension_shown(evidence)
    if method == "fed3dgs":
        return True, "the sequential update folds a new device model into the global model, the rest untouched"
    if method == "centralized":
        return False, "a new area means retraining the one model on every image"
    raise ValueError(f"unknown method {method!r} (one of {', '.join(METHODS)})")
