import copy
import json
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import yaml
from plan_testlib import lawnmower, system_doc

from radiant.plan import SystemFileError, fit_profile, load_system, parse_system, write_json_atomic


def _edge(name: str = "e0", cls: str = "fast", dev: str | None = None) -> dict:
    return {"name": name, "position": [0.0, 0.0], "uplink": 1e7, "aggregate_s": [1.0, 0.1],
            "devices": [{"name": dev or f"{name}-d0", "class": cls, "uplink": 1e6}]}


@pytest.mark.parametrize("name", ["system1.yaml", "system2.yaml"])
def test_shipped_systems_load(name: str) -> None:
    with resources.as_file(resources.files("radiant") / "systems" / name) as p:
        s = load_system(p)
    assert len(s.edges) == (3 if name == "system1.yaml" else 4)
    assert {c for c in s.classes} >= {"rtx4090", "rtx3090ti", "v100", "rtx2080ti"}
    assert s.classes["rtx2080ti"].speed < s.classes["rtx3090ti"].speed < 1.0
    pos = s.edge_positions(lawnmower())
    assert pos.shape == (len(s.edges), 2)
    assert np.all(np.abs(pos) <= 50.0)


def test_derived_class_is_scaled() -> None:
    s = parse_system(system_doc([_edge()]), "x.yaml")
    fast, slow = s.classes["fast"], s.classes["slow"]
    assert slow.train_s.coeffs == pytest.approx(tuple(c / 0.3 for c in fast.train_s.coeffs))
    assert slow.model_bytes == fast.model_bytes


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d["edges"][0]["devices"][0].update({"class": "nope"}), "edges[0] (e0).devices[0].class"),
    (lambda d: d["classes"]["fast"].update({"train_s": [1.0, -2.0]}), "classes.fast.train_s[1]"),
    (lambda d: d["classes"]["fast"].update({"init_s": [float("nan")]}), "classes.fast.init_s[0]"),
    (lambda d: d["classes"]["fast"].update({"model_bytes": [float("inf")]}), "classes.fast.model_bytes[0]"),
    (lambda d: d["edges"].append(_edge("e0", dev="zz")), "edges[1].name"),
    (lambda d: d["edges"].append(_edge("e1", dev="e0-d0")), "edges[1] (e1).devices[0].name"),
    (lambda d: d["edges"][0].update({"devices": []}), "edges[0] (e0).devices"),
    (lambda d: d["edges"][0].pop("uplink"), "edges[0] (e0)"),
    (lambda d: d["edges"][0].update({"uplink": 0}), "edges[0] (e0).uplink"),
    (lambda d: d["classes"]["slow"].update({"derive": "ghost"}), "classes.slow.derive"),
    (lambda d: d["classes"].update({"a": {"derive": "b", "speed": 1}, "b": {"derive": "a", "speed": 1}}),
     "derive"),
    (lambda d: d["arp"].update({"threshold": -1}), "arp.threshold"),
    # overflowed to inf in the planner's sums and scalings: an AssertionError, until session 25
    (lambda d: d["classes"]["fast"].update({"train_s": [1e308, 9.0]}), "classes.fast.train_s[0]: 1e+308 is beyond"),
    (lambda d: d["classes"]["slow"].update({"speed": 1e-320}), "classes.slow.speed: must be between"),
    (lambda d: d.update({"bogus": 1}), "top level"),
])
def test_invalid_files_name_the_field(mutate, field: str) -> None:
    doc = copy.deepcopy(system_doc([_edge()]))
    mutate(doc)
    with pytest.raises(SystemFileError) as info:
        parse_system(doc, "bad.yaml")
    msg = str(info.value)
    assert msg.startswith("bad.yaml: ") and field in msg, msg


@pytest.mark.parametrize("where, name, problem", [
    ("edge", "../../escaped", "not a usable name"),
    ("device", "/tmp/abs", "not a usable name"),
    ("device", "..", "not a usable name"),
    ("edge", "", "not a usable name"),
    ("edge", ".hidden", "not a usable name"),
    ("device", "a b", "not a usable name"),
    ("device", "x" * 101, "not a usable name"),
    ("edge", None, "must be a string"),
    ("device", 5, "must be a string"),
    ("device", [1], "must be a string"),
    ("edge", "cloud", "the cloud's name"),
])
def test_edge_and_device_names_must_be_usable_as_file_names(where: str, name: object, problem: str) -> None:
    """A role's name is a folder and a file of the run (devices/NAME/, edge_models/NAME.ply): one
    with a slash or '..' wrote outside the run folder."""
    doc = copy.deepcopy(system_doc([_edge()]))
    target = doc["edges"][0] if where == "edge" else doc["edges"][0]["devices"][0]
    target["name"] = name
    field = "edges[0].name" if where == "edge" else ".devices[0].name"
    with pytest.raises(SystemFileError) as info:
        parse_system(doc, "bad.yaml")
    msg = str(info.value)
    assert msg.startswith("bad.yaml: ") and field in msg and problem in msg, msg
    parse_system(copy.deepcopy(system_doc([_edge("Region_2.a", dev="inst1-gpu0.B_7")])), "ok.yaml")


def test_edge_far_outside_the_scene_is_an_error() -> None:
    s = parse_system(system_doc([_edge(), {**_edge("e1"), "position": [1e4, 0.0],
                                           "devices": [{"name": "x", "class": "fast", "uplink": 1}]}]), "far.yaml")
    with pytest.raises(SystemFileError, match=r"far.yaml: edges\[1\] \(e1\).position .* far outside"):
        s.edge_positions(lawnmower())
    s2 = parse_system(system_doc([_edge(), {**_edge("e1"), "position": [55.0, 0.0],
                                            "devices": [{"name": "x", "class": "fast", "uplink": 1}]}]), "near.yaml")
    s2.edge_positions(lawnmower())  # just outside the cameras is fine


def test_same_position_is_an_error() -> None:
    s = parse_system(system_doc([_edge(), {**_edge("e1"), "devices": [{"name": "x", "class": "fast",
                                                                       "uplink": 1}]}]), "dup.yaml")
    with pytest.raises(SystemFileError, match="same position"):
        s.edge_positions(lawnmower())


def test_classes_from_profiles_file(tmp_path: Path) -> None:
    k = [8, 16, 32]
    points = {"k": k, "train_s": [10 + 2 * x for x in k], "init_s": [1 + 0.1 * x for x in k],
              "model_bytes": [1e5 * x for x in k], "aggregate_s": [2 + 0.5 * x for x in k]}
    write_json_atomic(tmp_path / "profiles.json", {"host": "host", "classes": {"host": fit_profile(points)}})
    doc = {"profiles": "profiles.json",
           "classes": {"gpu": {"derive": "host", "speed": 0.5}},
           "edges": [{"name": "e0", "position": [0, 0], "uplink": 1e7, "aggregate_s": {"from_class": "gpu"},
                      "devices": [{"name": "d0", "class": "gpu", "uplink": 1e6},
                                  {"name": "d1", "class": "host", "uplink": 1e6}]}]}
    (tmp_path / "sys.yaml").write_text(yaml.safe_dump(doc))
    s = load_system(tmp_path / "sys.yaml")
    gpu = s.classes["gpu"]
    assert gpu.train_s.at(10) == pytest.approx(2 * (10 + 20), rel=1e-6)
    assert gpu.model_bytes.at(10) == pytest.approx(1e6, rel=1e-6)
    assert s.edges[0].aggregate_s.at(10) == pytest.approx(2 * (2 + 5), rel=1e-6)
    doc["profiles"] = "missing.json"
    (tmp_path / "sys2.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(SystemFileError, match="profiles"):
        load_system(tmp_path / "sys2.yaml")
    json.loads((tmp_path / "profiles.json").read_text())  # valid strict JSON


def test_missing_and_invalid_yaml(tmp_path: Path) -> None:
    with pytest.raises(SystemFileError, match="not found"):
        load_system(tmp_path / "nope.yaml")
    (tmp_path / "bad.yaml").write_text("edges: [\n")
    with pytest.raises(SystemFileError, match="not valid YAML"):
        load_system(tmp_path / "bad.yaml")
    (tmp_path / "colon.yaml").write_text("cloud: {}\nedges:\n  - name: [a\n    uplink: 1\n")
    with pytest.raises(SystemFileError, match=r"colon\.yaml:4:11: not valid YAML: expected ',' or '\]', but got ':' "
                                              r"\(while parsing a flow sequence, from line 3\)$") as info:
        load_system(tmp_path / "colon.yaml")
    assert "<unicode string>" not in str(info.value)
    (tmp_path / "bin.yaml").write_bytes(b"\x89PNG\x00\xff")  # named, not "'utf-8' codec can't decode"
    with pytest.raises(SystemFileError, match=r"bin\.yaml: not a text file \(a system file is YAML\)$"):
        load_system(tmp_path / "bin.yaml")


def test_a_profiles_file_that_is_not_json_text_is_named(tmp_path: Path) -> None:
    from radiant.plan import load_profiles

    with pytest.raises(ValueError, match=r"is a folder, not a profiles file"):
        load_profiles(tmp_path)
    (tmp_path / "bin.json").write_bytes(b"\x80\x81\x00binary")
    with pytest.raises(ValueError, match=r"bin\.json: not a text file"):
        load_profiles(tmp_path / "bin.json")
    (tmp_path / "bad.json").write_text("{nope")
    with pytest.raises(ValueError, match=r"bad\.json: not valid JSON"):
        load_profiles(tmp_path / "bad.json")


def test_fusions_the_file_gives_no_cost_are_listed() -> None:
    """The plan prices them at 0 s; `radiant plan` and an assumed-profile run say so."""
    doc = copy.deepcopy(system_doc([_edge(), {**_edge("e1"), "position": [5.0, 0.0]}]))
    doc["edges"][1].pop("aggregate_s")
    doc["cloud"] = {"fusion": "aggregate", "epochs": 2}
    assert parse_system(doc, "x.yaml").unpriced_fusions() == ["e1", "cloud"]
    assert parse_system(doc, "x.yaml").unpriced_note() == ("x.yaml gives no aggregate_s for e1, cloud: the plan "
                                                         "prices those fusions at 0 s")
    doc["cloud"]["fusion"] = "merge"  # a merge costs ~nothing: not a missing price
    doc["edges"][1]["aggregate_s"] = [0.0, 0.5]
    assert parse_system(doc, "x.yaml").unpriced_fusions() == [] and parse_system(doc, "x.yaml").unpriced_note() is None
