"""The command's errors: one line naming the file and the problem, no traceback; stops are clean."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from radiant.cli import main


def test_paths_of_the_wrong_kind_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sys").mkdir()
    csv = tmp_path / "cams.csv"
    csv.write_text("a,0,0\nb,10,0\nc,0,10\nd,10,10\n")
    assert main(["plan", "--scene", str(csv), "--system", "sys", "--out", "p.json"]) == 2
    assert "sys: is a folder, not a system file" in capsys.readouterr().err
    (tmp_path / "plans").mkdir()
    assert main(["plan", "--scene", str(csv), "--system", "system1", "--out", "plans"]) == 2
    assert "--out plans: is a folder" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cams.csv", "plans", "sys"]  # no figure landed here
    (tmp_path / "afile").write_text("x")
    assert main(["scene", "synth", "--out", "afile/scene", "--cameras", "4", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("radiant scene: error: ") and "Traceback" not in err
    assert main(["plan", "--scene", str(csv), "--system", "system1", "--out", "p.json", "--calibrate"]) == 2
    assert "not a CSV of positions" in capsys.readouterr().err
    assert main(["scene", "synth", "--out", "s", "--fraction", "0.3"]) == 2
    assert "give --extend-of BASE" in capsys.readouterr().err


def test_a_key_given_twice_in_a_system_file_is_refused(tmp_path: Path) -> None:
    from radiant.plan.system import SHIPPED_SYSTEMS, SystemFileError, load_system, resolve_system_path

    text = resolve_system_path(SHIPPED_SYSTEMS[0]).read_text()
    twice = tmp_path / "twice.yaml"
    twice.write_text(text.replace("class: rtx4090, uplink: 7.5e6}", "class: rtx4090, uplink: 7.5e6, class: v100}", 1))
    with pytest.raises(SystemFileError, match=r"twice.yaml:\d+: 'class' is given twice in one mapping"):
        load_system(twice)
    edges = tmp_path / "edges.yaml"
    edges.write_text(text + "\nedges: []\n")
    with pytest.raises(SystemFileError, match=r"edges.yaml:\d+: 'edges' is given twice"):
        load_system(edges)
    load_system(resolve_system_path(SHIPPED_SYSTEMS[0]))  # the shipped file itself is fine


@pytest.mark.slow
@pytest.mark.parametrize("sig, code, how", [(signal.SIGTERM, 143, "SIGTERM"), (signal.SIGINT, 130, "Ctrl-C")])
def test_a_stopped_command_says_so_in_one_line(sig: int, code: int, how: str, tmp_path: Path) -> None:
    """SIGTERM (timeout, a scheduler) ends a command as Ctrl-C does: no crash dump from pycolmap's
    signal handler, no traceback, and an atomic output is not left half-written."""
    out = tmp_path / "scene"
    proc = subprocess.Popen([sys.executable, "-m", "radiant", "scene", "synth", "--out", str(out), "--cameras",
                             "600", "--width", "320", "--height", "240", "--workers", "1"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert proc.stderr is not None
    first = proc.stderr.readline()  # it has rendered its first images
    time.sleep(0.5)
    proc.send_signal(sig)
    out_text, rest = proc.communicate(timeout=120)
    err = first + rest
    assert proc.returncode == code, err
    assert f"radiant scene: interrupted ({how})" in err
    assert "Traceback" not in err and "*** Aborted" not in err and "stack trace" not in err
    assert not out.exists()


@pytest.mark.slow
def test_ctrl_c_at_a_terminal_stops_the_render_workers_quietly(tmp_path: Path) -> None:
    """A terminal sends Ctrl-C to the whole process group: each render worker printed a traceback
    of its own ("Process SpawnPoolWorker-2: ...") under the command's one line."""
    out = tmp_path / "scene"
    proc = subprocess.Popen([sys.executable, "-m", "radiant", "scene", "synth", "--out", str(out), "--cameras",
                             "600", "--width", "320", "--height", "240", "--workers", "2"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                            start_new_session=True)
    assert proc.stderr is not None
    first = proc.stderr.readline()  # it has rendered its first images
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGINT)
    _, rest = proc.communicate(timeout=120)
    err = first + rest
    assert proc.returncode == 130, err
    assert "radiant scene: interrupted (Ctrl-C)" in err
    assert "Traceback" not in err and "SpawnPoolWorker" not in err and "KeyboardInterrupt" not in err, err
    assert not out.exists()


def test_a_reader_that_stops_reading_is_not_an_error(tmp_path: Path) -> None:
    """`radiant plan ... | head -1`: the closed pipe ends the command quietly (exit 141, as a shell's
    SIGPIPE would), not with an error line."""
    csv = tmp_path / "cams.csv"
    csv.write_text("".join(f"c{i},{i % 10},{i // 10}\n" for i in range(100)))
    proc = subprocess.Popen([sys.executable, "-m", "radiant", "plan", "--scene", str(csv), "--system", "system2",
                             "--out", str(tmp_path / "p.json"), "--no-figures"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # before the command has written anything
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert "error" not in err and "Traceback" not in err


def test_outputs_and_options_a_command_cannot_use_are_refused_before_its_work(
        tiny_scene: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Each of these was found only once the training or the measurement was done (a bare
    ``[Errno 21] Is a directory`` and the work lost), or was a traceback or a crash."""
    import radiant.experiments.profiling as profiling
    import radiant.train as train

    def no_work(*a, **k):  # none of these may get as far as training or measuring
        raise AssertionError("the command worked before refusing its options")

    monkeypatch.setattr(train, "train_from_images", no_work)
    monkeypatch.setattr(profiling, "measure_points", no_work)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    (tmp_path / "dir.ply").mkdir()
    (tmp_path / "notprofiles.json").write_text('{"classes": 5}')
    scene = ["--scene", str(tiny_scene)]
    cases = [
        (["train", *scene, "--out", "m.ply", "--iters", "10", "--threads", "100000"], "at most 1024"),
        (["train", *scene, "--out", "dir.ply", "--iters", "10"], "--out dir.ply: is a folder"),
        (["train", *scene, "--out", "afile/m.ply", "--iters", "10"], "afile is a file, not a folder"),
        (["train", *scene, "--out", "m.ply", "--images", " "], "--images: an empty list"),
        (["profile", *scene, "--out", "p.json", "--counts", "2,3", "--steps-scaler", "0"], "--steps-scaler must be positive"),
        (["profile", *scene, "--out", "p.json", "--counts", "2,3", "--max-images", "0"], "--max-images must be a positive"),
        (["profile", *scene, "--out", "dir.ply", "--counts", "2,3"], "--out dir.ply: is a folder"),
        (["profile", *scene, "--out", "afile/p.json", "--counts", "2,3"], "afile is a file, not a folder"),
        (["profile", *scene, "--out", "notprofiles.json", "--counts", "2,3"], "not a profiles file"),
        (["plan", *scene, "--system", "system1", "--out", "afile/plan.json"], "afile is a file, not a folder"),
        (["run", *scene, "--system", "system1", "--out", "afile", "--executor", "local"], "--out afile: is a file"),
        (["run", *scene, "--system", "system1", "--out", "r", "--threads", "5000", "--executor", "local"],
         "--threads must be at most 1024"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (argv, err)
    assert not (tmp_path / "r").exists() and not (tmp_path / "m.ply").exists()


def test_an_interrupted_run_says_it_kept_work_only_where_its_folder_exists(tmp_path: Path) -> None:
    """A Ctrl-C during a run's calibration comes before its folder: nothing is kept, and the line said
    the finished work was."""
    import argparse

    from radiant.cli import interrupted_hint

    missing = argparse.Namespace(command="run", out=tmp_path / "run", resume=None)
    assert interrupted_hint(missing) == "; nothing was written yet"
    (tmp_path / "run").mkdir()
    assert "the finished work is kept in the run folder" in interrupted_hint(missing)
    assert "kept in the run folder" in interrupted_hint(argparse.Namespace(command="run", out=None, resume=tmp_path / "run"))
    assert interrupted_hint(argparse.Namespace(command="extend", out=tmp_path / "new")) == "; nothing was written yet"
    train = argparse.Namespace(command="train", out=tmp_path / "m.ply", resume=None, checkpoint_dir=None)
    assert "no checkpoint was written" in interrupted_hint(train)  # (and one that was: tests/train)
