"""`hdtf3d hdtf download`: three local videos served over HTTP on 127.0.0.1 (never the network), one of
them failing mid-transfer; resume, the ledger, a truncated file, then `hdtf3d dataset` on the result.
Also the dry run on HDTF's real lists, counted here by plain line splitting (not by the parser)."""

from __future__ import annotations

import collections
import json
import os
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipelines.hdtf_fetch import INTERRUPTED, FetchConfig, classify, fetch_video, format_selector, parse_rate
from tests.video_files import cut_packets

pytest.importorskip("yt_dlp")

LISTS = Path(os.environ.get("HDTF3D_HDTF_ANNOTATIONS", Path(__file__).parent / "hdtf_dataset"))


class _Server:
    """Serves ``files`` (URL path -> bytes) with Range support; paths in ``broken`` announce the full
    Content-Length but never send past the first half of the file, then close the connection; paths in
    ``slow`` are sent in 8 kB chunks 50 ms apart."""

    def __init__(self, files: dict[str, bytes]) -> None:
        self.files, self.broken, self.slow = files, set(), set()
        self.hits: collections.Counter[str] = collections.Counter()
        self.ranges: list[tuple[str, int]] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: object) -> None:
                pass

            def do_GET(self) -> None:
                server.hits[self.path] += 1
                data = server.files.get(self.path)
                if data is None:
                    self.send_error(404)
                    return
                rng = self.headers.get("Range", "")
                start = int(rng[6:].split("-")[0] or 0) if rng.startswith("bytes=") else 0
                server.ranges.append((self.path, start))
                self.send_response(206 if start else 200)
                self.send_header("Content-Type", "video/mp4")
                self.send_header("Content-Length", str(len(data) - start))
                self.send_header("Accept-Ranges", "bytes")
                if start:
                    self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
                self.end_headers()
                stop = max(start, len(data) // 2) if self.path in server.broken else len(data)
                step = 8192 if self.path in server.slow else len(data) + 1
                try:
                    for pos in range(start, stop, step):
                        self.wfile.write(data[pos:min(stop, pos + step)])
                        if self.path in server.slow:
                            time.sleep(0.05)
                except (BrokenPipeError, ConnectionResetError):  # the client gave up (stop test)
                    pass
                self.close_connection = True

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)


@pytest.fixture
def server() -> Iterator[_Server]:
    srv = _Server({})
    srv.thread.start()
    try:
        yield srv
    finally:
        srv.httpd.shutdown()
        srv.httpd.server_close()
        srv.thread.join(5)


def _download(ann: Path, raw: Path) -> tuple[int, dict]:
    from hdtf3d.cli import main

    res = CliRunner().invoke(main, ["hdtf", "download", str(ann), "-o", str(raw), "--retries", "1",
                                    "--retry-wait", "0.01", "--jobs", "2", "--json"])  # fmt: skip
    start = res.stdout.find("{")
    return res.exit_code, (json.loads(res.stdout[start:]) if start >= 0 else {"output": res.output})


def _ledger(raw: Path) -> list[dict]:
    return [json.loads(line) for line in (raw / "_download_ledger.jsonl").read_text().splitlines()]


def test_download_resume_ledger_then_dataset(tmp_path: Path, demo_clip: Path, server: _Server) -> None:
    names = ("Radio1", "Radio2", "Radio3")
    for name in names:
        server.files[f"/v/{name}.mp4"] = cut_packets(demo_clip, tmp_path / f"{name}.mp4", 1.2, faststart=True)
    server.broken.add("/v/Radio2.mp4")
    ann = tmp_path / "HDTF_dataset"
    ann.mkdir()
    (ann / "RD_annotion_time.txt").write_text("".join(f"{n}.mp4 00:00-00:01\n" for n in names))
    (ann / "RD_video_url.txt").write_text("".join(f"{n} {server.url}/v/{n}.mp4\n" for n in names))
    (ann / "RD_resolution.txt").write_text("".join(f"{n}.mp4 512\n" for n in names))
    (ann / "RD_crop_wh.txt").write_text("".join(f"{n}_0.mp4 0 512 0 512\n" for n in names))
    raw = tmp_path / "raw"
    raw.mkdir()
    truncated = server.files["/v/Radio3.mp4"]
    (raw / "RD_Radio3.mp4").write_bytes(truncated[: len(truncated) * 2 // 3])  # an earlier broken download

    code, summary = _download(ann, raw)
    assert code == 1, summary  # one video failed
    assert summary["total"]["obtained"]["videos"] == 2 and summary["total"]["failed"]["videos"] == 1
    assert summary["total"]["obtained"]["clips"] == 2
    assert summary["total"]["obtained"]["seconds"] == 2.0
    assert summary["total"]["obtained"]["height_as_annotated"] == 2
    for name in ("Radio1", "Radio3"):  # complete, byte for byte (the truncated Radio3 was replaced)
        assert (raw / f"RD_{name}.mp4").read_bytes() == server.files[f"/v/{name}.mp4"]
    assert [v["replaced_incomplete"] for v in summary["videos"] if v["key"] == "RD_Radio3"] == [True]
    assert not (raw / "RD_Radio2.mp4").exists()  # a failed transfer never reaches the final name
    (row,) = _ledger(raw)
    assert row["key"] == "RD_Radio2" and row["url"] == f"{server.url}/v/Radio2.mp4"
    assert row["reason"] == "network" and "more expected" in row["message"] and row["attempts"] == 2

    hits = dict(server.hits)
    code, summary = _download(ann, raw)  # the same command again: finished files are not fetched again
    assert code == 1
    assert {k: server.hits[k] - hits.get(k, 0) for k in ("/v/Radio1.mp4", "/v/Radio3.mp4")} == {
        "/v/Radio1.mp4": 0, "/v/Radio3.mp4": 0}
    assert summary["total"]["obtained"]["already_present"] == 2
    assert [r["key"] for r in _ledger(raw)] == ["RD_Radio2"]

    from hdtf3d.cli import main  # the downloaded videos are what `hdtf3d dataset` tracks

    out = tmp_path / "shards"
    res = CliRunner().invoke(main, ["dataset", str(raw), "-o", str(out), "--hdtf-annotations", str(ann),
                                    "--json"])  # fmt: skip
    ds = json.loads(res.stdout[res.stdout.find("{"):])
    assert res.exit_code == 0, ds
    assert ds["clips"]["ok"] == 2 and ds["missing_videos"] == ["RD_Radio2"]
    assert sorted(p.name for p in (out / "frames").glob("*.parquet")) == ["RD_Radio1_0.parquet",
                                                                        "RD_Radio3_0.parquet"]

    server.broken.clear()  # the failing URL recovers: its partial transfer is resumed, then verified
    code, summary = _download(ann, raw)
    assert code == 0, summary
    assert (raw / "RD_Radio2.mp4").read_bytes() == server.files["/v/Radio2.mp4"]
    assert any(p == "/v/Radio2.mp4" and start > 0 for p, start in server.ranges[-3:])
    assert _ledger(raw) == [] and summary["total"]["obtained"]["videos"] == 3
    assert not list((raw / ".hdtf3d-download").glob("RD_Radio*/*"))  # staging emptied


def _count_lists(folder: Path) -> dict[str, tuple[int, int]]:
    """(videos, clips) per subset by plain line splitting: a non-blank line is a video, each field after
    the first an interval."""
    out = {}
    for subset in ("RD", "WDA", "WRA"):
        text = (folder / f"{subset}_annotion_time.txt").read_text("utf-8-sig")
        lines = [f for f in (ln.split() for ln in text.splitlines()) if f]
        out[subset] = (len(lines), sum(len(f) - 1 for f in lines))
    return out


def test_dry_run_on_the_real_lists() -> None:
    if not (LISTS / "RD_annotion_time.txt").is_file():
        pytest.skip(f"HDTF lists not found at {LISTS} (set HDTF3D_HDTF_ANNOTATIONS)")
    from hdtf3d.cli import main

    res = CliRunner().invoke(main, ["hdtf", "download", str(LISTS), "--dry-run", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout[res.stdout.find("{"):])
    counted = _count_lists(LISTS)
    got = {s: (b["videos"], b["clips"]) for s, b in summary["subsets"].items()}
    assert got == counted
    assert summary["total"]["videos"] == sum(v for v, _ in counted.values())
    assert summary["total"]["clips"] == sum(c for _, c in counted.values())
    assert len(summary["videos"]) == summary["total"]["videos"]
    assert sum(v["clips"] for v in summary["videos"]) == summary["total"]["clips"]
    if LISTS == Path(__file__).parent / "hdtf_dataset":  # the committed copy (commit bbde889)
        assert counted == {"RD": (56, 66), "WDA": (183, 195), "WRA": (130, 175)}
    text = CliRunner().invoke(main, ["hdtf", "download", str(LISTS), "--dry-run"]).output
    assert all(s in text for s in ("RD", "WDA", "WRA", "total"))


def test_reasons_formats_and_rates() -> None:
    assert classify("ERROR: [youtube] abc: Private video. Sign in if you've been granted access") == "private"
    assert classify("ERROR: [youtube] abc: Video unavailable. This video has been removed by the uploader") \
        == "removed"
    assert classify("The uploader has not made this video available in your country") == "region"
    assert classify("Sign in to confirm your age. This video may be inappropriate for some users.") == "age"
    assert classify("HTTP Error 429: Too Many Requests") == "rate_limit"
    assert classify("Sign in to confirm you're not a bot") == "rate_limit"
    assert classify("Got error: 10 bytes read, 20 more expected") == "network"
    assert classify("something new") == "unknown"
    assert format_selector(720, merge=True).startswith("bv*[height=720][ext=mp4]+ba[ext=m4a]/")
    assert "+" not in format_selector(720, merge=False) and format_selector(None, False) == "b[ext=mp4]/b"
    assert parse_rate("2M") == 2 * 1024**2 and parse_rate("500k") == 512_000 and parse_rate(None) is None
    from hdtf3d.errors import HDTF3DError

    with pytest.raises(HDTF3DError):
        parse_rate("fast")


def test_missing_yt_dlp_names_the_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from hdtf3d.cli import main

    monkeypatch.setitem(sys.modules, "yt_dlp", None)  # `import yt_dlp` now raises ImportError
    (tmp_path / "RD_annotion_time.txt").write_text("Radio1.mp4 00:00-00:01\n")
    res = CliRunner().invoke(main, ["hdtf", "download", str(tmp_path), "-o", str(tmp_path / "raw")])
    assert res.exit_code == 2 and "pip install 'hdtf3d[download]'" in res.output


def test_stop_event_ends_a_transfer_and_keeps_it_resumable(tmp_path: Path, demo_clip: Path,
                                                           server: _Server) -> None:
    server.files["/v/slow.mp4"] = cut_packets(demo_clip, tmp_path / "slow.mp4", 1.2)  # ~2.7 s to send
    server.slow.add("/v/slow.mp4")
    stop = threading.Event()
    threading.Timer(0.5, stop.set).start()  # what Ctrl-C does in run_download
    t0 = time.monotonic()
    res = fetch_video(f"{server.url}/v/slow.mp4", tmp_path / "stage", "RD_slow", None,
                      FetchConfig(retries=3, backoff_s=0.01), lambda p: None, stop)  # fmt: skip
    assert res.path is None and res.reason == INTERRUPTED and res.attempts == 1
    assert time.monotonic() - t0 < 2.0
    (part,) = (tmp_path / "stage").glob("RD_slow.*.part")
    assert 0 < part.stat().st_size < len(server.files["/v/slow.mp4"])
