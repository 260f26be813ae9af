"""Gaussians in spatial order: the permutation that sorts them along a Morton (Z-order) curve.

A view of a large scene sees a fifth of its Gaussians or less, and the per-Gaussian passes of a
training step (SH colours and their gradient, projection, the tile records) gather the visible
ones by index. In the trainer's order (SfM points, then clones and splits appended at every
densification) those are scattered over the whole model, so every gathered row misses the cache;
along a Morton curve the ground a view sees is a few hundred runs of consecutive indices.
Equivalent to ``numpy.argsort`` of the interleaved bits of the centres quantised on the cube
over their bounding box (``bits`` per axis; ties by index).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


def _spread(x: np.ndarray) -> np.ndarray:
    """Bits of x (< 2^21) moved to every third position (x = b20..b0 -> b20 0 0 b19 0 0 ... b0)."""
    x = x & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        x = (x | (x << np.uint64(shift))) & np.uint64(mask)
    return x


def morton_codes(points: np.ndarray, bits: int = 21) -> np.ndarray:
    """[N] uint64 Morton codes of points [N, 3], quantised to ``bits`` (1..21) per axis on the cube
    whose side is their bounding box's longest."""
    if not 1 <= bits <= 21:
        raise ValueError(f"morton_codes: bits must be in 1..21, got {bits}")
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"morton_codes: points must be [N, 3], got {p.shape}")
    if p.shape[0] == 0:
        return np.zeros(0, dtype=np.uint64)
    if not np.isfinite(p).all():
        raise ValueError("morton_codes: points must be finite")
    # one scale for the three axes (the box's longest side): a thin axis (an aerial scene's height)
    # then holds only low bits and the curve follows the ground, not every wobble in height
    lo, span = p.min(axis=0), float(np.ptp(p, axis=0).max())
    scale = ((1 << bits) - 1) / span if span > 0 else 0.0
    q = np.clip(np.floor((p - lo) * scale), 0, (1 << bits) - 1).astype(np.uint64)
    return _spread(q[:, 0]) | (_spread(q[:, 1]) << np.uint64(1)) | (_spread(q[:, 2]) << np.uint64(2))


def spatial_order(means: Tensor, bits: int = 21) -> Tensor:
    """The int64 permutation [N] (on the device of ``means``) that puts Gaussian centres ``means``
    [N, 3] in Morton order."""
    codes = morton_codes(means.detach().to("cpu", torch.float64).numpy(), bits)
    return torch.from_numpy(np.argsort(codes, kind="stable").astype(np.int64)).to(means.device)
