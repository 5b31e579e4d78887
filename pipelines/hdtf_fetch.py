"""One video through yt-dlp: the format for HDTF's resolution, retries with backoff, a reason for failures.

yt-dlp (``pip install 'hdtf3d[download]'``) is the maintained fork of the youtube-dl HDTF's own script
uses. It writes ``<name>.part`` while a transfer runs and resumes it on the next attempt (HTTP Range),
then renames the file: :func:`fetch_video` downloads into a staging folder only, and the caller moves
the result to its final name after a probe (see :mod:`pipelines.hdtf_download`).

Formats: YouTube serves 720p and above as separate video and audio streams, which yt-dlp merges with
ffmpeg. :func:`find_ffmpeg` takes ``ffmpeg`` from PATH, else the static build of the
``imageio-ffmpeg`` package (part of the ``download`` extra); without either only single-file
("progressive") formats are asked for, which on YouTube means at most 360p. The format asked for is
the annotated height first (``xx_resolution.txt``), then the best below it, then the best there is; the
height obtained is measured afterwards, not trusted from yt-dlp.

YouTube's player needs a JavaScript runtime since yt-dlp 2025.11: :func:`find_deno` takes ``deno``
from PATH or next to the Python executable (the ``deno`` package of the extra installs it there); the
scripts it runs come with ``yt-dlp[default]`` (``yt-dlp-ejs``).

Failures are sorted into :data:`REASONS` from yt-dlp's message; ``network``, ``rate_limit`` and
``incomplete`` are retried after ``backoff_s * 2**k`` seconds, the others (the video is gone) are not.
"""

from __future__ import annotations

import re
import shutil
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hdtf3d.errors import HDTF3DError, require

#: failure reasons of the ledger; the patterns are matched (case-insensitive) against yt-dlp's message
REASONS: dict[str, tuple[str, ...]] = {
    "private": (r"private video", r"video is private"),
    "removed": (r"video unavailable", r"has been removed", r"no longer available", r"been terminated",
                r"does not exist", r"http error 404", r"http error 410", r"video has been deleted"),
    "region": (r"not available in your country", r"geo.?restrict", r"blocked it in your country",
               r"not made this video available in your country"),
    "age": (r"confirm your age", r"age.?restricted", r"inappropriate for some users"),
    "rate_limit": (r"http error 429", r"too many requests", r"rate.?limit", r"not a bot"),
    "format": (r"requested format is not available", r"no video formats found"),
    "network": (r"content too short", r"bytes read, \d+ more expected", r"did not get any data blocks",
                r"timed? ?out", r"connection", r"incompleteread", r"network", r"temporary failure",
                r"http error 5\d\d", r"unable to download", r"errno"),
}
RETRIED = ("network", "rate_limit", "incomplete")
INTERRUPTED = "interrupted"  #: the reason of a download stopped by the caller's ``stop`` event (Ctrl-C)


class _Stopped(Exception):
    """Raised from yt-dlp's progress hook when the caller asked to stop."""


def classify(message: str) -> str:
    """The :data:`REASONS` key of a yt-dlp error message ("unknown" when nothing matches)."""
    text = message.lower()
    for reason, patterns in REASONS.items():
        if any(re.search(p, text) for p in patterns):
            return reason
    return "unknown"


@dataclass(frozen=True)
class FetchConfig:
    """How yt-dlp is run.

    rate_limit: bytes/s per download (None: unlimited); cookies: a Netscape cookies.txt (for
    age-restricted videos or the "not a bot" check); retries: extra attempts after a retried failure;
    backoff_s: first wait (doubles each attempt); socket_timeout_s: per connection; ffmpeg: the
    ffmpeg binary for merging (None: progressive formats only); deno: the JavaScript runtime for
    YouTube's player (None: yt-dlp's own default search).
    """

    rate_limit: int | None = None
    cookies: Path | None = None
    retries: int = 3
    backoff_s: float = 5.0
    socket_timeout_s: float = 30.0
    ffmpeg: str | None = None
    deno: str | None = None


@dataclass
class FetchResult:
    """What one :func:`fetch_video` call got: the staged file, or a reason and yt-dlp's message."""

    path: Path | None
    reason: str | None = None  #: a REASONS key, "incomplete" or "unknown"; None when ok
    message: str | None = None  #: yt-dlp's error line (or the probe's)
    attempts: int = 0
    messages: list[str] = field(default_factory=list)  #: one per failed attempt


def find_ffmpeg() -> str | None:
    """ffmpeg from PATH, else imageio-ffmpeg's bundled static build, else None."""
    found = shutil.which("ffmpeg")
    if found:
        return found
    try:
        import imageio_ffmpeg  # type: ignore[import-not-found]

        return str(imageio_ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError):
        return None


def find_deno() -> str | None:
    """deno from PATH, else next to the running Python (a venv's bin/), else None."""
    found = shutil.which("deno")
    if found:
        return found
    sibling = Path(sys.executable).parent / ("deno.exe" if sys.platform == "win32" else "deno")
    return str(sibling) if sibling.is_file() else None


def format_selector(height: int | None, merge: bool) -> str:
    """yt-dlp's ``-f`` for an annotated source height (None/0: unknown); ``merge``: ffmpeg is there."""
    exact, below = (f"[height={height}]", f"[height<={height}]") if height else ("", "")
    if merge:
        choices = [f"bv*{exact}[ext=mp4]+ba[ext=m4a]", f"bv*{exact}+ba", f"b{exact}",
                   f"bv*{below}[ext=mp4]+ba[ext=m4a]", f"bv*{below}+ba", f"b{below}", "bv*+ba", "b"]
    else:
        choices = [f"b{exact}[ext=mp4]", f"b{exact}", f"b{below}", "b"]
    unique = list(dict.fromkeys(choices))
    return "/".join(unique)


class _Log:
    """yt-dlp logger that keeps the error lines (yt-dlp prints nothing itself)."""

    def __init__(self) -> None:
        self.errors: list[str] = []

    def debug(self, msg: str) -> None:
        pass

    def info(self, msg: str) -> None:
        pass

    def warning(self, msg: str) -> None:
        pass

    def error(self, msg: str) -> None:
        self.errors.append(msg)


def ydl_options(outtmpl: str, height: int | None, config: FetchConfig, log: _Log,
                stop: threading.Event | None = None) -> dict[str, Any]:
    """The YoutubeDL options of one download into ``outtmpl`` (``<staging>/<key>.%(ext)s``); ``stop``:
    when set, the transfer is abandoned at its next progress report (its ``.part`` stays resumable)."""
    opts: dict[str, Any] = {
        "format": format_selector(height, config.ffmpeg is not None),
        "outtmpl": {"default": outtmpl},
        "merge_output_format": "mp4",
        "continuedl": True,  # resume a .part left by an interrupted attempt
        "noplaylist": True,
        "retries": 1,  # our own loop retries with backoff; yt-dlp's inner retries stay short
        "fragment_retries": 1,
        "socket_timeout": config.socket_timeout_s,
        "quiet": True,
        "no_warnings": True,
        "noprogress": True,
        "logger": log,
        "ratelimit": config.rate_limit,
    }
    if config.cookies is not None:
        opts["cookiefile"] = str(config.cookies)
    if config.ffmpeg is not None:
        opts["ffmpeg_location"] = config.ffmpeg
    if config.deno is not None:
        opts["js_runtimes"] = {"deno": {"path": config.deno}}
    if stop is not None:
        def hook(_progress: dict[str, Any]) -> None:
            if stop.is_set():
                raise _Stopped()

        opts["progress_hooks"] = [hook]
    return opts


def _one_attempt(url: str, outtmpl: str, height: int | None, config: FetchConfig,
                 stop: threading.Event) -> tuple[Path | None, str]:
    """(file, "") on success, (None, message) on failure."""
    yt_dlp = require("yt_dlp", extra="download")
    log = _Log()
    try:
        with yt_dlp.YoutubeDL(ydl_options(outtmpl, height, config, log, stop)) as ydl:
            info = ydl.extract_info(url, download=True)
            if info is None:
                return None, log.errors[-1] if log.errors else "yt-dlp returned no information"
            path = Path(ydl.prepare_filename(info))
            for candidate in (path, path.with_suffix(".mp4")):  # after a merge the extension is mp4
                if candidate.is_file():
                    return candidate, ""
            return None, f"yt-dlp reported success but {path.name} is not there"
    except _Stopped:
        return None, INTERRUPTED
    except yt_dlp.utils.DownloadError as exc:
        if stop.is_set():  # yt-dlp may wrap the hook's exception
            return None, INTERRUPTED
        return None, _one_line(log.errors[-1] if log.errors else str(exc))
    except (OSError, yt_dlp.utils.YoutubeDLError) as exc:
        return None, _one_line(str(exc))


def _one_line(message: str) -> str:
    return " ".join(message.replace("ERROR: ", "").split())


def fetch_video(
    url: str,
    staging: Path,
    key: str,
    height: int | None,
    config: FetchConfig,
    verify: Callable[[Path], str | None],
    stop: threading.Event | None = None,
) -> FetchResult:
    """Download ``url`` to ``staging/<key>.<ext>`` with retries; ``verify(path)`` returns None when the
    file is complete, else why not (then the file is deleted and the attempt counts as "incomplete").
    Setting ``stop`` (another thread: Ctrl-C) ends the transfer and the backoff wait soon, with reason
    :data:`INTERRUPTED`.

    Raises MissingDependencyError (exit 2) without yt-dlp; every download failure is a FetchResult.
    """
    staging.mkdir(parents=True, exist_ok=True)
    outtmpl = str(staging / f"{key}.%(ext)s")
    result = FetchResult(path=None)
    stop = stop if stop is not None else threading.Event()
    for attempt in range(config.retries + 1):
        if stop.is_set():
            result.reason, result.message = INTERRUPTED, INTERRUPTED
            break
        result.attempts = attempt + 1
        path, message = _one_attempt(url, outtmpl, height, config, stop)
        if path is not None:
            problem = verify(path)
            if problem is None:
                result.path, result.reason, result.message = path, None, None
                return result
            path.unlink(missing_ok=True)
            reason, message = "incomplete", problem
        else:
            reason = INTERRUPTED if message == INTERRUPTED else classify(message)
        result.reason, result.message = reason, message
        result.messages.append(message)
        if reason not in RETRIED or attempt == config.retries:
            break
        stop.wait(config.backoff_s * 2**attempt)
    return result


def parse_rate(text: str | None) -> int | None:
    """``--rate-limit`` text (``2M``, ``500K``, ``1048576``) -> bytes/s; HDTF3DError when malformed."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([kmg]?)i?b?\s*", text.lower())
    if not m:
        raise HDTF3DError(None, f"bad --rate-limit {text!r} (want e.g. 500K, 2M or bytes per second)")
    scale = {"": 1, "k": 1024, "m": 1024**2, "g": 1024**3}[m.group(2)]
    return int(float(m.group(1)) * scale)
