"""Determinism of real tracking (docs/determinism.md): shard bytes, footer included, do not depend on the
thread budget; another instruction set or another reduction order stays within stated tolerances.

The real tracker on the committed demo clip cut to 16 frames (``--end 0.64``), encoders on (onnxruntime
fp32 here; on a CPU where ``--precision auto`` picks OpenVINO bf16 / int8 this checks those kernels).
``make test`` runs this module a second time under an older instruction set (numpy's
``NPY_DISABLE_CPU_FEATURES``, torch's ``ATEN_CPU_CAPABILITY=default``: see the Makefile's ``test``
target): the thread promises must hold there too, and ``test_older_isa_run_within_tolerance`` then
compares a run under those settings with the native one.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from hdtf3d import threads
from hdtf3d.cli import main

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "demo" / "hdtf_RD_Radio34_000.mp4"
CLIP = "hdtf_RD_Radio34_000"
TRACK_ARGS = ["--end", "0.64", "--encoders", "on", "--json"]
#: the settings that make numpy / torch run their baseline (SSE4.2-level) kernels; features this CPU
#: lacks are ignored by numpy. onnxruntime, OpenVINO, XNNPACK (perception) and OpenBLAS have no such
#: switch (OpenBLAS's OPENBLAS_CORETYPE is left as the machine sets it: some CPUs need it)
OLDER_ISA_ENV = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
    "ATEN_CPU_CAPABILITY": "default",
}
#: across instruction sets / reduction orders: float columns and footer lists of numbers within this
#: fraction of their peak |value|, footer scalars within this relative error (the whole-clip fit is
#: iterative: a last-bit difference can flip one LM step's acceptance; measured with another BLAS
#: reduction order on this clip: columns <= 1.4e-5 of peak, identity.shape 8.7e-6, stats <= 4.2e-6);
#: integers, booleans, strings and NaN positions exactly
ISA_TOL = 1e-3


def _files(out: Path) -> dict[str, bytes]:
    """The published data files of a shard folder (shards and audio), by relative path."""
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.glob("*/*")) if p.is_file()}


def _footer(path: Path) -> dict[str, Any]:
    raw = pq.read_metadata(path).metadata
    return {k.decode(): v.decode() for k, v in raw.items()}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[int, Path]]:
    """The clip tracked in this process on 1, 2 and 8 threads (``--threads`` sets the thread budget:
    onnxruntime, OpenCV and every loaded BLAS); the budget in force before is restored after."""
    before = threads.current()
    out: dict[int, Path] = {}
    try:
        for count in (1, 2, 8):
            out[count] = tmp_path_factory.mktemp(f"threads{count}")
            res = CliRunner().invoke(main, ["track", str(DEMO), "-o", str(out[count]), "--threads",
                                            str(count), *TRACK_ARGS])  # fmt: skip
            assert res.exit_code == 0, res.output
    finally:
        threads.apply(before)
    yield out


def test_older_isa_settings_in_force_when_asked() -> None:
    """Under ``make test``'s second pass (HDTF3D_TEST_ISA=older) numpy really runs without its AVX2
    (X86_V3) and AVX-512 kernels; otherwise it runs what this CPU has."""
    from numpy._core._multiarray_umath import __cpu_features__ as features

    if os.environ.get("HDTF3D_TEST_ISA") == "older":
        assert os.environ.get("NPY_DISABLE_CPU_FEATURES")
        assert os.environ.get("ATEN_CPU_CAPABILITY") == "default"
        assert not features.get("X86_V3") and not features.get("X86_V4")
    else:  # the first pass: nothing lowered, numpy dispatches to what this CPU has
        assert "X86_V3" not in os.environ.get("NPY_DISABLE_CPU_FEATURES", "")
        assert features.get("X86_V2") is not False


def test_real_clip_bytes_identical_on_1_2_8_threads(runs: dict[int, Path]) -> None:
    """Same inputs + config + assets + precision -> the same shard and wav bytes on 1, 2 and 8 threads
    (footer included: identity.shape, stats.*, expression_fit.* are float64 there)."""
    ref = _files(runs[1])
    assert sorted(ref) == [f"audio/{CLIP}.wav", f"frames/{CLIP}.parquet"]
    footer = _footer(runs[1] / "frames" / f"{CLIP}.parquet")
    assert json.loads(footer["hdtf3d"])["identity"]["shape"]  # the float64 footer values are there
    for count in (2, 8):
        shard = runs[count] / "frames" / f"{CLIP}.parquet"
        assert _footer(shard) == footer, f"{count} threads: footer differs"
        assert _files(runs[count]) == ref, f"{count} threads: bytes differ"


def _assert_close_footer(a: Any, b: Any, path: str = "") -> None:
    """Footer JSON ``a`` against ``b``: numbers within ``ISA_TOL`` (lists of numbers: of their peak),
    everything else equal."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), path
        for key in a:
            _assert_close_footer(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, list) and a and all(isinstance(v, float) for v in a):
        fa, fb = np.asarray(a, np.float64), np.asarray(b, np.float64)
        np.testing.assert_allclose(fa, fb, rtol=0, atol=ISA_TOL * np.nanmax(np.abs(fa)), err_msg=path)
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_close_footer(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        close = math.isclose(a, b, rel_tol=ISA_TOL, abs_tol=1e-9)
        assert (math.isnan(a) and math.isnan(b)) or close, f"{path}: {a} vs {b}"
    else:
        assert a == b, f"{path}: {a!r} vs {b!r}"


def assert_shards_close(a: Path, b: Path) -> None:
    """The cross-ISA promise: same columns, types, shapes and NaN positions; float columns within
    ``ISA_TOL`` of the column's peak; other columns exact; footer JSON numbers within ``ISA_TOL``."""
    ta, tb = pq.read_table(a), pq.read_table(b)
    assert ta.schema == tb.schema
    for name in ta.column_names:
        x, y = ta[name].to_pylist(), tb[name].to_pylist()
        try:  # numbers, booleans, fixed-size lists of them; nulls become NaN
            fx, fy = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        except (TypeError, ValueError):  # strings: exactly
            assert x == y, name
            continue
        np.testing.assert_array_equal(np.isnan(fx), np.isnan(fy), err_msg=name)
        peak = float(np.nanmax(np.abs(fx), initial=0.0)) if fx.size else 0.0
        np.testing.assert_allclose(fx, fy, rtol=0, atol=ISA_TOL * peak, equal_nan=True, err_msg=name)
    fa, fb = _footer(a), _footer(b)
    assert sorted(fa) == sorted(fb)
    for key in fa:
        va, vb = fa[key], fb[key]
        if va.startswith(("{", "[")):
            _assert_close_footer(json.loads(va), json.loads(vb), key)
        else:
            assert va == vb, key


def test_older_isa_run_within_tolerance(runs: dict[int, Path], tmp_path: Path) -> None:
    """The clip tracked in a fresh process under ``OLDER_ISA_ENV`` against this process's run: within
    the cross-ISA tolerances (on the AMD EPYC AVX2 machine it was measured byte-identical)."""
    out = tmp_path / "older"
    env = {**os.environ, **OLDER_ISA_ENV, "HDTF3D_TEST_ISA": "older"}
    cmd = [sys.executable, "-c", "from hdtf3d.cli import main; main()", "track", str(DEMO), "-o", str(out),
           "--threads", "1", *TRACK_ARGS]  # fmt: skip
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600, cwd=REPO)
    assert res.returncode == 0, res.stderr[-2000:]
    assert_shards_close(out / "frames" / f"{CLIP}.parquet", runs[1] / "frames" / f"{CLIP}.parquet")


def test_other_reduction_order_within_tolerance(
    runs: dict[int, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """What another CPU's BLAS kernels do, emulated on this one: the whole-clip fit run with BLAS at 2
    threads (OpenBLAS then splits its matmuls and the 300 x 300 solve: another reduction order; the
    footer's float64 values and the fitted columns moved by up to 1.4e-5 of their peak on this clip)
    stays within the cross-ISA tolerance of the 1-thread run."""
    import contextlib

    import hdtf3d.fitting.clip_stage as clip_stage

    monkeypatch.setattr(clip_stage.threads, "single_thread_blas", contextlib.nullcontext)
    monkeypatch.setattr(threads, "map_ordered", lambda fn, items, workers=None: [fn(x) for x in items])
    before = threads.current()
    try:
        args = ["track", str(DEMO), "-o", str(tmp_path), "--threads", "2", *TRACK_ARGS]
        res = CliRunner().invoke(main, args)
    finally:
        threads.apply(before)
    assert res.exit_code == 0, res.output
    assert_shards_close(tmp_path / "frames" / f"{CLIP}.parquet", runs[1] / "frames" / f"{CLIP}.parquet")
