"""radiant._malloc: freed large blocks stay in the heap (glibc), idempotently."""

from __future__ import annotations

import sys

import pytest
import torch

from radiant._malloc import retain_freed_memory


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc setting")
def test_retain_freed_memory_applies_once_and_allocations_still_work() -> None:
    assert retain_freed_memory() is True
    assert retain_freed_memory() is True  # idempotent
    # Large blocks (over the old 32 MiB mmap limit) are still allocated, freed and reused correctly,
    # and from the heap: glibc's count of bytes in mmapped blocks does not grow while one is alive
    mmapped = _mmapped_bytes()
    for _ in range(3):
        a = torch.full((3_000_000, 4), 2.0)  # 48 MB
        assert float(a.sum()) == 24_000_000.0
        if mmapped is not None:
            assert _mmapped_bytes() - mmapped < 1 << 20
        del a


def _mmapped_bytes() -> int | None:
    """glibc's ``mallinfo2().hblkhd`` (bytes in blocks it mmapped), None without mallinfo2 (glibc < 2.33)."""
    import ctypes
    import ctypes.util

    class MallInfo2(ctypes.Structure):
        _fields_ = [(name, ctypes.c_size_t) for name in
                    ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
                     "fordblks", "keepcost")]

    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    if not hasattr(libc, "mallinfo2"):
        return None
    libc.mallinfo2.restype = MallInfo2
    return int(libc.mallinfo2().hblkhd)
