"""Procedural texture primitives of the synthetic world: an integer hash and 2-D value noise."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def hash01(*ints: np.ndarray | int, salt: int = 0) -> np.ndarray:
    """A deterministic pseudo-random value in [0, 1) per integer tuple (64-bit mix hash)."""
    h: np.ndarray = np.asarray(np.uint64((0x9E3779B97F4A7C15 * (salt + 1)) & 0xFFFFFFFFFFFFFFFF))
    with np.errstate(over="ignore"):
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

    def __call__(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        xf = np.floor(x)
        yf = np.floor(y)
        fx = _smooth(x - xf)
        fy = _smooth(y - yf)
        xi = xf.astype(np.int64) & 255
        yi = yf.astype(np.int64) & 255
        x1 = (xi + 1) & 255
        y1 = (yi + 1) & 255
        t = self.table
        a = t[yi, xi] + (t[yi, x1] - t[yi, xi]) * fx
        b = t[y1, xi] + (t[y1, x1] - t[y1, xi]) * fx
        return a + (b - a) * fy

    def fbm(self, x: np.ndarray, y: np.ndarray, octaves: int = 4, base: float = 1.0) -> np.ndarray:
        """Fractal sum of ``octaves`` octaves, frequency ×2 and amplitude ×½ each; in [0, 1)."""
        total = np.zeros(np.shape(x))
        amp, norm, freq = 1.0, 0.0, base
        for o in range(octaves):
            # rotate and offset each octave so lattice axes do not line up between octaves
            c, s = math.cos(0.7 * o + 0.3), math.sin(0.7 * o + 0.3)
            total += amp * self((c * x - s * y) * freq + 17.3 * o, (s * x + c * y) * freq + 5.1 * o)
            norm += amp
            amp *= 0.5
            freq *= 2.0
        return total / norm
