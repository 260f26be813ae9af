"""``radiant view``: a browser viewer (viser) of a 3DGS model or a run folder.

A client layer beside :mod:`radiant.cli`: it reads models (:mod:`radiant.gaussians`), scenes
(:mod:`radiant.data`) and plans (``plan.json``), and trains or plans nothing.
"""

from radiant.view.content import (
           GLOBAL_MODEL,
           ShownCamera,
           ShownRegion,
           ViewContent,
           ViewerError,
           load_view_content,
)
from radiant.view.server import Viewer, check_port, start_viewer
from radiant.view.splats import SplatArrays, splat_arrays

__all__ = ["GLOBAL_MODEL", "ShownCamera", "ShownRegion", "SplatArrays", "ViewContent", "Viewer", "ViewerError",
           "check_port", "load_view_content", "splat_arrays", "start_viewer"]
