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
    # Large blocks (over the old 32 MiB mmap limit) are still allocated, freed and reused correctly.
    for _ in range(3):
        a = torch.full((3_000_000, 4), 2.0)  # 48 MB
        assert float(a.sum()) == 24_000_000.0
        del a
