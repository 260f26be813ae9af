"""The native kernel's instruction-set paths (AVX-512, AVX2, scalar): each one this CPU runs
passes the parity and determinism checks; selection and its errors."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch
from render_scenes import pile_scene, random_scene
from test_render_native import fwd_bwd
from test_render_parity import check_parity

from radiant.render import native_library

pytestmark = pytest.mark.skipif(not native_library.is_available(), reason="native library not built")

AVAILABLE = native_library.available_isas() if native_library.is_available() else []


@pytest.fixture
def isa(request: pytest.FixtureRequest) -> object:
    before = native_library.get_isa()
    native_library.set_isa(request.param)
    yield request.param
    native_library.set_isa(before)


@pytest.mark.parametrize("isa", AVAILABLE, indirect=True)
def test_parity_on_each_path(isa: str) -> None:
    assert native_library.get_isa() == isa
    check_parity(random_scene(90, n=600, C=2, width=45, height=37, sh_degree=2))
    check_parity(pile_scene(91, n=1500))
    check_parity(random_scene(92, n=300, C=2, width=37, height=21), render_mode="RGB+ED",
                 backgrounds=torch.tensor([[0.1, 0.2, 0.3], [1.0, 0.0, 0.5]]))  # fmt: skip


@pytest.mark.parametrize("isa", AVAILABLE, indirect=True)
def test_deterministic_across_thread_counts_on_each_path(isa: str) -> None:
    scene = random_scene(93, n=1500, C=2, width=70, height=50, sh_degree=1)
    before = native_library.get_num_threads()
    try:
        outs = [fwd_bwd(scene, t) for t in (1, 2, 4)]
    finally:
        native_library.set_num_threads(before)
    for a, b, c in zip(*outs, strict=True):
        assert torch.equal(a, b) and torch.equal(a, c)


def test_paths_agree_to_rounding() -> None:
    if len(AVAILABLE) < 2:
        pytest.skip(f"this CPU runs one path only ({AVAILABLE}): nothing to compare")
    scene = random_scene(94, n=800, C=1, width=48, height=40, sh_degree=3)
    before = native_library.get_isa()
    outs = {}
    try:
        for name in AVAILABLE:
            native_library.set_isa(name)
            outs[name] = fwd_bwd(scene, 1)
    finally:
        native_library.set_isa(before)
    ref = outs[AVAILABLE[-1]]
    for name, out in outs.items():
        for a, b in zip(out, ref, strict=True):
            assert (a - b).abs().max() <= 1e-4 * max(1.0, b.abs().max().item()), name


def test_default_is_the_best_path_and_bad_names_are_errors() -> None:
    assert AVAILABLE and AVAILABLE[-1] == "scalar"  # the portable path always runs
    if os.environ.get(native_library.ISA_ENV) is None:
        assert native_library.get_isa() == AVAILABLE[0]
    with pytest.raises(ValueError, match="unknown instruction set"):
        native_library.set_isa("sse9")
    for name in set(native_library.ISAS) - set(AVAILABLE):
        with pytest.raises(ValueError, match="cannot run"):
            native_library.set_isa(name)


def test_environment_variable_forces_a_path() -> None:
    code = "from radiant.render import native_library; print(native_library.get_isa())"
    env = dict(os.environ, **{native_library.ISA_ENV: "scalar"})
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "scalar"
    env[native_library.ISA_ENV] = "fast"
    bad = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert bad.returncode != 0 and native_library.ISA_ENV in bad.stderr and "unknown instruction set" in bad.stderr
