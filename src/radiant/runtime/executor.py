"""The two executors of the one pipeline (``runtime.pipeline``): they differ only in their runner.

- :class:`LocalExecutor`: every role a plain object in this process, called in turn (debugging,
  tests that need no Ray, the fusion experiment's re-fusions).
- :class:`RayExecutor` (``runtime.ray_runner``): every role a Ray actor on the node that offers its
  custom resource; devices train in parallel, edges fuse as soon as their own devices are done.
"""

from __future__ import annotations

from radiant.runtime.config import RunConfig
from radiant.runtime.pipeline import FusionOutcome, Log, Pipeline, print_log
from radiant.runtime.roles import Initializer
from radiant.runtime.runner import LocalRunner


class LocalExecutor(Pipeline):
    def __init__(self, config: RunConfig, log: Log = print_log, initializer: Initializer | None = None) -> None:
        super().__init__(config, LocalRunner(initializer), log)


def make_executor(config: RunConfig, log: Log = print_log, initializer: Initializer | None = None) -> Pipeline:
    """The executor ``config.executor`` names."""
    if config.executor == "ray":
        from radiant.runtime.ray_runner import RayRunner

        return Pipeline(config, RayRunner(config, log, initializer), log)
    return LocalExecutor(config, log, initializer)


__all__ = ["FusionOutcome", "LocalExecutor", "Pipeline", "RunConfig", "make_executor", "print_log"]
