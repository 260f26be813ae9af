"""Keep freed large blocks in the process heap instead of returning them to the OS (glibc).

glibc serves every allocation above its mmap threshold (at most 32 MiB) with a fresh ``mmap``
and gives it back with ``munmap`` on free. A training step allocates its gradients and
temporaries anew each step (N × 59 floats of gradients alone: 47 MiB at 200k Gaussians), so
every step paid for the first touch of each of those pages again: measured on the 2-core
development machine, ``torch.zeros(200000, 15, 3)`` takes 10.7 ms with the default and 3.0 ms
with the heap kept (``torch.Tensor.zero_`` on an existing buffer: 1.2 ms).

:func:`retain_freed_memory` turns large-block ``mmap`` off (``M_MMAP_MAX = 0``) and raises the
trim threshold, so freed memory is reused by the next step. The resident size then stays at its
high-water mark instead of shrinking between steps, which a training process reaches anyway.
It changes nothing on other C libraries (the calls are skipped) and is idempotent.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_TRIM_THRESHOLD_BYTES = 1 << 30

_applied: bool | None = None


def retain_freed_memory() -> bool:
    """Apply the setting once per process; True if the C library accepted it."""
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (e.g. musl has no mallopt)
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    _applied = bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD_BYTES))
    return _applied
