"""The Gaussian model and its PLY I/O."""

from radiant.gaussians.model import SH_C0, GaussianModel, num_sh_bases, rgb_to_sh0, sh0_to_rgb
from radiant.gaussians.order import morton_codes, spatial_order
from radiant.gaussians.ply import PlyFormatError, load_ply, save_ply

__all__ = ["SH_C0", "GaussianModel", "PlyFormatError", "load_ply", "morton_codes", "num_sh_bases", "rgb_to_sh0",
           "save_ply", "sh0_to_rgb", "spatial_order"]
