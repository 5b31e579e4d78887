"""One rule for every path read from a file, and how the files of a folder are opened and cleaned up.

Dataset folders, asset folders and annotation folders come from elsewhere (the Hub, a collaborator, a
download), so a name read *from a file* — a manifest key, an entry's ``parquet``/``wav``, a footer
``clip_id``, a journal line, a card entry, an asset manifest's ``file``, an HDTF annotation name — is
untrusted. It is used only when it is a **plain relative name** (:func:`name_problem`):

* a non-empty ``str`` of at most :data:`MAX_NAME_BYTES` UTF-8 bytes, each ``/``-separated component at
  most :data:`MAX_COMPONENT_BYTES`;
* not absolute (``/x``), no Windows drive or separator (``C:\\x``, ``C:x``, ``a\\b``), no empty, ``.`` or
  ``..`` component anywhere (``frames/../../x``), no component of dots and spaces only (Windows trims
  ``.. `` to ``..``), none with leading or trailing space;
* no NUL or other control character, no invisible format character (bidi overrides, zero-width
  characters), no surrogate or private-use code point;
* its NFKC form obeys the same rules (a fullwidth ``／`` or a one-dot leader ``‥`` is refused);

and, on disk (:func:`inside_problem`), it resolves — every symbolic link followed, in the middle of the
path too — to a path inside the folder. Dataset bookkeeping files (manifest, journal, ledger, locks,
staging) are opened without following symbolic links at all (:func:`open_nofollow`,
:func:`read_regular`), only regular files are read (a FIFO or a device is refused, never opened for a
blocking read), and reads are bounded in size. Cleanup deletes only real directories inside the folder
(:func:`real_dir_inside`), never through a link.

This module has no dependencies beyond :mod:`hdtf3d.errors`, so every layer can use it.
"""

from __future__ import annotations

import errno
import os
import re
import stat
import unicodedata
from pathlib import Path

from hdtf3d.errors import HDTF3DError, ShardError

MAX_NAME_BYTES = 1024  #: longest relative name read from a file (UTF-8 bytes)
MAX_COMPONENT_BYTES = 255  #: longest component (the usual file-name limit)
_DRIVE = re.compile(r"^[A-Za-z]:")
_BAD_CATEGORIES = {"Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"}
#: names that obviously pass: ASCII components of at most 255 characters, none starting with a dot
_PLAIN = re.compile(r"[A-Za-z0-9_+-][A-Za-z0-9_.+-]{0,254}(?:/[A-Za-z0-9_+-][A-Za-z0-9_.+-]{0,254})*")


def _text_problem(name: str) -> str | None:
    """The rules of the module docstring on one spelling of ``name`` (raw or NFKC)."""
    if "\\" in name:
        return "contains a backslash (a Windows path separator)"
    if name.startswith("/"):
        return "is an absolute path"
    if _DRIVE.match(name):
        return "starts with a Windows drive ('C:')"
    for part in name.split("/"):
        if not part:
            return "has an empty component ('//', or a '/' at an end)"
        if not part.strip(" ."):
            kind = "a" if part in (".", "..") else "a dots-only"
            return f"has {kind} {part!r} component"
        if part != part.strip(" "):
            return f"has a component {part[:40]!r} with leading or trailing space"
    return None


def name_problem(name: object, single: bool = False) -> str | None:
    """Why ``name`` (read from a file) is not a plain relative name, or None when it is one.

    Args:
        name: the value as parsed (any JSON type).
        single: one component only (a clip id, a file name): no ``/`` either.
    """
    if not isinstance(name, str):
        return f"is not a string (a JSON {type(name).__name__})"
    if len(name) <= MAX_NAME_BYTES and _PLAIN.fullmatch(name) and not (single and "/" in name):
        return None  # the usual case, decided without Unicode tables (the same verdict as _rules)
    return _rules(name, single)


def _rules(name: str, single: bool) -> str | None:
    """:func:`name_problem` without its fast path for plain ASCII names."""
    if not name:
        return "is empty"
    if "\x00" in name:
        return "contains a NUL byte"
    plain_ascii = name.isascii() and name.isprintable()  # the usual case: no Unicode tables needed
    categories = () if plain_ascii else (unicodedata.category(ch) for ch in name)
    bad = next((ch for ch, cat in zip(name, categories, strict=False) if cat in _BAD_CATEGORIES), None)
    if bad is not None:
        return f"contains the control or invisible character U+{ord(bad):04X}"
    try:
        size = len(name.encode("utf-8"))
    except UnicodeEncodeError:
        return "is not valid UTF-8"
    if size > MAX_NAME_BYTES:
        return f"is {size} bytes long (at most {MAX_NAME_BYTES})"
    if single and "/" in name:
        return "contains a path separator"
    for spelling in dict.fromkeys((name, name if plain_ascii else unicodedata.normalize("NFKC", name))):
        problem = _text_problem(spelling)
        if problem is not None:
            return problem if spelling == name else f"{problem} once Unicode-normalised (NFKC)"
        if single and "/" in spelling:
            return "contains a path separator once Unicode-normalised (NFKC)"
    longest = max(len(part.encode("utf-8")) for part in name.split("/"))
    if longest > MAX_COMPONENT_BYTES:
        return f"has a component of {longest} bytes (at most {MAX_COMPONENT_BYTES})"
    return None


def _show(name: object) -> str:
    return repr(name[:80] + "..." if len(name) > 80 else name) if isinstance(name, str) else repr(name)[:80]


def check_name(
    name: object, where: str | Path, what: str = "path", single: bool = False,
    error: type[HDTF3DError] = ShardError,
) -> str:  # fmt: skip
    """``name`` when it is a plain relative name, else raise ``error(where, "<what> <name> <why>")``."""
    problem = name_problem(name, single)
    if problem is not None:
        raise error(where, f"{what} {_show(name)} {problem}")
    assert isinstance(name, str)
    return name


def _within(root: str, path: str) -> bool:
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def inside_problem(root: Path, path: Path) -> str | None:
    """Why ``path`` (under ``root``) does not resolve inside ``root`` on disk, or None when it does.

    Every symbolic link is followed (those in the middle of the path too); a path that does not exist
    yet is judged by its existing part.
    """
    real_root = os.path.realpath(root)
    real = os.path.realpath(path)
    if _within(real_root, real):
        return None
    link = next((p for p in [Path(path), *Path(path).parents] if p.is_symlink()), None)
    if link is not None:
        return f"is reached through the symbolic link {link} to {os.path.realpath(link)}, outside {root}"
    return f"resolves to {real}, outside {root}"


def check_inside(root: Path, path: Path, error: type[HDTF3DError] = ShardError) -> Path:
    """Return ``path`` when it resolves inside ``root``, else raise ``error(path, <why>)``."""
    problem = inside_problem(root, path)
    if problem is not None:
        raise error(path, problem)
    return path


def real_dir_inside(root: Path, path: Path) -> bool:
    """True when ``path`` is a real directory (not a symbolic link to one) that resolves inside ``root``:
    the only kind of folder cleanup may empty."""
    try:
        mode = os.lstat(path).st_mode
    except OSError:
        return False
    return stat.S_ISDIR(mode) and inside_problem(root, path) is None


def open_nofollow(path: Path, flags: int, mode: int = 0o644, error: type[HDTF3DError] = ShardError) -> int:
    """``os.open`` that never follows a symbolic link at ``path`` (lock, journal and staging files):
    a link there, even a dangling one, is refused and nothing is created at its target."""
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK, mode)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise error(path, "is a symbolic link: refusing to follow it (bookkeeping files must be "
                              "regular files)") from exc  # fmt: skip
        raise error(path, f"cannot open: {exc.strerror or exc}") from exc
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise error(path, "is not a regular file (a FIFO, device or directory): refusing it")
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd


def read_regular(
    path: Path, max_bytes: int, error: type[HDTF3DError] = ShardError, follow_symlinks: bool = False
) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` of them.

    Refused (``error(path, <why>)``): a symbolic link (unless ``follow_symlinks``), a FIFO, a device or a
    directory (never opened for a blocking read), a file larger than ``max_bytes``. FileNotFoundError is
    passed through for callers that treat a missing file specially.
    """
    flags = os.O_RDONLY | os.O_CLOEXEC | os.O_NONBLOCK | (0 if follow_symlinks else os.O_NOFOLLOW)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise error(path, "is a symbolic link: refusing to follow it") from exc
        raise error(path, f"cannot open: {exc.strerror or exc}") from exc
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(path, "is not a regular file (a FIFO, device or directory): refusing to read it")
        if st.st_size > max_bytes:
            raise error(path, f"is {st.st_size} bytes, more than the {max_bytes} bytes allowed")
        chunks, total = [], 0
        while True:
            chunk = os.read(fd, min(1 << 20, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > max_bytes:
                raise error(path, f"is more than the {max_bytes} bytes allowed")
        return b"".join(chunks)
    except OSError as exc:
        raise error(path, f"cannot read: {exc.strerror or exc}") from exc
    finally:
        os.close(fd)


__all__ = [
    "MAX_COMPONENT_BYTES",
    "MAX_NAME_BYTES",
    "check_inside",
    "check_name",
    "inside_problem",
    "name_problem",
    "open_nofollow",
    "read_regular",
    "real_dir_inside",
]
