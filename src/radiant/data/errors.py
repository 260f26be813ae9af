"""The error raised for unusable scene input (a ValueError naming the file and the problem)."""

from __future__ import annotations

from pathlib import Path


class SceneError(ValueError):
    """A scene on disk cannot be used: missing or unreadable files, an inconsistent model,
    non-finite poses, images that disagree with their cameras, or no cameras at all.

    The message always starts with the offending file or folder, and for a line of a text file
    with its 1-based line number (``path:line: problem``, as compilers write it).
    """

    def __init__(self, path: str | Path, problem: str, *, line: int | None = None) -> None:
        self.path = Path(path)
        self.problem = problem
        self.line = line
        super().__init__(f"{path}: {problem}" if line is None else f"{path}:{line}: {problem}")

    def __reduce__(self) -> tuple:
        # pickled with its own fields (the default passes only the message to __init__): a device's
        # SceneError must reach the driver of a Ray run as itself, not as an UnserializableException
        return (_scene_error, (str(self.path), self.problem, self.line))


def _scene_error(path: str, problem: str, line: int | None) -> SceneError:
    return SceneError(path, problem, line=line)
