"""Options of a device's SfM initialisation (:class:`SfMOptions`), checked when they are made."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TypedDict

from radiant._threads import threads_problem
from radiant.sfm.resolution import DEFAULT_MAX_IMAGE_SIZE

MATCHERS = ("auto", "exhaustive", "spatial", "sequential")
MATCHINGS = ("auto", "colmap", "guided")
EXHAUSTIVE_MAX_IMAGES = 50
"""``matcher="auto"`` matches all pairs up to this many images (≤ 1,225 pairs), spatially above."""


class SfMInputError(ValueError):
    """Bad input to ``initialize_points`` (mismatched sizes, empty lists, non-finite poses...)."""


@dataclass(frozen=True)
class SfMOptions:
    """How ``radiant.sfm.initialize_points`` finds points; every field is also one of its keyword
    arguments. Invalid values raise :class:`SfMInputError` on construction."""

    workdir: Path | str | None = None
    """Keep the PNGs, database and sparse model there (it must be empty or not exist); by default
    a private temporary folder is used and removed."""
    matcher: str = "auto"
    """Pairs to match: ``"exhaustive"`` (all pairs), ``"spatial"`` (each image with its
    ``spatial_neighbors`` nearest cameras by known centre), ``"sequential"`` (each image with the
    next ``sequential_overlap`` in list order, for video-like captures) or ``"auto"`` (exhaustive
    up to ``EXHAUSTIVE_MAX_IMAGES`` images, spatial above)."""
    matching: str = "auto"
    """``"colmap"`` (COLMAP's matcher and RANSAC verification), ``"guided"`` (matches restricted to
    ``max_epipolar_error`` pixels of the epipolar lines the known poses give, ``radiant.sfm.guided``)
    or ``"auto"`` (colmap, then guided if that left fewer than ``min_points``)."""
    min_points: int = 100
    """Fewer surviving triangulated points than this and points are sampled in the frusta instead
    (``method="fallback"``)."""
    max_points: int | None = None
    """Cap on the output, by a seeded random subset."""
    seed: int = 0
    """Seed of COLMAP's RANSAC and of every random choice here."""
    num_threads: int | None = None
    """COLMAP's threads (default: all cores)."""
    max_image_size: int = DEFAULT_MAX_IMAGE_SIZE
    """Images are downscaled for SIFT to at most this many pixels on the long side; a device loads
    its SfM images at this size from its originals, whatever it trains at (``radiant.sfm.resolution``)."""
    max_features: int = 8192
    """SIFT keypoints per image at most."""
    min_track_length: int | None = None
    """Images a triangulated point must be seen in to be kept (default 2 for colmap matches, 3 for
    guided ones: a pose-guided two-view match always triangulates consistently, right or wrong; a
    third view checks it)."""
    max_reproj_error: float = 2.0
    """Mean reprojection error, in pixels, a kept point may have."""
    max_epipolar_error: float = 2.0
    """Guided matching: pixels from the epipolar line a match may lie."""
    fallback_points: int = 10_000
    """Points the fallback produces (at least ``min_points``, at most ``max_points``)."""
    fallback_points_per_image: int | None = None
    """Where given, the fallback produces at most this many points per camera it is given (so
    ``min(fallback_points, fallback_points_per_image * cameras)``, still at least ``min_points``):
    the sampled density per image stays that of a larger set. ``radiant run`` gives its devices 1,000
    (docs/sfm.md)."""
    fallback_depth: tuple[float, float] | None = None
    """Fallback: the (near, far) camera depth range to sample in (default: estimated,
    ``radiant.sfm.fallback.estimate_depth_range``)."""
    spatial_neighbors: int = 20
    """``matcher="spatial"``: neighbours per image."""
    sequential_overlap: int = 10
    """``matcher="sequential"``: following images each image is matched with."""
    verbose: bool = False
    """Let COLMAP's INFO log lines through."""

    def __post_init__(self) -> None:
        if self.matcher not in MATCHERS:
            raise SfMInputError(f"initialize_points: matcher must be one of {MATCHERS}, got {self.matcher!r}")
        if self.matching not in MATCHINGS:
            raise SfMInputError(f"initialize_points: matching must be one of {MATCHINGS}, got {self.matching!r}")
        if not self.max_epipolar_error > 0:
            raise SfMInputError(
                f"initialize_points: max_epipolar_error must be positive, got {self.max_epipolar_error}")
        if self.min_points < 0:
            raise SfMInputError(f"initialize_points: min_points must be >= 0, got {self.min_points}")
        if self.max_points is not None and self.max_points <= 0:
            raise SfMInputError(f"initialize_points: max_points must be positive, got {self.max_points}")
        if (why := threads_problem(self.num_threads)) is not None:
            raise SfMInputError(f"initialize_points: num_threads {why}")
        if self.min_track_length is not None and self.min_track_length < 2:
            raise SfMInputError(f"initialize_points: min_track_length must be >= 2, got {self.min_track_length}")
        if self.fallback_points_per_image is not None and self.fallback_points_per_image <= 0:
            raise SfMInputError("initialize_points: fallback_points_per_image must be positive or None, "
                                f"got {self.fallback_points_per_image}")
        if self.fallback_points <= 0 or self.max_image_size <= 0 or self.max_features <= 0 or self.max_reproj_error <= 0:
            raise SfMInputError(
                "initialize_points: fallback_points, max_image_size, max_features and max_reproj_error must be positive")

    @property
    def threads(self) -> int:
        """``num_threads``, or every core when it is None."""
        return self.num_threads if self.num_threads is not None else (os.cpu_count() or 1)

    def track_length(self, matching: str) -> int:
        """``min_track_length``, or its default for ``matching`` (``"colmap"`` or ``"guided"``)."""
        if self.min_track_length is not None:
            return self.min_track_length
        return 3 if matching == "guided" else 2


class SfMKeywords(TypedDict, total=False):
    """:class:`SfMOptions`'s fields as keyword arguments of ``initialize_points`` (a test keeps the
    two in step)."""

    workdir: Path | str | None
    matcher: str
    matching: str
    min_points: int
    max_points: int | None
    seed: int
    num_threads: int | None
    max_image_size: int
    max_features: int
    min_track_length: int | None
    max_reproj_error: float
    max_epipolar_error: float
    fallback_points: int
    fallback_points_per_image: int | None
    fallback_depth: tuple[float, float] | None
    spatial_neighbors: int
    sequential_overlap: int
    verbose: bool


def choose_matcher(matcher: str, n_images: int) -> str:
    """The matcher ``matcher`` resolves to for ``n_images`` images (see ``EXHAUSTIVE_MAX_IMAGES``)."""
    if matcher not in MATCHERS:
        raise SfMInputError(f"initialize_points: matcher must be one of {MATCHERS}, got {matcher!r}")
    if matcher != "auto":
        return matcher
    return "exhaustive" if n_images <= EXHAUSTIVE_MAX_IMAGES else "spatial"
