"""SIGINT (Ctrl-C) and SIGTERM, handled the same way by every command and every clip process.

:func:`install` (done by the CLI's error wrapper, and by each ``dataset`` clip process) makes both
signals raise :class:`Interrupted` in the main thread, once: the first signal is recorded and raised,
later ones while the program cleans up are recorded and ignored, so cleanup (``finally`` blocks that
remove staging and temp files, stopping child processes) runs to its end. The command then exits
``128 + signal``: 130 for SIGINT, 143 for SIGTERM, with one line on stderr and no traceback.

The exception can be lost where Python cannot raise it (inside a ``__del__`` or a callback, which only
print "Exception ignored" and a traceback). A signal that lands in a Python ``__del__`` is therefore not
raised there but delivered again :data:`REDELIVER_S` later (for up to :data:`REDELIVER_MAX_S`: a
``__del__`` that blocks longer is interrupted in place); and the signal is also recorded: code about to
make results visible calls :func:`check` first (nothing is published after a signal), and the few steps
that must not be cut in half (the renames that publish a clip) run in :func:`deferred`, which raises at
its end instead.

Native libraries may install their own handlers: pycolmap (glog) puts a failure-signal handler on
SIGTERM that prints "*** SIGTERM received ... stack trace" in every process. :func:`reassert` puts
Python's handlers back after such an import; :func:`kept` around a call that replaces them (Ray).
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Iterator
from types import FrameType
from typing import Any

from hdtf3d.errors import EXIT_INTERRUPTED, EXIT_TERMINATED

SIGNALS = (signal.SIGINT, signal.SIGTERM)
_EXIT = {signal.SIGINT: EXIT_INTERRUPTED, signal.SIGTERM: EXIT_TERMINATED}


class Interrupted(KeyboardInterrupt):
    """A SIGINT or SIGTERM arrived (a KeyboardInterrupt, so ``except Exception`` never swallows it)."""

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        super().__init__(signal.Signals(self.signum).name)

    @property
    def exit_code(self) -> int:
        """130 for SIGINT, 143 for SIGTERM (128 + the signal number, as shells report it)."""
        return _EXIT.get(signal.Signals(self.signum), 128 + self.signum)


class _State:
    received: int | None = None  #: the first signal received since install()
    raised = False  #: Interrupted was raised once already
    deferred = 0  #: depth of deferred() blocks
    previous: dict[int, Any] = {}  #: the handlers install() replaced
    generation = 0  #: bumped by install() / uninstall(): a redelivery scheduled before is dropped
    pending = False  #: a redelivery is scheduled
    in_finalizer_since: float | None = None  #: when a signal first landed in a ``__del__`` (monotonic)


_state = _State()


REDELIVER_S = 0.01  #: a signal that arrived inside a ``__del__`` is delivered again this much later
REDELIVER_MAX_S = 0.5  #: ...for at most this long: then it is raised there anyway (recorded, checked)


def _in_finalizer(frame: FrameType | None) -> bool:
    """Whether ``frame`` runs inside a ``__del__``, where a raised exception is only printed ("Exception
    ignored in ...", with a traceback) and dropped."""
    while frame is not None:
        if frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


def _redeliver(signum: int, generation: int) -> None:
    _state.pending = False
    if generation != _state.generation or _state.raised or signal.getsignal(signum) is not _handler:
        return  # uninstalled or reinstalled meanwhile, or already raised: nothing to deliver
    with contextlib.suppress(OSError):  # the main thread has ended meanwhile: nothing left to stop
        signal.pthread_kill(threading.main_thread().ident or 0, signum)


def _handler(signum: int, frame: FrameType | None) -> None:
    if _state.received is None:
        _state.received = signum
    if _state.raised or _state.deferred:
        return
    if _in_finalizer(frame):  # e.g. a garbage-collected wave.Wave_read closing: raise it outside
        now = time.monotonic()
        since = _state.in_finalizer_since = _state.in_finalizer_since or now
        if not _state.pending:
            _state.pending = True
            timer = threading.Timer(REDELIVER_S, _redeliver, (signum, _state.generation))
            timer.daemon = True
            timer.start()
        if now - since < REDELIVER_MAX_S:
            return
        raise Interrupted(signum)  # a __del__ that blocks longer is cut short (Python drops this one)
    _state.raised = True
    raise Interrupted(signum)


def _reset() -> None:
    _state.received, _state.raised, _state.deferred = None, False, 0
    _state.generation += 1
    _state.pending, _state.in_finalizer_since = False, None


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def install() -> bool:
    """Handle SIGINT and SIGTERM as the module docstring says (main thread only; False elsewhere)."""
    if not _main_thread():
        return False
    if not (_state.pending and all(signal.getsignal(sig) is _handler for sig in SIGNALS)):
        _reset()  # (installed again while a signal from a __del__ waits for its redelivery: it is kept)
    for sig in SIGNALS:
        previous = signal.signal(sig, _handler)
        if previous is not _handler:
            _state.previous[sig] = previous
    return True


def uninstall() -> None:
    """Put back the handlers :func:`install` replaced (in-process callers such as tests)."""
    if not _main_thread():
        return
    for sig, previous in list(_state.previous.items()):
        signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
    _state.previous.clear()
    _reset()


def reassert() -> None:
    """After importing a native library: make Python's current SIGINT/SIGTERM handlers (ours, or the
    defaults) the ones the OS calls again, replacing any the library installed (main thread only)."""
    if not _main_thread():
        return
    for sig in SIGNALS:
        current = signal.getsignal(sig)
        signal.signal(sig, current if current is not None else signal.SIG_DFL)


@contextlib.contextmanager
def kept() -> Iterator[None]:
    """Keep this process's SIGINT/SIGTERM handlers across a block that may replace them at the Python
    level (``ray.init`` installs a SIGTERM handler that exits 15 at once) or the C level."""
    saved = {sig: signal.getsignal(sig) for sig in SIGNALS} if _main_thread() else {}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


def ignore() -> None:
    """Ignore SIGINT and SIGTERM in this process (pool workers: their parent stops them)."""
    if _main_thread():
        for sig in SIGNALS:
            signal.signal(sig, signal.SIG_IGN)


def received() -> int | None:
    """The signal number received since :func:`install`, or None."""
    return _state.received


def check() -> None:
    """Raise :class:`Interrupted` if a signal was received (even if its first exception was lost)."""
    if _state.received is not None:
        _state.raised = True
        raise Interrupted(_state.received)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """A block a signal does not cut short: it is raised when the (outermost) block ends."""
    _state.deferred += 1
    try:
        yield
    finally:
        _state.deferred -= 1
    if not _state.deferred:
        check()


def exit_code(err: BaseException | None = None) -> int:
    """The exit code for an interruption: from ``err`` when it is :class:`Interrupted`, else from the
    recorded signal (130 when none, e.g. a KeyboardInterrupt raised by other code)."""
    if isinstance(err, Interrupted):
        return err.exit_code
    if _state.received is not None:
        return Interrupted(_state.received).exit_code
    return EXIT_INTERRUPTED


@contextlib.contextmanager
def on_signal(callback: Any, undo: Any = None) -> Iterator[None]:
    """Inside the block, ``callback()`` runs in a thread the moment a SIGINT/SIGTERM arrives, once, even
    while the main thread is blocked in a C call (``ray.wait``), where Python's own handler runs only
    when that call returns: the signal's wakeup fd (``signal.set_wakeup_fd``) wakes the thread; ``undo()``
    runs when the block ends if ``callback`` ran. Used to write the ``dataset`` run's stop marker at once
    (its clip processes check it before publishing) and remove it when the run is over. Outside the main
    thread, or if the wakeup fd cannot be set, the block runs without it."""
    if not _main_thread():
        yield
        return
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    try:
        previous = signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    except ValueError:
        os.close(read_fd)
        os.close(write_fd)
        yield
        return
    done, called = threading.Event(), threading.Event()

    def watch() -> None:
        while not done.is_set():
            data = os.read(read_fd, 64)
            if not data or done.is_set():
                return
            if any(b in (signal.SIGINT, signal.SIGTERM) for b in data):
                called.set()
                with contextlib.suppress(Exception):
                    callback()
                return

    watcher = threading.Thread(target=watch, name="hdtf3d-signal-watch", daemon=True)
    watcher.start()
    try:
        yield
    finally:
        done.set()
        signal.set_wakeup_fd(previous)
        os.write(write_fd, b"\0")  # wakes the thread if it still waits
        watcher.join(timeout=5)
        os.close(write_fd)
        os.close(read_fd)
        if called.is_set() and undo is not None:
            undo()
