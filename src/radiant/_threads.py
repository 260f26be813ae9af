"""The bound on a thread count option (stdlib only, so every layer can check it).

A thread count far past any machine's cores is a typo, and a crash where it is used: asked for
100,000, the kernel's and torch's pools failed to map their stacks and the process died in a
segfault inside a library (``radiant train --threads 100000``). 1,024 is above the hardware
threads of any CPU made today and well below where the pools fail.
"""

from __future__ import annotations

MAX_THREADS = 1024


def threads_problem(n: int | None) -> str | None:
    """Why ``n`` is not a thread count (None: it is one, or None = the default)."""
    if n is None:
        return None
    if n <= 0:
        return f"must be positive, got {n}"
    if n > MAX_THREADS:
        return f"must be at most {MAX_THREADS} (a count past any machine's cores), got {n}"
    return None
