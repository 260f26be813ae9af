"""Suite-wide settings: caches go into the test session's temporary folder, never the user's home."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest


@pytest.fixture(scope="session", autouse=True)
def _private_radiant_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """``$RADIANT_CACHE_DIR`` (undistorted copies of distorted COLMAP scenes) in a temporary folder."""
    previous = os.environ.get("RADIANT_CACHE_DIR")
    os.environ["RADIANT_CACHE_DIR"] = str(tmp_path_factory.mktemp("radiant-cache"))
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("RADIANT_CACHE_DIR", None)
        else:
            os.environ["RADIANT_CACHE_DIR"] = previous
