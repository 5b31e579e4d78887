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


def test_an_unsafe_folder_gives_no_cache(tmp_path: Path) -> None:
    root = tmp_path / "cache"
    root.mkdir(mode=0o700)
    (root / "code").mkdir(mode=0o777)
    os.chmod(root / "code", 0o777)  # writable by anyone (no sticky bit): someone could plant code
    assert private_dir(root, "code") is None
    assert code_cache.install(None) is None
    os.chmod(root / "code", 0o700)
    assert private_dir(root, "code") == root / "code"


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
