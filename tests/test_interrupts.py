"""hdtf3d.interrupts: SIGINT and SIGTERM raise once, are recorded, and wait for deferred blocks."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator

import pytest

from hdtf3d import interrupts
from hdtf3d.errors import EXIT_INTERRUPTED, EXIT_TERMINATED


@pytest.fixture(autouse=True)
def installed() -> Iterator[None]:
    before = {s: signal.getsignal(s) for s in interrupts.SIGNALS}
    assert interrupts.install()
    try:
        yield
    finally:
        interrupts.uninstall()
        assert {s: signal.getsignal(s) for s in interrupts.SIGNALS} == before


def _deliver(sig: signal.Signals) -> None:
    os.kill(os.getpid(), sig)
    time.sleep(0.05)  # the handler runs in this (main) thread at the next bytecode


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, EXIT_INTERRUPTED),
                                           (signal.SIGTERM, EXIT_TERMINATED)])
def test_both_signals_raise_once_with_their_exit_code(sig: signal.Signals, code: int) -> None:
    with pytest.raises(interrupts.Interrupted) as caught:
        _deliver(sig)
    assert caught.value.exit_code == code and isinstance(caught.value, KeyboardInterrupt)
    assert interrupts.received() == sig
    _deliver(signal.SIGINT)  # during cleanup: recorded, not raised
    assert interrupts.received() == sig and interrupts.exit_code() == code
    with pytest.raises(interrupts.Interrupted):  # code about to publish still sees it
        interrupts.check()


def test_deferred_block_finishes_then_raises() -> None:
    steps = []
    with pytest.raises(interrupts.Interrupted):
        with interrupts.deferred():
            _deliver(signal.SIGTERM)
            steps.append("after the signal, inside the block")
    assert steps == ["after the signal, inside the block"]


def test_no_signal_no_effect() -> None:
    with interrupts.deferred():
        pass
    interrupts.check()
    assert interrupts.received() is None and interrupts.exit_code() == EXIT_INTERRUPTED


def test_on_signal_runs_its_callback_while_the_main_thread_is_blocked() -> None:
    """The callback runs from the signal's wakeup fd, not when the main thread next runs Python (as in
    ``ray.wait``): here the main thread sits in a deferred block, blocked on a lock the callback frees."""
    import threading

    calls: list[str] = []
    freed = threading.Lock()
    freed.acquire()

    def callback() -> None:
        calls.append("written")
        freed.release()

    with pytest.raises(interrupts.Interrupted):
        with interrupts.on_signal(callback, lambda: calls.append("removed")):
            with interrupts.deferred():  # the Python handler records the signal and raises at the end
                threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGTERM)).start()
                assert freed.acquire(timeout=10), "the callback never ran"
                assert calls == ["written"]
    assert calls == ["written", "removed"]  # the undo ran when the block ended
    assert signal.set_wakeup_fd(-1) == -1  # the wakeup fd was given back


_FINALIZER_RUN = """
import os, signal, sys, time
from hdtf3d import interrupts
interrupts.install()

class Closing:
    def __del__(self):  # like a garbage-collected wave.Wave_read closing itself
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.02)  # the handler runs here, inside __del__

try:
    Closing()
    for _ in range(300):
        time.sleep(0.01)
    print("not interrupted")
except interrupts.Interrupted as err:
    print("interrupted", err.exit_code)
"""


def test_a_signal_inside_a_finalizer_is_raised_after_it_not_printed_and_lost() -> None:
    """CI once saw "Exception ignored in: <function Wave_read.__del__ ...>" and a traceback on stderr: a
    SIGTERM had landed while a garbage-collected object closed itself, where Python drops exceptions."""
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", _FINALIZER_RUN], capture_output=True, text=True, timeout=60)
    assert res.stdout.strip() == f"interrupted {EXIT_TERMINATED}", (res.stdout, res.stderr)
    assert "Exception ignored" not in res.stderr and "Traceback" not in res.stderr, res.stderr


_BLOCKING_FINALIZER = """
import os, signal, time
from hdtf3d import interrupts
interrupts.install()

class Stuck:
    def __del__(self):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(3.0)  # a finalizer that blocks: the signal must not wait for it

t0 = time.monotonic()
try:
    Stuck()
    time.sleep(3.0)
    print("not interrupted")
except interrupts.Interrupted as err:
    print("interrupted", err.exit_code, round(time.monotonic() - t0, 1))
"""

_UNINSTALLED_MEANWHILE = """
import os, signal, time
from hdtf3d import interrupts
interrupts.install()

class Closing:
    def __del__(self):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.002)

Closing()
interrupts.uninstall()  # within the redelivery delay: the old signal must not kill the process now
signal.signal(signal.SIGTERM, signal.SIG_DFL)
time.sleep(0.1)
interrupts.install()  # nor interrupt the next run
time.sleep(0.1)
print("alive", interrupts.received())
"""


def test_a_blocking_finalizer_is_interrupted_after_the_redelivery_window() -> None:
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", _BLOCKING_FINALIZER], capture_output=True, text=True,
                         timeout=60)
    word, code, seconds = res.stdout.split()
    assert (word, int(code)) == ("interrupted", EXIT_TERMINATED), res.stderr
    assert float(seconds) < 3.0  # the 3 s sleep inside __del__ was cut (at ~REDELIVER_MAX_S)


def test_a_pending_redelivery_is_dropped_by_uninstall_and_reinstall() -> None:
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", _UNINSTALLED_MEANWHILE], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0 and res.stdout.strip() == "alive None", (res.returncode, res.stderr)


_REINSTALLED_WHILE_PENDING = """
import os, signal, time
from hdtf3d import interrupts
interrupts.install()  # the console script installs the handlers first, the CLI's wrapper again

class Closing:
    def __del__(self):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.002)

try:
    Closing()
    interrupts.install()  # within the redelivery delay: the waiting signal must survive it
    time.sleep(0.5)
    print("not interrupted")
except interrupts.Interrupted as err:
    print("interrupted", err.exit_code)
"""


def test_a_pending_redelivery_survives_installing_the_handlers_again() -> None:
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", _REINSTALLED_WHILE_PENDING], capture_output=True, text=True,
                         timeout=60)
    assert res.stdout.strip() == f"interrupted {EXIT_TERMINATED}", (res.stdout, res.stderr)
