"""Gaussian rasterization: ``rasterize(...)`` with native CPU, torch reference and gsplat backends.

See ``docs/render.md`` for conventions and the benchmark.
"""

from radiant.render.native_library import get_num_threads, is_available, set_num_threads
from radiant.render.rasterize import rasterize, resolve_backend, visible_rows

__all__ = ["rasterize", "resolve_backend", "visible_rows", "set_num_threads", "get_num_threads", "is_available"]
