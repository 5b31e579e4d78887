from __future__ import annotations

from click.testing import CliRunner

import hdtf3d
from hdtf3d.cli import main
from hdtf3d.errors import MediaError


def test_cli_help_lists_exit_codes() -> None:
    result = CliRunner().invoke(main, ["--help"])
    assert result.exit_code == 0
    assert "Exit codes" in result.output


def test_version() -> None:
    result = CliRunner().invoke(main, ["--version"])
    assert hdtf3d.__version__ in result.output


def test_error_message_names_file() -> None:
    err = MediaError("/x/video.mp4", "zero-byte file")
    assert str(err) == "/x/video.mp4: zero-byte file"
    assert err.exit_code == 3
