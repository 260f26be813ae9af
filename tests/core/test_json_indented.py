"""radiant._atomic.dumps_indented: json.dumps(indent=2) with scalar lists on one line."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from radiant._atomic import dumps_indented, write_json_atomic

_leaf = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text()
_doc = st.recursive(_leaf, lambda kids: st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=5), kids,
                                                                                      max_size=5), max_leaves=40)


@given(_doc)
def test_dumps_indented_reads_back_as_json_dumps(doc: object) -> None:
    assert json.loads(dumps_indented(doc)) == json.loads(json.dumps(doc))


def test_layout_is_indented_with_scalar_lists_on_one_line() -> None:
    text = dumps_indented({"a": [1, 2.5, None, "x"], "b": {"c": [[1, 2], [3, 4]], "d": [], "e": {}}})
    assert text == ('{\n  "a": [1, 2.5, null, "x"],\n  "b": {\n    "c": [\n      [1, 2],\n      [3, 4]\n'
                    '    ],\n    "d": [],\n    "e": {}\n  }\n}')


def test_non_finite_numbers_are_refused_and_written_as_null(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        dumps_indented({"x": [math.nan]})
    path = write_json_atomic(tmp_path / "d.json", {"x": [math.inf, 1.0]})
    assert json.loads(path.read_text()) == {"x": [None, 1.0]}
