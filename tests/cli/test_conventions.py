"""CLI conventions: every command's --help lists its exit codes; with --json errors are JSON on stdout too."""

from __future__ import annotations

import json
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from hdtf3d.cli import main


def _commands(group: click.Group, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for name, command in sorted(group.commands.items()):
        out.append((*prefix, name))
        if isinstance(command, click.Group):
            out += _commands(command, (*prefix, name))
    return out


@pytest.mark.parametrize("path", _commands(main), ids=" ".join)
def test_every_help_lists_exit_codes(path: tuple[str, ...]) -> None:
    result = CliRunner().invoke(main, [*path, "--help"])
    assert result.exit_code == 0, result.output
    command = main
    for name in path:
        command = command.commands[name]  # type: ignore[attr-defined]
    if not isinstance(command, click.Group):
        assert "Exit codes: 0 " in " ".join(result.output.split()), result.output


def _split(result: click.testing.Result) -> tuple[dict, list[str]]:
    return json.loads(result.stdout), [line for line in result.stderr.splitlines() if line.strip()]


def test_json_errors_are_a_json_object_and_one_line(tmp_path: Path) -> None:
    runner = CliRunner()
    bad = tmp_path / "notes.mp4"
    bad.write_text("this is not a video\n")
    result = runner.invoke(main, ["track", str(bad), "-o", str(tmp_path / "out"), "--json"])
    doc, err = _split(result)
    assert result.exit_code == 3 and doc["ok"] is False and doc["exit_code"] == 3
    assert doc["file"] == str(bad) and doc["kind"] == "MediaError" and doc["error"]
    assert err == [f"hdtf3d: error: {bad}: {doc['error']}"]
    result = runner.invoke(main, ["validate", str(tmp_path / "missing"), "--json"])
    doc, err = _split(result)
    assert result.exit_code == 2 and doc == {"ok": False, "error": "not a directory", "exit_code": 2,
                                             "file": str(tmp_path / "missing"), "kind": "ShardError"}
    assert err == [f"hdtf3d: error: {tmp_path / 'missing'}: not a directory"]
    result = runner.invoke(main, ["migrate", str(tmp_path), "--json"])  # click's own usage error
    doc, _ = _split(result)
    assert result.exit_code == 2 and doc["kind"] == "usage" and "-o" in doc["error"]
    result = runner.invoke(main, ["validate", str(tmp_path / "missing")])  # no --json: nothing on stdout
    assert result.exit_code == 2 and result.stdout == ""


def test_asset_commands_speak_json() -> None:
    result = CliRunner().invoke(main, ["assets", "list", "--json"])
    assert result.exit_code == 0 and "face_model" in json.loads(result.stdout)["assets"]
    for sub in ("install-flame", "export-emoca", "build-demo", "check"):
        assert "--json" in CliRunner().invoke(main, ["assets", sub, "--help"]).output


def test_litert_delegate_line_stays_out_of_the_output() -> None:
    import subprocess
    import sys

    code = (
        "import glob, os\n"
        "from hdtf3d.perception.runtime import TfliteModel, filtered_native_stderr\n"
        "TfliteModel(sorted(glob.glob('hdtf3d/assets/demo/mediapipe/*.tflite'))[0])\n"
        "with filtered_native_stderr():\n"
        "    noise = b'INFO: Created TensorFlow Lite XNNPACK delegate for CPU.\\n'\n"
        "    os.write(2, noise + b'native: a real error\\n')\n"
    )
    repo = Path(__file__).resolve().parents[2]
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=repo)
    assert result.returncode == 0, result.stderr
    assert "XNNPACK" not in result.stderr and "native: a real error" in result.stderr
