"""Device initialisation: coloured points from a device's own images and known poses (SfM), or a fallback."""

from radiant.sfm.fallback import estimate_depth_range, sample_frusta
from radiant.sfm.initialize import initialize_points
from radiant.sfm.options import (
    EXHAUSTIVE_MAX_IMAGES,
    MATCHERS,
    MATCHINGS,
    SfMInputError,
    SfMOptions,
    choose_matcher,
)
from radiant.sfm.resolution import DEFAULT_MAX_IMAGE_SIZE, sfm_downscale
from radiant.sfm.result import InitResult

__all__ = [
    "DEFAULT_MAX_IMAGE_SIZE",
    "EXHAUSTIVE_MAX_IMAGES",
    "MATCHERS",
    "MATCHINGS",
    "InitResult",
    "SfMInputError",
    "SfMOptions",
    "choose_matcher",
    "estimate_depth_range",
    "initialize_points",
    "sample_frusta",
    "sfm_downscale",
]
