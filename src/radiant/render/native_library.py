"""The native C++ rasterizer library (``_native/libradiant_raster.so``): loading, checks, threads
and instruction sets, and the buffer helpers its bindings share.

The library is a plain C ABI loaded with ctypes (:func:`library`); tensors are passed as
contiguous float32 (int32 for radii) CPU buffers (:func:`as_f32`, :func:`as_i32`, :func:`ptr`).
A missing, stale or unloadable library is a ``RuntimeError`` that says to run ``make native``;
there is no fall-back. The ops bound to torch autograd are :mod:`radiant.render.native` (projection,
rasterization, SH) and :mod:`radiant.render.native_loss` (the fused L1 + SSIM); the native Adam
step is bound by :mod:`radiant.train.adam`.

The tile kernels exist for AVX-512, AVX2 and plain scalar code; the library runs the best one
this CPU supports.  ``RADIANT_RASTER_ISA`` (``avx512``, ``avx2`` or ``scalar``), read when the
library is loaded, or :func:`set_isa` forces one (a ``RuntimeError`` / ``ValueError`` if the CPU
cannot run it).
"""

from __future__ import annotations

import ctypes
import os
import threading
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

NATIVE_DIR = Path(__file__).resolve().parent / "_native"
LIB_PATH = NATIVE_DIR / "libradiant_raster.so"
ABI_VERSION = 5
ISAS = ("avx512", "avx2", "scalar")
ISA_ENV = "RADIANT_RASTER_ISA"

_lib: ctypes.CDLL | None = None
_lib_lock = threading.Lock()

_f: Any = ctypes.c_float
_i: Any = ctypes.c_int
_p: Any = ctypes.c_void_p


def _load() -> ctypes.CDLL:
    global _lib
    if _lib is not None:
        return _lib
    with _lib_lock:
        if _lib is not None:
            return _lib
        if not LIB_PATH.exists():
            raise RuntimeError(
                f"native rasterizer library {LIB_PATH} is missing: build it with `make native` "
                "in the repository root (needs g++ with OpenMP)"
            )
        sources = [*NATIVE_DIR.glob("*.cpp"), *NATIVE_DIR.glob("*.h")]
        newest_src = max((p.stat().st_mtime for p in sources), default=0.0)
        if newest_src > LIB_PATH.stat().st_mtime:
            raise RuntimeError(
                f"native rasterizer library {LIB_PATH} is older than its sources: rebuild it with "
                "`make native` in the repository root"
            )
        try:
            lib = ctypes.CDLL(str(LIB_PATH))
        except OSError as err:
            raise RuntimeError(
                f"cannot load native rasterizer {LIB_PATH} ({err}); rebuild it with `make native`"
            ) from err
        if lib.rd_abi_version() != ABI_VERSION:
            raise RuntimeError(f"native rasterizer {LIB_PATH} has the wrong ABI; rebuild with `make native`")
        lib.rd_set_num_threads.argtypes = [_i]
        lib.rd_get_num_threads.restype = _i
        lib.rd_set_isa.argtypes = [ctypes.c_char_p]
        lib.rd_set_isa.restype = _i
        lib.rd_get_isa.restype = ctypes.c_char_p
        lib.rd_isa_supported.argtypes = [ctypes.c_char_p]
        lib.rd_isa_supported.restype = _i
        lib.rd_project_fwd.argtypes = [_i, _i] + [_p] * 6 + [_i, _i, _f, _f, _f, _f] + [_p] * 4
        lib.rd_project_bwd.argtypes = [_i, _i] + [_p] * 5 + [_i, _i, _f] + [_p] * 7
        lib.rd_raster_fwd.argtypes = [_i, _i, _i, _i, _i] + [_p] * 9
        lib.rd_raster_fwd.restype = _p
        lib.rd_raster_bwd.argtypes = [_p] * 9
        lib.rd_raster_bwd.restype = _i
        lib.rd_sh_fwd.argtypes = [_i] * 5 + [_p] * 6
        lib.rd_sh_bwd.argtypes = [_i] * 5 + [_p] * 9
        lib.rd_visible_rows.argtypes = [_i, _i, _p, _p]
        lib.rd_visible_rows.restype = _i
        lib.rd_blur_sep.argtypes = [_i, _i, _i, _i] + [_p] * 3
        lib.rd_l1_ssim_fwd.argtypes = [_i] * 5 + [_p] * 3 + [_f, _f, _i] + [_p] * 3
        lib.rd_l1_ssim_fwd.restype = _i
        lib.rd_l1_ssim_bwd.argtypes = [_i] * 4 + [_p] * 6
        lib.rd_ctx_free.argtypes = [_p]
        lib.rd_ctx_n_isect.argtypes = [_p]
        lib.rd_ctx_n_isect.restype = ctypes.c_int64
        lib.rd_ctx_n_blends.argtypes = [_p]
        lib.rd_ctx_n_blends.restype = ctypes.c_int64
        forced = os.environ.get(ISA_ENV)
        if forced:
            try:
                _select_isa(lib, forced)
            except ValueError as err:
                raise RuntimeError(f"{ISA_ENV}={forced!r}: {err}") from err
        _lib = lib
        return lib


def _select_isa(lib: ctypes.CDLL, name: str) -> None:
    rc = lib.rd_set_isa(name.encode())
    if rc == 1:
        raise ValueError(f"unknown instruction set {name!r}; choose one of {', '.join(ISAS)}")
    if rc == 2:
        have = [isa for isa in ISAS if lib.rd_isa_supported(isa.encode()) == 1]
        raise ValueError(f"this CPU cannot run the {name} kernels (it runs: {', '.join(have)})")


def loaded() -> ctypes.CDLL | None:
    """The library if it is loaded already, else None (for finalizers, which must not load it)."""
    return _lib


def library() -> ctypes.CDLL:
    """The loaded native library (``RuntimeError`` if it is missing or stale), for the modules that
    bind its functions."""
    return _load()


def is_available() -> bool:
    """Whether the native library is built and loadable."""
    try:
        _load()
    except RuntimeError:
        return False
    return True


def set_num_threads(n: int) -> None:
    """Number of OpenMP threads the native kernel uses (results do not depend on it)."""
    if n < 1:
        raise ValueError(f"number of threads must be >= 1, got {n}")
    _load().rd_set_num_threads(int(n))


def get_num_threads() -> int:
    """Number of OpenMP threads the native kernel uses."""
    return int(_load().rd_get_num_threads())


def available_isas() -> list[str]:
    """The instruction sets of the tile kernels this CPU runs, best first."""
    lib = _load()
    return [name for name in ISAS if lib.rd_isa_supported(name.encode()) == 1]


def get_isa() -> str:
    """The instruction set the tile kernels run on: ``avx512``, ``avx2`` or ``scalar``."""
    return str(_load().rd_get_isa().decode())


def set_isa(name: str) -> None:
    """Run the tile kernels on instruction set ``name`` (results differ between sets by rounding only)."""
    _select_isa(_load(), name)


def ptr(t: Tensor | None) -> int | None:
    """The buffer of a tensor made by _f32/_i32 or allocated here (contiguous, CPU)."""
    return None if t is None else t.data_ptr()


def _cpu_only(t: Tensor) -> None:
    if t.device.type != "cpu":
        raise ValueError(f"the native kernel needs CPU tensors, got one on {t.device}")


def as_f32(t: Tensor) -> Tensor:
    """``t`` as a contiguous float32 CPU tensor, itself when it already is one (most calls: no op)."""
    if t.dtype is torch.float32 and t.is_contiguous() and t.device.type == "cpu":
        return t
    _cpu_only(t)
    return t.detach().to(torch.float32).contiguous()


def as_i32(t: Tensor) -> Tensor:
    """``t`` as a contiguous int32 CPU tensor, itself when it already is one."""
    if t.dtype is torch.int32 and t.is_contiguous() and t.device.type == "cpu":
        return t
    _cpu_only(t)
    return t.detach().to(torch.int32).contiguous()

