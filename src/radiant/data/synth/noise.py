"""Procedural texture primitives of the synthetic world: an integer hash and 2-D value noise."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


def hash01(*ints: np.ndarray | int, salt: int | np.ndarray = 0) -> np.ndarray:
    """A deterministic pseudo-random value in [0, 1) per integer tuple (64-bit mix hash);
    ``salt`` (>= 0) may be an array too, one salt per tuple."""
    with np.errstate(over="ignore"):
        if np.ndim(salt):  # uint64 products wrap modulo 2^64, as the mask does for one salt
            h: np.ndarray = (np.asarray(salt).astype(np.uint64) + np.uint64(1)) * np.uint64(0x9E3779B97F4A7C15)
        else:
            h = np.asarray(np.uint64((0x9E3779B97F4A7C15 * (int(salt) + 1)) & 0xFFFFFFFFFFFFFFFF))
        for k, v in enumerate(ints):
            a = np.asarray(v).astype(np.int64).astype(np.uint64)
            h = h ^ (a * np.uint64(0xBF58476D1CE4E5B9) + np.uint64(0x94D049BB133111EB) * np.uint64(k + 1))
            h = (h ^ (h >> np.uint64(31))) * np.uint64(0xD6E8FEB86659FD93)
            h = h ^ (h >> np.uint64(32))
    return (np.asarray(h) >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def _smooth(f: np.ndarray) -> np.ndarray:
    return f * f * (3.0 - 2.0 * f)


@dataclass
class ValueNoise:
    """2-D value noise on a periodic 256² lattice of random values, smoothstep-interpolated."""

    table: np.ndarray  # [256, 256] float64 in [0, 1)

    @cached_property
    def _cells(self) -> np.ndarray:
        """Per lattice cell (row-major, [256², 4]): its corner value t00 and the difference
        t01 - t00, then t10 and t11 - t10, so an evaluation is one gather of adjacent values
        (same arithmetic as interpolating the four corners: the differences are the ones it
        would compute)."""
        t = self.table
        t1 = np.roll(t, -1, axis=0)  # t[y + 1, x], wrapping
        cells = [t, np.roll(t, -1, axis=1) - t, t1, np.roll(t1, -1, axis=1) - t1]
        return np.stack([c.ravel() for c in cells], axis=-1)

    def __call__(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        xf = np.floor(x)
        yf = np.floor(y)
        fx = _smooth(x - xf)
        fy = _smooth(y - yf)
        k = (yf.astype(np.int64) & 255) << 8
        k |= xf.astype(np.int64) & 255
        c = self._cells.take(k, axis=0)
        a = c[..., 1] * fx
        a += c[..., 0]  # t00 + (t01 - t00) fx
        b = c[..., 3] * fx
        b += c[..., 2]
        b -= a
        b *= fy
        b += a  # a + (b - a) fy
        return b

    def fbm(self, x: np.ndarray, y: np.ndarray, octaves: int = 4, base: float = 1.0) -> np.ndarray:
        """Fractal sum of ``octaves`` octaves, frequency ×2 and amplitude ×½ each; in [0, 1)."""
        total = np.zeros(np.shape(x))
        amp, norm, freq = 1.0, 0.0, base
        for o in range(octaves):
            # rotate and offset each octave so lattice axes do not line up between octaves
            c, s = math.cos(0.7 * o + 0.3), math.sin(0.7 * o + 0.3)
            u, v = c * x - s * y, s * x + c * y
            if freq != 1.0:  # (skipping exact no-ops: * 1.0, + 0.0, 0.0 + n)
                u, v = u * freq, v * freq
            if o:
                u, v = u + 17.3 * o, v + 5.1 * o
            n = self(u, v)
            total = n if o == 0 else total + amp * n
            norm += amp
            amp *= 0.5
            freq *= 2.0
        return total / norm
