"""A Ctrl-C that lands in a finaliser stops training all the same (radiant.errors, radiant.cli).

CPython cannot raise an exception out of ``__del__``: it prints "Exception ignored in ..." and
carries on. The native render context's ``__del__`` runs every training step, so about 3 % of
interrupts of a training loop were lost that way and the command trained on."""

from __future__ import annotations

import os
import random
import signal
import sys
import threading
import time

import pytest

from radiant import errors
from radiant.cli import keep_interrupts_from_finalisers
from radiant.errors import Terminated, keep_lost_interrupt, raise_lost_interrupt
from radiant.train.config import TrainConfig
from radiant.train.job import train_from_images
from radiant.train.warmup import _synthetic_views


class RaisesWhenCollected:
    def __init__(self, exc: BaseException) -> None:
        self.exc = exc

    def __del__(self) -> None:
        raise self.exc


@pytest.fixture
def hook(monkeypatch: pytest.MonkeyPatch) -> list[object]:
    """The command's hook over a recording one (restored after the test)."""
    seen: list[object] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: seen.append(u.exc_value))
    monkeypatch.setattr(errors, "_lost_interrupt", None)
    keep_interrupts_from_finalisers()
    return seen


@pytest.mark.parametrize("kind", [KeyboardInterrupt, Terminated])
def test_an_interrupt_raised_in_a_finaliser_is_raised_again_at_the_next_check(hook: list[object],
                                                                               kind: type) -> None:
    RaisesWhenCollected(kind())  # collected at once: its __del__ raises
    assert hook == []  # not printed as "Exception ignored"
    with pytest.raises(kind):
        raise_lost_interrupt()
    raise_lost_interrupt()  # once only


def test_other_unraisable_errors_go_to_the_hook_before(hook: list[object]) -> None:
    RaisesWhenCollected(ValueError("x"))
    assert [type(e) for e in hook] == [ValueError]
    raise_lost_interrupt()  # nothing kept


def test_training_stops_at_its_next_step_on_a_kept_interrupt(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(errors, "_lost_interrupt", None)
    cams, images = _synthetic_views(2, 32, 24)
    keep_lost_interrupt(KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        train_from_images(cams, images, TrainConfig(iters=50, num_threads=1), init="random", random_points=100)


@pytest.mark.slow
def test_ctrl_c_during_training_always_stops_it(hook: list[object]) -> None:
    """SIGINT at a random moment of a training loop, 30 times: each one stops it (without the hook,
    about one in thirty went to a finaliser and was lost)."""
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signals reach the main thread only")
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        cams, images = _synthetic_views(2, 64, 48)
        rng = random.Random(0)
        for trial in range(30):
            timer = threading.Timer(rng.uniform(0.02, 0.3), lambda: os.kill(os.getpid(), signal.SIGINT))
            timer.start()
            try:
                train_from_images(cams, images, TrainConfig(iters=2000, num_threads=1), init="random",
                                  random_points=300)
                time.sleep(1.0)  # (the signal lands before this ends, if it did not stop training)
                pytest.fail(f"trial {trial}: the interrupt was lost")
            except KeyboardInterrupt:
                pass
            finally:
                timer.join()
        assert not [e for e in hook if isinstance(e, KeyboardInterrupt)]
    finally:
        signal.signal(signal.SIGINT, previous)
