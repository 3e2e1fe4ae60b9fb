"""Interruption: a first signal inside a deferred region is only recorded, anywhere else (or a second one)
it raises; handlers are restored and the record forgotten after the command. Real signals are sent
to this process with ``os.kill``."""
from __future__ import annotations

import os
import signal
import threading

import pytest

from forcectl.errors import Interrupted
from forcectl.util import interrupt


def _send(sig=signal.SIGINT):
    os.kill(os.getpid(), sig)


def test_a_signal_outside_a_deferred_region_raises_at_once_with_its_number():
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with interrupt.handlers():
        with pytest.raises(Interrupted) as e:
            _send(signal.SIGTERM)
        assert e.value.signum == signal.SIGTERM
        assert interrupt.received == signal.SIGTERM
    assert interrupt.received is None  # forgotten after the command
    assert {s: signal.getsignal(s) for s in before} == before  # the handlers of before the command are back


def test_in_a_deferred_region_the_first_signal_is_recorded_and_a_second_raises():
    with interrupt.handlers():
        with interrupt.deferred():
            _send(signal.SIGINT)
            assert interrupt.received == signal.SIGINT
            with pytest.raises(Interrupted) as e:
                interrupt.check()
            assert e.value.signum == signal.SIGINT
            with pytest.raises(Interrupted) as e:
                _send(signal.SIGTERM)  # the user insists
            assert e.value.signum == signal.SIGINT  # the first signal is the one reported
        interrupt.reset()
        interrupt.check()  # nothing received: no exception
        interrupt.enter_deferred()
        interrupt.enter_deferred()
        interrupt.leave_deferred()
        try:
            _send()  # still one level deep: recorded
            assert interrupt.received == signal.SIGINT
        finally:
            interrupt.leave_deferred()
        interrupt.reset()
        with pytest.raises(Interrupted):
            _send()  # out of every region again: raises


def test_in_a_worker_only_the_signal_is_recorded_even_twice():
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    saved = interrupt._defer, interrupt._insist
    try:
        interrupt.worker_init()
        _send(signal.SIGTERM)
        _send(signal.SIGINT)
        assert interrupt.received == signal.SIGTERM
    finally:
        interrupt._defer, interrupt._insist = saved
        interrupt.reset()
        for s, h in old.items():
            signal.signal(s, h)


def test_recorded_never_raises_and_keeps_the_first_signal():
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with interrupt.recorded():
        _send(signal.SIGTERM)
        _send(signal.SIGINT)
        assert interrupt.received == signal.SIGTERM
    assert {s: signal.getsignal(s) for s in before} == before
    interrupt.reset()


def test_outside_the_main_thread_handlers_and_recorded_change_nothing():
    seen = []
    before = signal.getsignal(signal.SIGINT)

    def body():
        with interrupt.handlers():
            seen.append(signal.getsignal(signal.SIGINT))
        with interrupt.recorded():
            seen.append(signal.getsignal(signal.SIGINT))

    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert seen == [before] * 2


def test_signal_names():
    assert interrupt.signal_name(2) == "SIGINT" and interrupt.signal_name(15) == "SIGTERM"
