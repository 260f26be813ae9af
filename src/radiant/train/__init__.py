"""The 3DGS trainer: configuration, optimisation loop with densification, checkpoints, rendering and evaluation."""

from radiant.train.checkpoint import CheckpointError, initial_model_from_checkpoint, load_checkpoint
from radiant.train.config import Schedule, TrainConfig, field_docs, parse_background
from radiant.train.densify import RadiantDefaultStrategy
from radiant.train.evaluate import evaluate, iter_renders, quantized, render_views, to_uint8
from radiant.train.job import TrainedModel, train_from_images
from radiant.train.state import TrainState
from radiant.train.trainer import (
    TrainResult,
    TrainView,
    scene_extent_of,
    set_threads,
    train_gaussians,
)

__all__ = [
    "CheckpointError",
    "RadiantDefaultStrategy",
    "Schedule",
    "TrainConfig",
    "TrainResult",
    "TrainState",
    "TrainView",
    "TrainedModel",
    "evaluate",
    "field_docs",
    "initial_model_from_checkpoint",
    "iter_renders",
    "load_checkpoint",
    "parse_background",
    "quantized",
    "render_views",
    "scene_extent_of",
    "set_threads",
    "to_uint8",
    "train_from_images",
    "train_gaussians",
]
