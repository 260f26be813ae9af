"""Comma-separated option values: one reading for every command, typing mistakes refused."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from radiant.cli import main
from radiant.cli._lists import integers, names


def test_names_are_stripped_and_kept_in_order() -> None:
    assert names("--systems", " system2, system1 ") == ["system2", "system1"]


@pytest.mark.parametrize("text, why", [("", "at least one"), (" , ", "at least one"),
                                       ("a,,b", "empty entry"), ("a,b,", "empty entry"),
                                       ("a,b,a", "a twice")])
def test_names_refuse_empty_and_repeated_entries(text: str, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        names("--systems", text)


@pytest.mark.parametrize("text, why", [("1,,2", "empty entry"), ("1,x", "'x'"), ("0,1", ">= 1"),
                                       ("4,04", "a value twice"), ("2,2", "2 twice")])
def test_integers_refuse_what_is_not_a_list_of_distinct_counts(text: str, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        integers("--counts", text, minimum=1)


@given(st.sets(st.integers(0, 10**6), min_size=1, max_size=8))
def test_integers_read_back_what_was_written(values: set[int]) -> None:
    assert integers("--epochs", ",".join(map(str, values)), minimum=0) == sorted(values)


def test_the_commands_refuse_an_empty_entry_before_any_work(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                                            ) -> None:
    out = tmp_path / "out"
    runs = [["experiment", "fusion", "--scene", str(tmp_path), "--system", "system1", "--out", str(out),
             "--epochs", "1,,2"],
            ["experiment", "paper", "--scene", str(tmp_path), "--out", str(out), "--systems", "system1,,system2"],
            ["run", "--scene", str(tmp_path), "--system", "system1", "--out", str(out), "--profile-counts", "2,,4"],
            ["profile", "--scene", str(tmp_path), "--counts", "2,,4", "--out", str(out / "q.json")]]
    for argv in runs:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert "empty entry" in err and "Traceback" not in err, (argv, err)
    assert not out.exists()
