"""YAML as a system file is read: PyYAML's safe loader, a key given twice in one mapping refused, and
every error as one :class:`~radiant.plan._validate.PlanFileError` line naming the file, line and column."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from radiant.plan._validate import PlanFileError


def parse_strict_yaml(text: str, path: Path) -> Any:
    """The YAML document ``text`` (read from ``path``, which the errors name)."""
    try:
        return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except _DuplicateKey as exc:
        raise PlanFileError(f"{path}:{exc.line}: {exc.key!r} is given twice in one mapping") from None
    except yaml.MarkedYAMLError as exc:  # the line and column, not PyYAML's "<unicode string>"
        raise PlanFileError(_yaml_error(path, exc)) from None
    except yaml.YAMLError as exc:
        raise PlanFileError(f"{path}: not valid YAML: {exc}") from None


def _yaml_error(path: Path, exc: yaml.MarkedYAMLError) -> str:
    """``FILE:LINE:COLUMN: not valid YAML: problem (context, from line L)``."""
    mark = exc.problem_mark or exc.context_mark
    where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(path)
    context = ""
    if exc.context:
        line = f", from line {exc.context_mark.line + 1}" if exc.context_mark is not None else ""
        context = f" ({exc.context}{line})"
    return f"{where}: not valid YAML: {exc.problem or 'cannot be parsed'}{context}"


class _StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping (plain YAML keeps the last:
    a second ``edges:`` would silently replace the whole edge list, a second ``class:`` a device's class)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)  # type: ignore[no-untyped-call]
            if key in seen:
                raise _DuplicateKey(key, key_node.start_mark.line + 1)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


class _DuplicateKey(yaml.YAMLError):
    def __init__(self, key: object, line: int) -> None:
        super().__init__(f"key {key!r} twice, line {line}")
        self.key, self.line = key, line
