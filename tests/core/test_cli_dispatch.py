"""The ``radiant`` dispatcher: every listed subcommand exists, and only the one that runs is imported."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from radiant.cli import SUBCOMMANDS, build_parser, command_of, main


def _subparsers(parser: argparse.ArgumentParser) -> argparse._SubParsersAction:  # type: ignore[type-arg]
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))


def test_every_subcommand_is_registered() -> None:
    # build_parser() with no argument imports every subcommand's module: a missing or broken
    # module fails here, not only when a user runs it.
    sub = _subparsers(build_parser())
    assert set(sub.choices) == set(SUBCOMMANDS)
    for name, parser in sub.choices.items():
        assert _runs(parser), f"radiant {name} (or one of its subcommands) sets no func"


def _runs(parser: argparse.ArgumentParser) -> bool:
    """The parser sets ``func``, or every one of its own subcommands does."""
    if parser.get_default("func") is not None:
        return True
    nested = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return bool(nested) and all(_runs(p) for a in nested for p in a.choices.values())


def test_listed_help_is_the_modules_own() -> None:
    """``radiant --help`` shows the registry's line; the module's parser must say the same."""
    listed = {a.dest: a.help for a in _subparsers(build_parser())._choices_actions}
    assert listed == {name: spec.help for name, spec in SUBCOMMANDS.items()}


def test_no_command_prints_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 1
    out = capsys.readouterr().out
    assert "COMMAND" in out
    for name, spec in SUBCOMMANDS.items():
        assert name in out and spec.help.split()[0] in out


def test_unknown_command_names_the_choices(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2
    assert "invalid choice: 'no-such-command'" in capsys.readouterr().err


def test_command_of() -> None:
    assert command_of(["plan", "--scene", "x"]) == "plan"
    assert command_of(["-h", "plan", "-h"]) == "plan"
    assert command_of(["--help"]) is None
    assert command_of([]) is None


def _modules_after(argv: list[str]) -> list[str]:
    """radiant.cli.* and heavy modules imported by ``radiant ARGV`` in a fresh interpreter."""
    code = (
        "import sys\n"
        "from radiant.cli import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        "import json\n"
        "mods = [m for m in sys.modules if m.startswith('radiant.cli.') or m in ('torch', 'matplotlib', 'pycolmap')]\n"
        "print('\\nMODULES=' + json.dumps(sorted(mods)))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return json.loads(res.stdout.rsplit("MODULES=", 1)[1])


def test_help_imports_no_subcommand_module() -> None:
    assert _modules_after(["--help"]) == []


def test_plan_help_imports_no_torch() -> None:
    # radiant plan shares radiant run's calibration options (radiant.cli.run, a light module, and
    # the comma-list reader it uses)
    assert _modules_after(["plan", "-h"]) == ["radiant.cli._lists", "radiant.cli.plan", "radiant.cli.run"]


def test_run_option_help_read_without_the_runtime() -> None:
    """The run options' help, read from runtime/config.py's text, is RunConfig's field docs."""
    from radiant.cli.run import run_config_docs
    from radiant.runtime.config import field_docs

    assert run_config_docs() == field_docs() and run_config_docs()


@pytest.mark.parametrize("command", ["run", "extend", "plan"])
def test_device_training_defaults_are_the_experiments(command: str) -> None:
    """`radiant run`, `extend` and `plan --calibrate` train devices as the experiments and the demo
    do: the per-image rule on the short schedule (the paper schedule's absolute step counts would
    leave a device of a few thousand steps densifying to its last step)."""
    args = {"run": ["run", "--scene", "S", "--system", "system1", "--out", "O"],
            "extend": ["extend", "--run", "R", "--scene", "S", "--system", "system1", "--out", "O"],
            "plan": ["plan", "--scene", "S", "--system", "system1", "--out", "P", "--calibrate"]}[command]
    parsed = build_parser().parse_args(args)
    assert parsed.schedule == "short" and parsed.step_rule == "per_image"


def test_fusion_adam_is_parsed_into_the_run_configuration() -> None:
    """`radiant run --fusion-adam visible` reaches RunConfig (its tiers: tests/runtime/test_calibration.py);
    torch's Adam is the default; another value is refused."""
    from radiant.cli.run import run_config_from_args

    base = ["run", "--scene", "S", "--system", "system1", "--out", "O"]
    assert build_parser().parse_args(base).fusion_adam == "dense"
    cfg = run_config_from_args(build_parser().parse_args([*base, "--fusion-adam", "visible"]))
    assert cfg.fusion_adam == "visible"
    with pytest.raises(SystemExit):
        build_parser().parse_args([*base, "--fusion-adam", "sparse"])



def test_experiment_fusion_passes_every_fusion_option_on(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`radiant experiment fusion`'s --aggregation, --fusion-adam and --sfm-fallback-per-image reach the
    run it makes (they were parsed and dropped), and its steps default to its own 0.015."""
    from radiant.cli import experiment, main
    from radiant.data.synth import make_synthetic_scene
    from radiant.experiments import fusion

    scene = make_synthetic_scene(tmp_path / "scene", seed=1, cameras=8, width=16, height=16, points=50,
                                 supersample=1)
    seen = []

    def record(cfg, epochs, centralized=True, **_kw):  # type: ignore[no-untyped-def]
        seen.append(cfg)
        return {"missing": []}

    monkeypatch.setattr(fusion, "run_fusion", record)
    base = ["experiment", "fusion", "--scene", str(scene), "--system", "system1", "--out", str(tmp_path / "f")]
    assert main([*base, "--aggregation", "paper", "--fusion-adam", "visible", "--sfm-fallback-per-image", "77"]) == 0
    assert main(base) == 0
    assert (seen[0].aggregation, seen[0].fusion_adam, seen[0].sfm_fallback_per_image) == ("paper", "visible", 77)
    assert (seen[1].aggregation, seen[1].fusion_adam, seen[1].steps_scaler) == (
        "owned", "dense", experiment.FUSION_STEPS_SCALER)
