"""The dataclasses' generated methods compiled once per machine, not once per process (issue 25).

``@dataclass`` writes the source of ``__init__``, ``__repr__``, ``__eq__`` (and ``__setattr__``,
``__delattr__``, ``__hash__`` when frozen) and compiles it with ``exec`` when the class is made. A
1-frame ``hdtf3d track`` defines ~90 dataclasses: ~500 compilations, ~60 ms of a ~0.7 s process
(docs/benchmarks.md), the same source, compiled to the same code, in every process.

:func:`install` (called by the console script, :mod:`hdtf3d.entry`, never on ``import hdtf3d``) gives
the ``dataclasses`` module an ``exec`` that looks the source text up in a cache of code objects and
compiles it only when it is new, exactly as ``exec`` would (``compile(source, "<string>", "exec",
dont_inherit=True)``: the dataclasses module uses no ``__future__`` flags). At exit the cache is saved
when something new was compiled.

- Key: the full source text (no hash: two sources never share an entry); the file is one per command and
  interpreter (``sys.implementation.cache_tag``, optimisation level) and holds ``sys.version`` and the
  bytecode magic number, which must match, else it is ignored (and rewritten).
- Where: ``<user cache dir>/code/<command>-<tag>.marshal`` (one file per CLI command: ``track`` loads
  only the ~500 entries its classes need, not ``train``'s torch ones), in a folder that
  :func:`hdtf3d.encoders.ort_cache.private_dir` accepted (a real directory of this user that nobody
  else can write to, in parents nobody else can swap it in); None there: nothing is cached. The file
  is read only when it is a regular file of this user (not a link) of bounded size, and written under
  a temp name, then renamed into place.
- Anything unexpected (a corrupt, truncated or foreign file, an entry that is not a code object)
  loads nothing: every class is then compiled as before. ``HDTF3D_NO_CODE_CACHE=1`` turns it off.

The other start-up cost here: the cyclic garbage collector runs ~100 times while a 1-frame ``track``
imports its modules (14–22 ms; the ~50 000 objects the imports make are nearly all alive: a full
collection at their end finds ~500). :func:`imports_without_gc` pauses it over the CLI's and the
command's imports and then freezes their objects (``gc.freeze``: later collections skip them), in the
console script only (:func:`console_started`); GC decides no stored value.
"""

from __future__ import annotations

import atexit
import builtins
import contextlib
import dataclasses
import gc
import marshal
import os
import re
import stat
import sys
from collections.abc import Iterator
from importlib.util import MAGIC_NUMBER
from pathlib import Path
from types import CodeType
from typing import Any

MAX_FILE_BYTES = 16 << 20  #: larger files are not read (a track's ~500 entries are ~0.6 MB)
MAX_ENTRIES = 8192  #: above this, a save keeps only the entries this process used
FORMAT = "hdtf3d-code-cache-1"
_console = [False]  # set by console_started(): this process runs the hdtf3d console script


def file_name(command: str = "") -> str:
    """The cache file of ``command`` (a CLI command name: each loads only the classes it defines; other
    text: ``other``) under this interpreter: its bytecode tag and optimisation level."""
    name = command if re.fullmatch(r"[a-z][a-z0-9_-]{0,31}", command) else "other"
    return f"{name}-{sys.implementation.cache_tag}-O{sys.flags.optimize}.marshal"


def _header() -> tuple[str, str, bytes]:
    return FORMAT, sys.version, MAGIC_NUMBER


class CodeCache:
    """Code objects by source text, loaded from ``path`` (when usable) and saved back by :meth:`save`."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.codes: dict[str, CodeType] = load(path)
        self.used: set[str] = set()
        self.new = 0

    def exec(self, source: Any, globals: Any = None, locals: Any = None, /) -> None:
        """``exec(source, globals, locals)``, a source string's code taken from the cache when there."""
        if isinstance(source, str):
            code = self.codes.get(source)
            if code is None:
                code = compile(source, "<string>", "exec", dont_inherit=True)
                self.codes[source] = code
                self.new += 1
            self.used.add(source)
            source = code
        builtins.exec(source, globals, locals)

    def save(self) -> None:
        """Write the cache when this process compiled something new (temp file, then rename)."""
        if not self.new:
            return
        codes = self.codes if len(self.codes) <= MAX_ENTRIES else {k: self.codes[k] for k in self.used}
        temp = self.path.with_name(f".{self.path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp")
        try:
            fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
            with os.fdopen(fd, "wb") as fh:
                marshal.dump((*_header(), codes), fh)
            os.replace(temp, self.path)
        except (OSError, ValueError):
            pass  # a cache that cannot be written: the next process compiles again
        finally:
            try:
                temp.unlink()
            except OSError:
                pass
        self.new = 0


def load(path: Path) -> dict[str, CodeType]:
    """The cached code objects of ``path``; {} when it is absent, not a regular file of this user of
    bounded size, unreadable, of another interpreter, or not what :meth:`CodeCache.save` writes."""
    try:
        if not _usable(os.lstat(path)):  # not a link, a fifo or a device: opening it could block
            return {}
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            if not _usable(os.fstat(fh.fileno())):  # what was opened: it may have been swapped since
                return {}
            data = marshal.loads(fh.read(MAX_FILE_BYTES + 1))
    except (OSError, EOFError, ValueError, TypeError):
        return {}
    if not (isinstance(data, tuple) and len(data) == 4 and data[:3] == _header()):
        return {}
    if not isinstance(data[3], dict):
        return {}
    codes = data[3]
    if not all(isinstance(k, str) and isinstance(v, CodeType) for k, v in codes.items()):
        return {}
    return codes


def _usable(st: os.stat_result) -> bool:
    """A regular file of this user of bounded size."""
    return stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid() and st.st_size <= MAX_FILE_BYTES


def install(folder: Path | None, command: str = "") -> CodeCache | None:
    """Cache the dataclasses' compilations in ``folder`` (a private cache folder; None: no cache), in
    the file of ``command`` (:func:`file_name`), for the rest of this process, saved at exit; None when
    not installed (no folder, or turned off)."""
    if folder is None or os.environ.get("HDTF3D_NO_CODE_CACHE"):
        return None
    cache = CodeCache(Path(folder) / file_name(command))
    dataclasses.exec = cache.exec  # type: ignore[attr-defined]  # the module's global, not builtins'
    atexit.register(cache.save)
    return cache


def uninstall(cache: CodeCache) -> None:
    """Give ``dataclasses`` back the built-in ``exec`` (tests); ``cache`` is saved first."""
    cache.save()
    atexit.unregister(cache.save)
    if getattr(dataclasses, "exec", None) == cache.exec:
        del dataclasses.exec  # type: ignore[attr-defined]


def console_started() -> None:
    """This process runs the ``hdtf3d`` console script (:mod:`hdtf3d.entry`): :func:`imports_without_gc`
    acts from now on (never in a process that imported hdtf3d as a library, a test runner's say)."""
    _console[0] = True


@contextlib.contextmanager
def imports_without_gc() -> Iterator[None]:
    """In the console script, the block (a command's imports) runs with the cyclic garbage collector
    paused, and every object alive after it is frozen (``gc.freeze``: modules, classes and functions,
    which live as long as the process, are not traversed by later collections); elsewhere a no-op."""
    if not _console[0] or not gc.isenabled():
        yield
        return
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        gc.enable()
