"""onnxruntime's optimised-model cache: an encoder graph optimised once on this machine, then loaded as is.

Creating a session optimises the graph every time (0.55–1.03 s for one 103 MB demo encoder on the 2-core
EPYC VM, against 0.19–0.28 s loading the serialised optimised graph with optimisation off:
docs/benchmarks.md). The first session of a model on a machine saves its optimised graph here; later
processes load it. The outputs are the same bit for bit (``tests/encoders/test_ort_cache.py``).

- Key: the model file's sha256, the onnxruntime version, the precision, the providers and this CPU
  (model name and instruction-set flags: the NCHWc layout transform writes hardware-specific nodes).
- Where: ``<user cache dir>/ort/<key>.onnx`` (``$XDG_CACHE_HOME/hdtf3d/ort``, ``hdtf3d.assets.registry``).
- A hostile cache dir is never used: the ``ort`` folder must be a real directory (not a symbolic link)
  owned by this user and writable by nobody else, in a parent no other user can rename it in, else
  nothing is cached (sessions are made as before). A cached file is opened only when it is a regular
  file of this user (not a link) of bounded size; a new one is written under a temp name in that folder
  and renamed into place. A cached file that does not load is removed and remade.
- OpenVINO's compiled models use the same key (with the CPU properties), folder rules and publishing:
  ``<user cache dir>/openvino/<key>.blob`` (``hdtf3d.encoders.backends``; 0.41–0.45 s to compile one
  int8 demo encoder against 0.08–0.11 s to import its blob, on the 2-core EPYC).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import platform
import stat
from functools import lru_cache
from pathlib import Path

MAX_MODEL_BYTES = 2 << 30  #: larger cached files are not read (an encoder is ~100 MB)


@lru_cache(maxsize=1)
def cpu_signature() -> str:
    """This CPU's model name and instruction-set flags (Linux ``/proc/cpuinfo``: x86 ``model name`` /
    ``flags``, ARM ``Features`` / ``CPU part``; every distinct line once), hashed."""
    text = ""
    with contextlib.suppress(OSError):
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    names = ("model name", "flags", "Features", "CPU part")  # x86, then ARM's names for the same facts
    keep = sorted({ln for ln in text.splitlines() if ln.split(":")[0].strip() in names})
    return hashlib.sha256("\n".join([platform.machine(), *keep]).encode()).hexdigest()[:16]


def cache_key(model_sha256: str, runtime_version: str, precision: str, providers: list[str]) -> str:
    """The cached file's name stem for this model, runtime version, precision, providers and CPU."""
    text = "\n".join([model_sha256, runtime_version, precision, ",".join(providers), cpu_signature()])
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _safe(path: Path, own: bool) -> bool:
    """``path`` is a real directory owned by this user (``own``; else by this user or root) that nobody
    else can write to, or can write to only under the sticky bit (no one renames another's entries)."""
    try:
        st = os.lstat(path)
    except OSError:
        return False
    owners = (os.getuid(),) if own else (os.getuid(), 0)
    shared = st.st_mode & 0o022 and (own or not st.st_mode & stat.S_ISVTX)
    return stat.S_ISDIR(st.st_mode) and st.st_uid in owners and not shared


def private_dir(root: Path, name: str = "ort") -> Path | None:
    """``root/name``, created (0700) when absent; None when it is not a real directory owned by this user
    and writable only by them, or ``root`` or its parent could let another user swap it (a link, another
    owner, group or world write without the sticky bit): then nothing is cached. (Also the folder of
    :mod:`hdtf3d.code_cache`, ``name="code"``.)"""
    folder = Path(root) / name
    with contextlib.suppress(OSError):
        Path(root).mkdir(parents=True, exist_ok=True, mode=0o700)
        folder.mkdir(mode=0o700, exist_ok=True)
    parents_ok = _safe(Path(root), False) and _safe(Path(root).parent, False)
    return folder if parents_ok and _safe(folder, True) else None


def usable_file(path: Path) -> bool:
    """``path`` (in a :func:`private_dir`) is a regular file of this user, not a link, of bounded size:
    onnxruntime may open it (only this user can change that folder)."""
    try:
        return _own_bounded_file(os.lstat(path))
    except OSError:
        return False


def _own_bounded_file(st: os.stat_result) -> bool:
    """A regular file (not a link, a FIFO, a device) of this user, not empty, of at most MAX_MODEL_BYTES."""
    return stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid() and 0 < st.st_size <= MAX_MODEL_BYTES


def read_private(path: Path) -> bytes | None:
    """The bytes of ``path`` (in a :func:`private_dir`) when it is a regular file of this user of bounded
    size, checked on the descriptor it was opened with (a link is not followed, a FIFO never blocks);
    None otherwise."""
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        return None
    try:
        st = os.fstat(fd)
        if not _own_bounded_file(st):
            return None
        with os.fdopen(os.dup(fd), "rb") as fh:
            data = fh.read(st.st_size + 1)
        return data if len(data) == st.st_size else None  # changed while read: not used
    except OSError:
        return None
    finally:
        os.close(fd)


def temp_path(folder: Path, key: str) -> Path:
    """A fresh temp name for a new cached file of ``key`` in ``folder`` (renamed into place when done)."""
    return folder / f".{key}.{os.getpid()}.{os.urandom(4).hex()}.tmp"


def publish(temp: Path, final: Path) -> None:
    """Move a written cache file into place (the last writer wins: every writer's file is the same)."""
    try:
        if temp.is_file() and not temp.is_symlink():
            os.replace(temp, final)
    except OSError:
        pass
    finally:
        with contextlib.suppress(OSError):
            temp.unlink()
