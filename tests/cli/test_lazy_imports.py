"""What the commands load (issue 25): the CLI imports no runtime, and a landmarks-only ``track`` (the
default ``--encoders auto`` with the demo weights) imports neither pandas (pyarrow's ``pa.array`` and
``Array.to_numpy`` would), torch, scipy (``Rotation``, ``special``) nor pycolmap (only RANSAC recovery
needs it), onnxruntime or OpenVINO, and on a 1-frame clip neither ``numpy.ma`` (``np.median``,
``np.percentile``, ``np.unique`` import it: ``hdtf3d.order_stats``) nor ``importlib.resources``, ~10 ms
each; a ``track --encoders on`` does not import ``onnx``. Each runs in a fresh interpreter and reads its
``sys.modules``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.video_files import decoded_frames, encode_rgb_frames

DEMO = Path(__file__).resolve().parents[2] / "demo" / "hdtf_RD_Radio34_000.mp4"
HEAVY = ("pandas", "torch", "scipy", "pycolmap", "onnxruntime", "openvino")


def _loaded(code: str, cwd: Path, heavy: tuple[str, ...] = HEAVY) -> list[str]:
    """The modules of ``heavy`` loaded after running ``code`` in a fresh interpreter."""
    probe = f"import json, sys\n{code}\nprint(json.dumps([m for m in {heavy!r} if m in sys.modules]))"
    res = subprocess.run([sys.executable, "-c", probe], cwd=cwd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return list(json.loads(res.stdout.strip().splitlines()[-1]))


def test_importing_the_cli_loads_no_runtime(tmp_path: Path) -> None:
    assert _loaded("import hdtf3d.cli\nimport hdtf3d.entry", tmp_path, (*HEAVY, "numpy", "pyarrow")) == []


def test_a_landmarks_only_track_loads_no_pandas_torch_scipy_or_pycolmap(tmp_path: Path) -> None:
    video = encode_rgb_frames(tmp_path / "one.mp4", decoded_frames(DEMO, 0, 1))
    code = (
        "from click.testing import CliRunner\nfrom hdtf3d.cli import main\n"
        f"res = CliRunner().invoke(main, ['track', {str(video)!r}, '-o', 'out', '--no-progress'])\n"
        "assert res.exit_code == 0, res.output\nassert 'encoders: auto -> off' in res.output, res.output"
    )
    assert _loaded(code, tmp_path, (*HEAVY, "numpy.ma", "importlib.resources")) == []
    assert (tmp_path / "out" / "frames" / "one.parquet").is_file()


def test_a_track_with_the_encoders_on_loads_no_onnx_torch_or_pandas(tmp_path: Path) -> None:
    """The ``onnx`` package (0.75-0.9 s to import) was loaded only to read the encoder files' metadata
    for OpenVINO (:mod:`hdtf3d.encoders.onnx_metadata` reads it now): int8, which runs there."""
    import pytest

    from hdtf3d.encoders.precision import INT8_FLAGS, cpu_flags

    pytest.importorskip("openvino")
    if not cpu_flags() & set(INT8_FLAGS):
        pytest.skip(f"this CPU has none of {INT8_FLAGS}: int8 is not run here")
    video = encode_rgb_frames(tmp_path / "one.mp4", decoded_frames(DEMO, 0, 1))
    code = (
        "from click.testing import CliRunner\nfrom hdtf3d.cli import main\n"
        f"res = CliRunner().invoke(main, ['track', {str(video)!r}, '-o', 'out', '--no-progress', "
        "'--encoders', 'on', '--precision', 'int8', '--json'])\nassert res.exit_code == 0, res.output\n"
        "assert 'openvino' in res.output, res.output"
    )
    assert _loaded(code, tmp_path, ("onnx", "torch", "pandas")) == []
    assert (tmp_path / "out" / "frames" / "one.parquet").is_file()
