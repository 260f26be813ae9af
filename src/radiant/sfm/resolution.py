"""The resolution a device's SfM works at, chosen for SfM and not for training.

A device trains at ``downscale`` (e.g. 1/4 size), but SIFT on images that small finds too few
repeatable features to verify a pair (measured: 8 views of the test plane at 80×60 give 0
verified pairs; the same views at 320×240 give 28 pairs and 914 points). So the device loads its
images a second time, for SfM only, at up to ``max_image_size`` pixels on the long side and never
above the original. The points are triangulated in world coordinates, so they seed training at any
resolution.
"""

from __future__ import annotations

from collections.abc import Sequence

from radiant.data.camera import Camera

DEFAULT_MAX_IMAGE_SIZE = 1600
"""Long side, in pixels, of the images a device's SfM sees by default (``SfMOptions.max_image_size``)."""


def sfm_downscale(cameras: Sequence[Camera], max_image_size: int = DEFAULT_MAX_IMAGE_SIZE) -> float:
    """The factor (>= 1) by which full-size images of ``cameras`` are downscaled for SfM: the
    largest long side comes to at most ``max_image_size`` pixels; 1 when it already is (never
    upscaled). ``cameras`` are at their original size."""
    if max_image_size <= 0:
        raise ValueError(f"SfM image size must be positive, got {max_image_size}")
    if not cameras:
        return 1.0
    long_side = max(max(c.width, c.height) for c in cameras)
    return max(1.0, long_side / float(max_image_size))
