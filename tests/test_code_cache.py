"""The dataclasses' compiled methods cached across processes (hdtf3d/code_cache.py): a miss compiles and
saves, a hit compiles nothing and gives the same code, and a corrupt, foreign or unsafe cache is never
used (every class is compiled as before)."""

from __future__ import annotations

import dataclasses
import marshal
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from hdtf3d import code_cache
from hdtf3d.encoders.ort_cache import private_dir

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def installed(tmp_path: Path) -> Iterator[code_cache.CodeCache]:
    cache = code_cache.install(tmp_path)
    assert cache is not None
    yield cache
    code_cache.uninstall(cache)


def _make_classes(tag: str) -> tuple[type, type]:
    @dataclasses.dataclass(frozen=True)
    class Frozen:
        a: int
        b: tuple[int, ...] = dataclasses.field(default_factory=tuple)

    @dataclasses.dataclass
    class Plain:
        x: float = 1.0

    Frozen.__qualname__ = Plain.__qualname__ = tag
    return Frozen, Plain


def _behaves(frozen: type, plain: type) -> None:
    f = frozen(1)
    assert f == frozen(1, ()) and f != frozen(2) and hash(f) == hash(frozen(1, ()))
    assert repr(plain()) == f"{plain.__qualname__}(x=1.0)"
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.a = 3  # type: ignore[misc]


def test_a_miss_compiles_and_saves_then_a_hit_compiles_nothing(tmp_path: Path) -> None:
    cache = code_cache.install(tmp_path)
    assert cache is not None
    try:
        _behaves(*_make_classes("first"))
        assert cache.new > 0
        compiled = dict(cache.codes)
    finally:
        code_cache.uninstall(cache)  # saves
    path = tmp_path / code_cache.file_name()
    assert path.is_file() and (path.stat().st_mode & 0o077) == 0
    again = code_cache.install(tmp_path)
    assert again is not None
    try:
        assert set(compiled) <= set(again.codes)
        _behaves(*_make_classes("first"))
        assert again.new == 0  # every method of the same classes came from the file
        for source, code in compiled.items():  # the same code as a fresh compilation (code objects
            fresh = compile(source, "<string>", "exec", dont_inherit=True)  # compare bytecode, consts, names)
            assert again.codes[source] == fresh == code
            assert again.codes[source].co_code == fresh.co_code
    finally:
        code_cache.uninstall(again)
    assert getattr(dataclasses, "exec", None) is None  # the built-in exec is back


@pytest.mark.parametrize(
    "content",
    [
        b"",
        b"not marshal data at all",
        marshal.dumps(("hdtf3d-code-cache-1", "another python", b"\0\0\r\n", {})),
        marshal.dumps((*code_cache._header(), {"def f(): pass": "not a code object"})),
        marshal.dumps([1, 2, 3]),
    ],
    ids=["empty", "garbage", "foreign-interpreter", "not-code", "wrong-type"],
)
def test_a_corrupt_or_foreign_file_loads_nothing_and_classes_work(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / code_cache.file_name()
    path.write_bytes(content)
    assert code_cache.load(path) == {}
    cache = code_cache.install(tmp_path)
    assert cache is not None
    try:
        _behaves(*_make_classes("corrupt"))
        assert cache.new > 0
    finally:
        code_cache.uninstall(cache)
    assert code_cache.load(path)  # rewritten with good entries


def test_a_truncated_file_loads_nothing(tmp_path: Path) -> None:
    path = tmp_path / code_cache.file_name()
    source = "def __create_fn__():\n def f(self):\n  return 1\n return f"
    code = compile(source, "<string>", "exec", dont_inherit=True)
    path.write_bytes(marshal.dumps((*code_cache._header(), {source: code}))[:-7])
    assert code_cache.load(path) == {}


def test_a_link_or_oversized_file_is_not_read(tmp_path: Path) -> None:
    real = tmp_path / "elsewhere.marshal"
    source = "def __create_fn__():\n def f(self):\n  return 1\n return f"
    real.write_bytes(marshal.dumps((*code_cache._header(), {source: compile(source, "<s>", "exec")})))
    assert code_cache.load(real)  # a good file
    link = tmp_path / code_cache.file_name()
    link.symlink_to(real)
    assert code_cache.load(link) == {}  # not followed
    big = tmp_path / "big.marshal"
    with open(big, "wb") as fh:
        fh.truncate(code_cache.MAX_FILE_BYTES + 1)
    assert code_cache.load(big) == {}


def test_one_file_per_command() -> None:
    assert code_cache.file_name("track") != code_cache.file_name("train")
    assert code_cache.file_name("track").startswith("track-")
    for odd in ("../x", "Track", "a" * 40, "", "--help", "x/y"):
        assert code_cache.file_name(odd).startswith("other-")


def _good_cache_bytes() -> bytes:
    source = "def __create_fn__():\n def f(self):\n  return 1\n return f"
    code = compile(source, "<string>", "exec", dont_inherit=True)
    return marshal.dumps((*code_cache._header(), {source: code}))


def _make_unsafe(root: Path, kind: str) -> None:
    """``root`` (a cache dir) whose ``code`` folder another user could fill or swap."""
    if kind == "code-world-writable":  # anyone may plant a file (no sticky bit)
        (root / "code").mkdir(mode=0o700)
        os.chmod(root / "code", 0o777)
    elif kind == "code-group-writable":
        (root / "code").mkdir(mode=0o700)
        os.chmod(root / "code", 0o770)
    elif kind == "root-world-writable":  # anyone may rename code away and put their own folder there
        (root / "code").mkdir(mode=0o700)
        os.chmod(root, 0o777)
    elif kind == "code-is-a-link":
        (root.parent / "elsewhere").mkdir(mode=0o700)
        (root / "code").symlink_to(root.parent / "elsewhere")
    elif kind == "code-of-another-owner":
        if os.geteuid() != 0:
            pytest.skip("giving a folder to another user needs root")
        (root / "code").mkdir(mode=0o700)
        os.chown(root / "code", 12345, 12345)
    else:  # pragma: no cover
        raise AssertionError(kind)


UNSAFE = ["code-world-writable", "code-group-writable", "root-world-writable", "code-is-a-link",
          "code-of-another-owner"]  # fmt: skip


@pytest.mark.parametrize("kind", UNSAFE)
def test_an_unsafe_folder_gives_no_cache(tmp_path: Path, kind: str) -> None:
    root = tmp_path / "cache"
    root.mkdir(mode=0o700)
    _make_unsafe(root, kind)
    (root / "code" / code_cache.file_name()).write_bytes(_good_cache_bytes())  # planted by someone else
    assert getattr(dataclasses, "exec", None) is None
    assert code_cache.install(private_dir(root, "code")) is None  # nothing installed, nothing loaded
    assert getattr(dataclasses, "exec", None) is None  # the dataclasses module's exec untouched
    _behaves(*_make_classes(f"unsafe-{kind}"))  # classes compiled as before


def test_a_safe_folder_gives_a_cache(tmp_path: Path) -> None:
    root = tmp_path / "cache"
    root.mkdir(mode=0o700)
    (root / "code").mkdir(mode=0o700)
    (root / "code" / code_cache.file_name()).write_bytes(_good_cache_bytes())
    cache = code_cache.install(private_dir(root, "code"))
    assert cache is not None
    try:
        assert cache.codes and dataclasses.exec == cache.exec  # type: ignore[attr-defined]
    finally:
        code_cache.uninstall(cache)


def test_a_file_swapped_after_its_check_is_not_read(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The checks are made again on the open descriptor: a file replaced between ``lstat`` and ``open``
    (here by an oversized one that starts with a good cache) is not read."""
    path = tmp_path / code_cache.file_name()
    path.write_bytes(_good_cache_bytes())
    assert code_cache.load(path)
    swap = tmp_path / "swap"
    swap.write_bytes(_good_cache_bytes())
    with open(swap, "r+b") as fh:
        fh.truncate(code_cache.MAX_FILE_BYTES + 1)
    real_open = os.open

    def open_after_a_swap(file: Any, flags: int, *args: Any) -> int:
        if Path(file) == path:
            os.replace(swap, path)
        return real_open(file, flags, *args)

    monkeypatch.setattr(code_cache.os, "open", open_after_a_swap)
    assert code_cache.load(path) == {}
    assert not swap.exists()  # the swap did happen


@pytest.mark.parametrize("error", [RuntimeError("Could not determine home directory."), KeyError(12345),
                                   PermissionError("no cache dir")])  # fmt: skip
def test_no_home_or_cache_dir_runs_without_the_cache(monkeypatch: pytest.MonkeyPatch, error: Exception
                                                     ) -> None:  # fmt: skip
    """HOME unset and a uid without a passwd entry (``docker run --user 12345``): ``Path.home()``
    raises; the console script then runs without the code cache instead of failing at start."""
    from hdtf3d import entry

    def no_home() -> Path:
        raise error

    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.delenv("HDTF3D_NO_CODE_CACHE", raising=False)
    monkeypatch.setattr(Path, "home", staticmethod(no_home))
    from hdtf3d.errors import HDTF3DError

    with pytest.raises((type(error), HDTF3DError)):  # no home: the one-line error naming the fix
        from hdtf3d.assets.registry import cache_root

        cache_root()  # what the cache setup calls
    entry._cache_compiled_dataclasses()
    assert getattr(dataclasses, "exec", None) is None  # no cache installed


def test_no_home_in_a_real_process_runs_without_the_cache(tmp_path: Path) -> None:
    """The same in a process with HOME unset and ``pwd`` knowing no entry for this uid."""
    script = (
        "import dataclasses, pwd, sys\n"
        "def no_entry(uid):\n    raise KeyError(f'getpwuid(): uid not found: {uid}')\n"
        "pwd.getpwuid = no_entry\n"
        "from hdtf3d import entry\n"
        "entry._cache_compiled_dataclasses()\n"
        "assert getattr(dataclasses, 'exec', None) is None\n"
        "print('ok')\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("HOME", "XDG_CACHE_HOME", "HDTF3D_NO_CODE_CACHE")}
    env["PYTHONPATH"] = str(REPO)
    argv = [sys.executable, "-c", script]
    res = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr


def test_the_console_script_uses_the_cache_and_can_be_turned_off(tmp_path: Path) -> None:
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "xdg")}
    env.pop("HDTF3D_NO_CODE_CACHE", None)
    argv = [sys.executable, "-m", "hdtf3d", "--help"]
    res = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    path = tmp_path / "xdg" / "hdtf3d" / "code" / code_cache.file_name("--help")
    assert path.name.startswith("other-") and code_cache.load(path)  # the CLI's classes, compiled once
    off = {**env, "XDG_CACHE_HOME": str(tmp_path / "xdg2"), "HDTF3D_NO_CODE_CACHE": "1"}
    res = subprocess.run(argv, cwd=REPO, env=off, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert not (tmp_path / "xdg2" / "hdtf3d" / "code").exists()


def test_imports_without_gc_acts_only_in_the_console_script(monkeypatch: pytest.MonkeyPatch) -> None:
    import gc

    assert gc.isenabled()
    frozen = gc.get_freeze_count()
    with code_cache.imports_without_gc():  # a library user / test runner: nothing changes
        assert gc.isenabled()
    assert gc.get_freeze_count() == frozen
    monkeypatch.setattr(code_cache, "_console", [True])  # as hdtf3d.entry sets it
    try:
        with pytest.raises(RuntimeError), code_cache.imports_without_gc():
            assert not gc.isenabled()  # paused over the imports
            raise RuntimeError("an import failed")
        assert gc.isenabled()  # back on, also after an error
        assert gc.get_freeze_count() > frozen  # what the block left alive is frozen
    finally:
        gc.unfreeze()
