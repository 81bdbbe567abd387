"""How a daemon stops: a stop signal is never lost, even when Python drops its KeyboardInterrupt."""

import os
import signal
import sys

from brnes.daemons.lifecycle import stop_signals


def test_a_stop_signal_whose_interrupt_python_drops_is_still_seen(monkeypatch):
    # Seen in CI: an agent's SIGINT landed inside ZipFile.__del__ ("Exception ignored in"), the agent
    # then ended normally when its environment said stop, and exited 0 instead of 130.
    dropped = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: dropped.append(u.exc_type))

    class Collected:
        def __del__(self) -> None:
            os.kill(os.getpid(), signal.SIGINT)  # the handler runs in here, and its exception is dropped
            for _ in range(1000):
                pass

    with stop_signals() as stop:
        Collected()  # collected at once
        assert dropped == [KeyboardInterrupt]  # no exception reached this frame
    assert stop.seen  # but the daemon knows it was asked to stop


def test_no_signal_no_stop():
    with stop_signals() as stop:
        pass
    assert not stop.seen
