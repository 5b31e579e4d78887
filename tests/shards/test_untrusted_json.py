"""Bounded reading of untrusted JSON: depth checked before parsing, size limits, only regular files.

The depth scan is checked against a recursive reference on generated documents (known answers); the
hostile files (100,000-deep arrays, NaN, a sparse file over the size limit, a FIFO, a link to
/dev/zero, non-UTF-8 bytes) are built by the tests and go through the commands that read them.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner, Result

from hdtf3d.assets.registry import read_manifest
from hdtf3d.bounded_json import MAX_DEPTH, MAX_MANIFEST_BYTES, loads, nesting_depth
from hdtf3d.cli import main
from hdtf3d.errors import EXIT_ASSET, EXIT_PROBLEMS, EXIT_SHARD, AssetError, ShardError
from hdtf3d.shards.validate import validate_dir
from tests.shards.hostile import SEEDS


def run(*args: object) -> Result:
    return CliRunner().invoke(main, [str(a) for a in args])


def one_line(result: Result, code: int, *words: str) -> None:
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert result.exit_code == code and "Traceback" not in result.output, result.output
    assert len(lines) == 1 and lines[0].startswith("hdtf3d: error: "), lines
    assert all(w in lines[0] for w in words), lines


def _depth(value: Any) -> int:
    if isinstance(value, list):
        return 1 + max((_depth(v) for v in value), default=0)
    if isinstance(value, dict):
        return 1 + max((_depth(v) for v in value.values()), default=0)
    return 0


def _random_doc(rng: random.Random, depth: int) -> Any:
    tricky = ['"]"', "[[{", "\\", '\\"[', "}}]]", "a\\\\", "\u00e9[", "x"]
    if depth == 0:
        return rng.choice([rng.choice(tricky), rng.random(), None, True, rng.randint(-9, 9)])
    if rng.random() < 0.5:
        return [_random_doc(rng, depth - 1) for _ in range(rng.randint(1, 3))]
    return {rng.choice(tricky) + str(i): _random_doc(rng, depth - 1) for i in range(rng.randint(1, 3))}


@pytest.mark.parametrize("seed", range(40))
def test_depth_scan_matches_the_parsed_nesting(seed: int) -> None:
    rng = random.Random(seed)
    doc = _random_doc(rng, rng.randint(0, 12))
    text = json.dumps(doc, ensure_ascii=rng.random() < 0.5).encode()
    assert nesting_depth(text) == _depth(json.loads(text))
    assert loads(text, "x") == doc


@pytest.mark.parametrize("opener", ["[", '{"a":'])
def test_deep_documents_are_refused_before_parsing(opener: str) -> None:
    closer = "]" if opener == "[" else "}"
    deep = (opener * 100_000 + "1" + closer * 100_000).encode()
    with pytest.raises(ShardError, match=f"nests deeper than {MAX_DEPTH} levels"):
        loads(deep, "f")
    ok = (opener * MAX_DEPTH + "1" + closer * MAX_DEPTH).encode()
    assert nesting_depth(ok) == MAX_DEPTH and loads(ok, "f") is not None
    with pytest.raises(ShardError, match="nests deeper"):  # brackets hidden in strings do not fool it
        loads(('["' + "]" * 100 + '", ' + "[" * 100_000 + "]" * 100_000 + "]").encode(), "f")


def _manifest(directory: Path) -> Path:
    return directory / "_manifest.json"


def _deep_array(_: Path, path: Path) -> None:
    path.write_text("[" * 100_000 + "]" * 100_000)


def _deep_in_entry(directory: Path, path: Path) -> None:
    doc = json.loads(path.read_text())
    path.write_text(json.dumps(doc)[:-2] + ', "x": ' + "[" * 100_000 + "]" * 100_000 + "}}")


def _nan(_: Path, path: Path) -> None:
    path.write_text(path.read_text().replace('"fps": 25.0', '"fps": NaN', 1))


def _not_utf8(_: Path, path: Path) -> None:
    path.write_bytes(b'{"clips": {"\xff\xfe": 1}, "schema_version": 2}')


def _too_large(_: Path, path: Path) -> None:
    with open(path, "r+b") as f:  # sparse: no disk used, and nothing may read it
        f.truncate(MAX_MANIFEST_BYTES + 1)


def _dev_zero(_: Path, path: Path) -> None:
    path.unlink()
    os.symlink("/dev/zero", path)


def _directory(_: Path, path: Path) -> None:
    path.unlink()
    path.mkdir()


MANIFESTS = {"deep-array": (_deep_array, "nests deeper"), "deep-in-entry": (_deep_in_entry, "nests deeper"),
             "nan": (_nan, "NaN is not strict JSON"), "not-utf8": (_not_utf8, "not UTF-8"),
             "too-large": (_too_large, "bytes allowed"), "dev-zero": (_dev_zero, "symbolic link"),
             "directory": (_directory, "not a regular file")}  # fmt: skip


@pytest.mark.parametrize("kind", sorted(MANIFESTS))
def test_hostile_manifest_files(tmp_path: Path, factory: Any, kind: str) -> None:
    directory = factory.make_dir(tmp_path / "DIR", 2)
    make, reason = MANIFESTS[kind]
    make(directory, _manifest(directory))
    problems = [str(p) for p in validate_dir(directory).problems]
    assert any(p.startswith("_manifest.json: ") and reason in p for p in problems), problems
    result = run("validate", directory)
    assert result.exit_code == EXIT_PROBLEMS and "Traceback" not in result.output
    one_line(run("card", directory), EXIT_SHARD, "_manifest.json", reason)
    one_line(run("train", directory, "--out", tmp_path / "R", "--steps", 1), EXIT_SHARD, reason)


def test_report_and_track_layout_survive_a_deep_manifest(tmp_path: Path, factory: Any) -> None:
    directory = factory.make_dir(tmp_path / "DIR", 2)
    _deep_array(directory, _manifest(directory))
    result = run("report", directory, "-o", tmp_path / "R")  # the report reads shards, not the manifest
    assert result.exit_code == 0 and "Traceback" not in result.output, result.output


@pytest.mark.parametrize("seed", SEEDS)
def test_deep_footer(tmp_path: Path, factory: Any, seed: int) -> None:
    directory = factory.make_dir(tmp_path / "DIR", 2)
    shard = directory / "frames" / "clip_a.parquet"
    depth = random.Random(seed).randint(MAX_DEPTH + 1, 200_000)
    factory.rewrite_table(shard, lambda t: t, lambda m: {**m, "stats": "__DEEP__"})
    import pyarrow.parquet as pq

    table = pq.read_table(shard)
    meta = dict(table.schema.metadata)
    meta[b"hdtf3d"] = meta[b"hdtf3d"].replace(b'"__DEEP__"', b"[" * depth + b"]" * depth)
    pq.write_table(table.replace_schema_metadata(meta), shard)
    problems = [str(p) for p in validate_dir(directory).problems]
    assert any(p.startswith("frames/clip_a.parquet") and "nests deeper" in p for p in problems), problems
    one_line(run("report", directory, "-o", tmp_path / "R"), EXIT_SHARD, "clip_a.parquet", "nests deeper")


def _asset_dir(tmp_path: Path, text: str | bytes | None = None, link: str | None = None) -> Path:
    folder = tmp_path / "assets"
    folder.mkdir()
    path = folder / "manifest.json"
    if link is not None:
        os.symlink(link, path)
    elif isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text or "")
    return folder


ASSET_CASES = {
    "deep": ('{"format": "hdtf3d-assets/1", "assets": ' + "[" * 100_000 + "]" * 100_000 + "}", "nests"),
    "nan": ('{"format": "hdtf3d-assets/1", "assets": {}, "x": NaN}', "NaN"),
    "dotdot-file": (json.dumps({"format": "hdtf3d-assets/1", "assets": {
        "iris": {"file": "../../../etc/passwd", "sha256": "0"}}}), "'..' component"),
    "absolute-file": (json.dumps({"format": "hdtf3d-assets/1", "assets": {
        "iris": {"file": "/etc/hostname", "sha256": "0"}}}), "absolute path"),
    "windows-file": (json.dumps({"format": "hdtf3d-assets/1", "assets": {
        "iris": {"file": "C:\\models\\iris.tflite", "sha256": "0"}}}), "backslash"),
    "sha256-in": (json.dumps({"format": "hdtf3d-assets/1", "assets": {
        "iris": {"file": "iris.tflite", "sha256_in": "../other/manifest.json"}}}), "sha256_in"),
}  # fmt: skip


@pytest.mark.parametrize("kind", sorted([*ASSET_CASES, "fifo", "dev-zero"]))
def test_hostile_asset_manifests(tmp_path: Path, kind: str) -> None:
    if kind == "fifo":
        folder, reason = _asset_dir(tmp_path, "{}"), "not a regular file"
        (folder / "manifest.json").unlink()
        os.mkfifo(folder / "manifest.json")
    elif kind == "dev-zero":
        folder, reason = _asset_dir(tmp_path, link="/dev/zero"), "not a regular file"
    else:
        text, reason = ASSET_CASES[kind]
        folder = _asset_dir(tmp_path, text)
    with pytest.raises(AssetError, match=reason):
        read_manifest(folder)
    if kind == "fifo":  # in a child process, so that a regression hangs only it
        proc = subprocess.run([sys.executable, "-m", "hdtf3d", "assets", "check", "--assets", str(folder)],
                              capture_output=True, text=True, timeout=120)  # fmt: skip
        assert proc.returncode == EXIT_ASSET and "Traceback" not in proc.stderr
        assert proc.stderr.count("hdtf3d: error: ") == 1 and reason in proc.stderr, proc.stderr
    else:
        one_line(run("assets", "check", "--assets", folder), EXIT_ASSET, "manifest.json", reason)
