"""Atomic writes: strict JSON, nothing left behind on failure."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from radiant._atomic import write_json_atomic, write_text_atomic


def test_json_is_strict_and_numpy_aware(tmp_path):
    p = write_json_atomic(tmp_path / "a" / "x.json", {"nan": math.nan, "arr": np.arange(3), "f": np.float32(0.5)})
    assert json.loads(p.read_text()) == {"nan": None, "arr": [0, 1, 2], "f": 0.5}


def test_failed_write_keeps_old_file_and_leaves_no_temp(tmp_path):
    p = tmp_path / "x.json"
    write_text_atomic(p, "old")
    with pytest.raises(TypeError):
        write_json_atomic(p, {"bad": object()})
    assert p.read_text() == "old"
    assert [f.name for f in tmp_path.iterdir()] == ["x.json"]


def test_atomic_path_replaces_on_success_and_cleans_on_failure(tmp_path):
    from radiant._atomic import atomic_path

    p = tmp_path / "fig.png"
    p.write_bytes(b"old")
    with atomic_path(p) as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path
        tmp.write_bytes(b"new")
    assert p.read_bytes() == b"new"
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("boom")
    assert p.read_bytes() == b"new"
    assert [f.name for f in tmp_path.iterdir()] == ["fig.png"]


def test_atomic_directory_swaps_whole_folder(tmp_path):
    from radiant._atomic import atomic_directory

    d = tmp_path / "model"
    d.mkdir()
    (d / "a.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_directory(d) as tmp:
        (tmp / "b.txt").write_text("half")
        raise RuntimeError("boom")
    assert sorted(f.name for f in d.iterdir()) == ["a.txt"]
    with atomic_directory(d) as tmp:
        (tmp / "b.txt").write_text("new")
    assert sorted(f.name for f in d.iterdir()) == ["b.txt"]
    assert [f.name for f in tmp_path.iterdir()] == ["model"]


def test_atomic_files_get_the_permissions_of_a_plain_write(tmp_path):
    import os

    from radiant._atomic import atomic_directory, atomic_path, write_text_atomic

    umask = os.umask(0o022)
    try:
        with atomic_path(tmp_path / "a.png") as tmp:
            tmp.write_bytes(b"x")
        write_text_atomic(tmp_path / "b.json", "{}")
        with atomic_directory(tmp_path / "d") as d:
            (d / "f").write_text("x")
    finally:
        os.umask(umask)
    assert (tmp_path / "a.png").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "b.json").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "d").stat().st_mode & 0o777 == 0o755


def test_a_killed_process_s_temporaries_go_with_the_next_write_to_the_target(tmp_path):
    """SIGKILL leaves a write's temporary behind; the next write to the same target on this host
    removes those of processes that no longer run, and nothing of a live process or another target."""
    import os
    import subprocess
    import sys

    from radiant._atomic import atomic_directory, temporary_prefix, write_text_atomic

    code = ("import os, sys, tempfile; from pathlib import Path; from radiant._atomic import temporary_prefix\n"
            "t = Path(sys.argv[1]); fd, _ = tempfile.mkstemp(prefix=temporary_prefix(t / 'model.ply'), dir=t)\n"
            "os.write(fd, b'half a model'); tempfile.mkdtemp(prefix=temporary_prefix(t / 'scene'), dir=t)\n"
            "os.kill(os.getpid(), 9)")
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path)], check=False)
    assert done.returncode == -9
    left = sorted(f.name for f in tmp_path.iterdir())
    assert len(left) == 2 and all(".pid" in n for n in left)
    live = tmp_path / temporary_prefix(tmp_path / "model.ply").replace(f"pid{os.getpid()}", f"pid{os.getppid()}")
    live.write_text("a live process's")
    other = tmp_path / ".other.ply.pid1@somewhere-else.abc.tmp"
    other.write_text("another host's")
    write_text_atomic(tmp_path / "model.ply", "whole")
    names = {f.name for f in tmp_path.iterdir()}
    assert "model.ply" in names and live.name in names and other.name in names
    assert not any(n.startswith(".model.ply.") and n != live.name for n in names)
    assert any(n.startswith(".scene.") for n in names)  # another target's: left for its own next write
    with atomic_directory(tmp_path / "scene") as d:
        (d / "a.png").write_bytes(b"png")
    assert {f.name for f in tmp_path.iterdir()} == {"model.ply", "scene", live.name, other.name}


def test_an_output_in_a_folder_that_is_not_writable_is_refused_before_any_work(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Checked up front (``check_output``), so that a long job does not end in ``Permission denied``
    on a temporary name. ``os.access`` is what is asked: as root the permission bits would not stop
    the write, so the test makes ``os.access`` say no for one folder."""
    import os

    from radiant._atomic import check_output

    locked = tmp_path / "locked"
    locked.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **k: False if Path(p) == locked else real(p, mode, **k))
    for target, folder in ((locked / "m.ply", False), (locked / "run" / "deeper", True), (locked, True)):
        with pytest.raises(ValueError, match=rf"--out {target}: {locked} is not writable"):
            check_output(target, "--out", folder=folder)
    check_output(tmp_path / "free" / "m.ply", "--out")  # a missing folder under a writable one is fine
    check_output(tmp_path, "--out", folder=True)
    # a folder made beside its path and moved in place (atomic_directory): the one above must be writable
    (locked / "scene").mkdir()
    monkeypatch.setattr(os, "access", lambda p, mode, **k: Path(p) != locked)
    check_output(locked / "scene", "--out", folder=True)  # written into: its own folder counts
    with pytest.raises(ValueError, match=rf"--out {locked / 'scene'}: {locked} is not writable"):
        check_output(locked / "scene", "--out", folder=True, replaced=True)


def test_a_folder_swap_killed_between_its_renames_loses_nothing(tmp_path) -> None:
    """atomic_directory moves the old folder aside, then the new one in: a process killed between
    the two left the target missing and its only copy in a ".old" folder, and the next write's
    clean-up deleted both. The old folder is now put back first."""
    import subprocess
    import sys

    from radiant._atomic import _HOST, atomic_directory, temporary_prefix

    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = int(done.stdout)  # a process of this host that no longer runs
    target = tmp_path / "scene"
    old = tmp_path / f".scene.pid{dead}@{_HOST}.abcd.old"
    (old / "scene").mkdir(parents=True)
    (old / "scene" / "data.txt").write_text("the only copy")
    new = tmp_path / f".scene.pid{dead}@{_HOST}.efgh.tmp"
    new.mkdir()
    (new / "data.txt").write_text("new")
    temporary_prefix(target)
    assert (target / "data.txt").read_text() == "the only copy"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]  # the leftovers cleaned up after
    with atomic_directory(target) as d:  # and a swap still replaces it whole
        (d / "data.txt").write_text("replaced")
    assert (target / "data.txt").read_text() == "replaced" and sorted(p.name for p in tmp_path.iterdir()) == ["scene"]
