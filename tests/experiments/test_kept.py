"""The experiments' kept results (radiant.experiments.kept): reused only for their own key, and their
files named where the stage folder is now."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from radiant.experiments.kept import keep, load_kept, stage_key


def test_a_kept_result_is_reused_for_its_key_only_and_names_its_files_where_the_folder_now_is(
        tmp_path: Path) -> None:
    """A run kept with --out given relative (as typed), read from another working folder or after the
    experiment folder was copied: its model, latency and plan files are those of the folder it is read
    from (the Gantt charts of a copy were drawn from the original's files; from another folder, none)."""
    here = Path.cwd()
    os.chdir(tmp_path)
    try:
        d = Path("exp") / "runs" / "system1" / "radiant"  # relative, as `--out exp` gives it
        d.mkdir(parents=True)
        key = stage_key(method="radiant", seed=0)
        keep(d, key, {"psnr": 25.0, "model": str(d / "global.ply"), "latency_file": str(d / "latency.json"),
                      "plan_file": str(d / "plan.json"), "plan_figure": str(d / "plan.png"), "system": "system1"})
    finally:
        os.chdir(here)
    original = tmp_path / "exp" / "runs" / "system1" / "radiant"
    assert load_kept(original, stage_key(method="radiant", seed=1)) is None  # another key: not reused
    row = load_kept(original, key)
    assert row is not None and row["psnr"] == 25.0 and row["system"] == "system1"
    assert row["model"] == str(original / "global.ply") and row["latency_file"] == str(original / "latency.json")
    shutil.copytree(tmp_path / "exp", tmp_path / "copy")
    copied = tmp_path / "copy" / "runs" / "system1" / "radiant"
    row = load_kept(copied, key)
    assert row is not None
    assert {row[k] for k in ("model", "latency_file", "plan_file", "plan_figure")} == {
        str(copied / n) for n in ("global.ply", "latency.json", "plan.json", "plan.png")}
