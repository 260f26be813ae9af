"""Words in the messages and reports: a count with its noun in the right number."""

from __future__ import annotations


def counted(n: float, noun: str, plural: str | None = None) -> str:
    """``"1 camera"``, ``"3 cameras"`` (``plural`` where it is not ``noun + "s"``)."""
    return f"{n:g} {noun if n == 1 else plural or noun + 's'}"
