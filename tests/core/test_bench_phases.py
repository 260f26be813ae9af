"""The training benchmark holds each thread count for a phase of consecutive steps."""

import pytest

from radiant.bench.train_step import thread_phases


def test_thread_counts_alternate_by_phases_each_starting_untimed():
    sched = thread_phases((1, 2), steps=8, warm=2, phases=2)
    counts = [t for t, _ in sched]
    # two rounds of (1, 2), each phase 2 untimed + 4 timed steps
    assert counts == [1] * 6 + [2] * 6 + [1] * 6 + [2] * 6
    timed = [ok for _, ok in sched]
    assert timed == ([False] * 2 + [True] * 4) * 4
    # every count gets the same number of timed steps, the number asked for
    assert sum(ok for t, ok in sched if t == 1) == sum(ok for t, ok in sched if t == 2) == 8
    # the count changes only at a phase boundary: three switches in four phases
    assert sum(a != b for a, b in zip(counts, counts[1:], strict=False)) == 3


def test_a_single_count_runs_one_phase():
    sched = thread_phases((1,), steps=5, warm=3, phases=4)
    assert [t for t, _ in sched] == [1] * 8 and sum(ok for _, ok in sched) == 5


@pytest.mark.parametrize("args", [((), 4, 1, 1), ((1, 2), 0, 1, 1), ((1, 2), 4, -1, 1), ((1, 2), 4, 1, 0)])
def test_bad_schedules_are_refused(args):
    with pytest.raises(ValueError, match="thread_phases"):
        thread_phases(*args)


def test_bench_train_overrides_parse_flags_in_any_case() -> None:
    """``--set densify=False`` must turn the flag off (the string "False" is truthy)."""
    from radiant.bench.train import parse_overrides

    assert parse_overrides(["densify=False", "absgrad=true", "grow_grad2d=0.0004", "shN_lr=None"]) == {
        "densify": False, "absgrad": True, "grow_grad2d": 0.0004, "shN_lr": None}
    assert parse_overrides(["background=white"]) == {"background": "white"}
