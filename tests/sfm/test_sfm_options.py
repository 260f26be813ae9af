"""SfMOptions: one set of fields for the options object and initialize_points' keyword arguments."""

from __future__ import annotations

import dataclasses
import typing

import numpy as np
import pytest
from sfm_scenes import plane_scene

from radiant.sfm import SfMInputError, SfMOptions, initialize_points
from radiant.sfm.options import SfMKeywords


def test_keywords_and_fields_are_the_same() -> None:
    fields = {f.name: f.type for f in dataclasses.fields(SfMOptions)}
    keywords = typing.get_type_hints(SfMKeywords)
    assert list(keywords) == list(fields)
    hints = typing.get_type_hints(SfMOptions)
    assert all(keywords[name] == hints[name] for name in fields)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"matcher": "vocabtree"}, r"^initialize_points: matcher must be one of \('auto', 'exhaustive', 'spatial', "
                                   r"'sequential'\), got 'vocabtree'$"),
        ({"matching": "sift"}, r"^initialize_points: matching must be one of \('auto', 'colmap', 'guided'\), got 'sift'$"),
        ({"max_epipolar_error": 0.0}, r"^initialize_points: max_epipolar_error must be positive, got 0\.0$"),
        ({"min_points": -1}, r"^initialize_points: min_points must be >= 0, got -1$"),
        ({"max_points": 0}, r"^initialize_points: max_points must be positive, got 0$"),
        ({"num_threads": 0}, r"^initialize_points: num_threads must be positive, got 0$"),
        ({"min_track_length": 1}, r"^initialize_points: min_track_length must be >= 2, got 1$"),
        ({"max_features": 0}, r"^initialize_points: fallback_points, max_image_size, max_features and "
                              r"max_reproj_error must be positive$"),
    ],
)
def test_invalid_options_are_refused_on_construction(kwargs: dict, pattern: str) -> None:
    with pytest.raises(SfMInputError, match=pattern):
        SfMOptions(**kwargs)
    with pytest.raises(SfMInputError, match=pattern):  # replace() checks again
        dataclasses.replace(SfMOptions(), **kwargs)


def test_defaults_and_derived_values() -> None:
    o = SfMOptions()
    assert (o.matcher, o.matching, o.min_points, o.max_image_size, o.max_features) == ("auto", "auto", 100, 1600, 8192)
    assert o.track_length("colmap") == 2 and o.track_length("guided") == 3
    assert SfMOptions(min_track_length=4).track_length("guided") == 4
    assert SfMOptions(num_threads=3).threads == 3 and o.threads >= 1


def test_options_object_and_keywords_give_the_same_points() -> None:
    cameras, images, _ = plane_scene(n_views=4, width=96, height=72, seed=1)
    by_keywords = initialize_points(cameras, images, num_threads=1, seed=5, min_points=10)
    options = SfMOptions(num_threads=1, seed=5, min_points=10)
    by_object = initialize_points(cameras, images, options)
    # a keyword beside the object overrides that field
    overridden = initialize_points(cameras, images, SfMOptions(num_threads=1, seed=5, min_points=10_000), min_points=10)
    assert by_keywords.method == by_object.method == overridden.method == "sfm"
    for r in (by_object, overridden):
        np.testing.assert_array_equal(r.points, by_keywords.points)
        np.testing.assert_array_equal(r.colors, by_keywords.colors)


def test_unknown_keyword_is_named() -> None:
    cameras, images, _ = plane_scene(n_views=2, width=32, height=24, seed=0)
    with pytest.raises(TypeError, match=r"unknown option\(s\) \['max_pionts'\]"):
        initialize_points(cameras, images, max_pionts=5)  # type: ignore[call-arg]
