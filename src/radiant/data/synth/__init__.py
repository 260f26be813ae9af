"""The synthetic aerial scene: a procedural town on hilly terrain, ray cast in numpy, as COLMAP.

It is Radiant's embedded default and a small stand-in for Mill-19 (docs/synth.md). The package:

* :mod:`~radiant.data.synth.world`: the world of one seed, a smooth terrain height field, a road
  grid splitting the land into town blocks, crop fields, meadows and forest, and buildings
  (convex prisms with flat or gable roofs) in the town blocks;
* :mod:`~radiant.data.synth.raycast`: rays against terrain and buildings, images by supersampling,
  which views see a point;
* :mod:`~radiant.data.synth.shading`: surface colours from the 3-D point, Lambert shading;
* :mod:`~radiant.data.synth.survey`: the lawn-mower camera flight and the test split;
* :mod:`~radiant.data.synth.scene`: :func:`make_synthetic_scene`, which renders a survey and writes
  the scene folder (images, COLMAP model with tracks, ``split.json``, ``scene.json``).
"""

from radiant.data.synth.scene import GENERATOR_VERSION, made_with, make_synthetic_scene
from radiant.data.synth.survey import Survey, held_out_views, plan_survey
from radiant.data.synth.world import SyntheticWorld

__all__ = [
    "GENERATOR_VERSION",
    "Survey",
    "SyntheticWorld",
    "held_out_views",
    "made_with",
    "make_synthetic_scene",
    "plan_survey",
]
