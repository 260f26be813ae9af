"""Comma-separated option values, read one way by every command.

An empty entry (``a,,b``, a trailing comma) or a repeated one is a typing mistake, not a
request: it is refused with the option's name rather than silently skipped.
"""

from __future__ import annotations


def names(option: str, text: str) -> list[str]:
    """``"system1, system2"`` -> ``["system1", "system2"]``: at least one, none empty, none twice."""
    items = [t.strip() for t in text.split(",")]
    if not any(items):
        raise ValueError(f"{option} must name at least one entry (got {text!r})")
    if not all(items):
        raise ValueError(f"{option} has an empty entry (got {text!r}: a doubled or trailing comma?)")
    repeated = sorted({t for t in items if items.count(t) > 1})
    if repeated:
        raise ValueError(f"{option} names {', '.join(repeated)} twice (got {text!r})")
    return items


def integers(option: str, text: str, *, minimum: int) -> list[int]:
    """``"4,8,16"`` -> ``[4, 8, 16]`` (sorted): whole numbers >= ``minimum``, none empty, none twice."""
    out = []
    for item in names(option, text):
        try:
            out.append(int(item))
        except ValueError:
            raise ValueError(f"{option} must be comma-separated integers (got {text!r}: {item!r})") from None
    if min(out) < minimum:
        raise ValueError(f"{option} must list integers >= {minimum} (got {text!r})")
    if len(set(out)) != len(out):  # "4,04" names one count twice
        raise ValueError(f"{option} names a value twice (got {text!r})")
    return sorted(out)
