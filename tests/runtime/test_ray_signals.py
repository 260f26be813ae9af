"""The driver's SIGTERM handler across ``ray.init`` (radiant.runtime.ray_runner.kept_sigterm_handler);
the real ray.init under a signal: tests/runtime/test_ray_run.py."""

from __future__ import annotations

import signal
import sys
from collections.abc import Iterator

import pytest

from radiant.runtime.ray_runner import kept_sigterm_handler


class Stopped(Exception):
    pass


def stop(signum: int, frame: object) -> None:
    raise Stopped(signum)


@pytest.fixture
def our_handler() -> Iterator[None]:
    before = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def test_the_handler_replaced_inside_is_ours_again_after(our_handler: None) -> None:
    with kept_sigterm_handler():
        signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(signum))  # as ray.init does
    assert signal.getsignal(signal.SIGTERM) is stop


def test_ray_init_s_exit_on_sigterm_goes_to_our_handler(our_handler: None) -> None:
    with pytest.raises(Stopped), kept_sigterm_handler():
        raise SystemExit(signal.SIGTERM)
    assert signal.getsignal(signal.SIGTERM) is stop


def test_another_exit_is_left_alone(our_handler: None) -> None:
    with pytest.raises(SystemExit) as info, kept_sigterm_handler():
        raise SystemExit(3)
    assert info.value.code == 3
