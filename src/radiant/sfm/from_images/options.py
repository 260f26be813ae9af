"""Options of ``radiant scene from-images`` (:class:`FromImagesOptions`) and the matcher choice."""

from __future__ import annotations

from dataclasses import dataclass

from radiant._threads import threads_problem
from radiant.sfm.options import EXHAUSTIVE_MAX_IMAGES, MATCHERS, SfMOptions

CAMERA_MODELS = ("SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV", "SIMPLE_PINHOLE", "PINHOLE")
CAMERA_MODES = ("auto", "single", "per_image")
DEFAULT_SFM_MAX_IMAGE_SIZE = 3200
MIN_PHOTOS = 3
"""The smallest model the mapper keeps (COLMAP's default is 10, which would drop a small survey's
only model; a model of two photos is one pair, too weak to keep): fewer photos cannot make a scene."""
"""SIFT's long-side limit for the survey's SfM (COLMAP's own default): the one-off preprocessing
can afford more than a device's initialisation (1600)."""


@dataclass(frozen=True)
class FromImagesOptions:
    """How a folder of photos becomes a scene. Invalid values raise ValueError on construction."""

    matcher: str = "auto"
    """``"spatial"`` (each photo with its ``spatial_neighbors`` nearest by EXIF GPS), ``"sequential"``
    (each with the next ``sequential_overlap`` by name), ``"exhaustive"`` (all pairs) or ``"auto"``
    (:func:`choose_matcher`)."""
    camera_model: str = "SIMPLE_RADIAL"
    """COLMAP camera model the mapper estimates (focal length from EXIF when there is one)."""
    camera_mode: str = "auto"
    """Which photos share intrinsics: ``"auto"`` (COLMAP's rule: the photos of one EXIF camera
    model share one, a photo without one gets its own), ``"single"`` (one for all, which must then
    have one size) or ``"per_image"``."""
    max_image_size: int = DEFAULT_SFM_MAX_IMAGE_SIZE
    """SIFT runs on the photos downscaled to at most this long side (keypoints at full size)."""
    max_features: int = 8192
    """SIFT keypoints per photo at most."""
    spatial_neighbors: int = 20
    sequential_overlap: int = 10
    min_registered: float = 0.5
    """Fewer registered photos than this fraction (or than 3) is an error; more, but not all, is a
    warning naming the ones left out (``sfm.json`` lists them)."""
    use_gps: bool = True
    """Align the model to the photos' EXIF GPS (east-north-up metres) where at least 3 registered
    photos carry a fix that is not on one line; False: estimate up from the cameras instead."""
    num_threads: int | None = None
    """COLMAP's threads (default: every core)."""
    seed: int = 0
    verbose: bool = False
    """Let COLMAP's own log lines through."""

    def __post_init__(self) -> None:
        if self.matcher not in MATCHERS:
            raise ValueError(f"from-images: matcher must be one of {MATCHERS}, got {self.matcher!r}")
        if self.camera_model not in CAMERA_MODELS:
            raise ValueError(f"from-images: camera model must be one of {CAMERA_MODELS}, got {self.camera_model!r}")
        if self.camera_mode not in CAMERA_MODES:
            raise ValueError(f"from-images: camera mode must be one of {CAMERA_MODES}, got {self.camera_mode!r}")
        if not 0.0 <= self.min_registered <= 1.0:
            raise ValueError(f"from-images: min_registered must lie in [0, 1], got {self.min_registered}")
        for name in ("max_image_size", "max_features", "spatial_neighbors", "sequential_overlap"):
            if getattr(self, name) <= 0:
                raise ValueError(f"from-images: {name} must be positive, got {getattr(self, name)}")
        if (why := threads_problem(self.num_threads)) is not None:
            raise ValueError(f"from-images: num_threads {why}")
        if self.seed < 0:  # COLMAP takes a negative seed for "random": a scene that would not repeat
            raise ValueError(f"from-images: seed must be >= 0, got {self.seed}")

    def sfm_options(self, matcher: str) -> SfMOptions:
        """The device SfM's options for the stages both share (matching)."""
        return SfMOptions(matcher=matcher, num_threads=self.num_threads, seed=self.seed,
                          max_image_size=self.max_image_size, max_features=self.max_features,
                          spatial_neighbors=self.spatial_neighbors, sequential_overlap=self.sequential_overlap,
                          verbose=self.verbose)


def choose_matcher(matcher: str, n_photos: int, all_gps: bool, video_like: bool) -> tuple[str, str]:
    """The matcher for ``matcher`` and why: as asked; else ``spatial`` when every photo has GPS,
    ``exhaustive`` up to ``EXHAUSTIVE_MAX_IMAGES`` photos, ``sequential`` for video-like names,
    ``exhaustive`` otherwise (quadratic: pass a matcher for a large unordered set)."""
    if matcher != "auto":
        return matcher, "asked for"
    if all_gps:
        return "spatial", "every photo has EXIF GPS"
    if n_photos <= EXHAUSTIVE_MAX_IMAGES:
        return "exhaustive", f"{n_photos} photos (≤ {EXHAUSTIVE_MAX_IMAGES})"
    if video_like:
        return "sequential", "names are numbered like video frames"
    return "exhaustive", f"{n_photos} photos without GPS or frame numbers (all pairs)"
