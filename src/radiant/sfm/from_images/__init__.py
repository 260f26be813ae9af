"""The survey's preprocessing: a folder of photos -> an undistorted COLMAP scene in GPS metres.

``radiant scene from-images`` (:func:`scene_from_images`). Unlike the rest of :mod:`radiant.sfm`
(a device's initialisation from its own images), this is the one place where all the photos meet:
it makes the poses the privacy-preserving pipeline starts from (docs/sfm.md).
"""

from radiant.sfm.from_images.options import CAMERA_MODELS, CAMERA_MODES, FromImagesOptions, choose_matcher
from radiant.sfm.from_images.pipeline import PHASES, scene_from_images

__all__ = ["CAMERA_MODELS", "CAMERA_MODES", "PHASES", "FromImagesOptions", "choose_matcher", "scene_from_images"]
