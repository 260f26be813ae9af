"""Figure saving shared by every layer that draws (plans, run reports, experiments).

A base module like :mod:`radiant._atomic`: it imports neither torch nor matplotlib at module
level, so ``radiant.plan`` stays light.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

from radiant._atomic import atomic_path


class SavableFigure(Protocol):
    """What :func:`save_figure` needs of a figure (a ``matplotlib.figure.Figure``)."""

    def savefig(self, fname: str | Path, *, dpi: float, bbox_inches: str) -> None: ...


def save_figure(fig: SavableFigure, path: str | Path, *, dpi: float = 110) -> Path:
    """Write ``fig`` to ``path`` (format from its suffix, tight bounding box) atomically: a reader
    sees the old image or the new one, and a failed save leaves nothing behind."""
    p = Path(path)
    with atomic_path(p) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    return p
