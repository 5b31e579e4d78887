"""CLI: ``hdtf3d hdtf download`` — HDTF's published lists into source videos on disk."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from hdtf3d.cli.common import emit_json, exit_codes, one_line_errors
from hdtf3d.errors import EXIT_OK, EXIT_PROBLEMS


@click.group("hdtf", help="The HDTF dataset (github.com/MRzzm/HDTF): fetch its source videos.")
def hdtf() -> None:
    pass


@hdtf.command(
    "download",
    help=(
        "Fetch the source videos HDTF's lists name (xx_video_url.txt) with yt-dlp "
        "(pip install 'hdtf3d[download]'), at the height xx_resolution.txt gives, as "
        "RAW_DIR/<xx>_<name>.mp4: the names `hdtf3d dataset RAW_DIR --hdtf-annotations "
        "ANNOTATIONS_DIR` matches.\n\n"
        "Resumable: run the same command again. A complete file is skipped after a probe (no network); "
        "transfers resume from RAW_DIR/.hdtf3d-download/ and a file reaches its final name only after "
        "it decodes to its end. Network errors and rate limits are retried with backoff; the videos that "
        "could not be had are listed with yt-dlp's reason (removed, private, region, age, rate_limit, "
        "format, network, incomplete, no_url) in RAW_DIR/_download_ledger.jsonl. The summary says how "
        "many videos, annotated clips and hours were obtained per subset.\n\n"
        "720p and above on YouTube are separate video and audio streams merged by ffmpeg (PATH or the "
        "imageio-ffmpeg package of the extra); without ffmpeg only single-file formats are fetched.\n\n"
        "Examples: hdtf3d hdtf download HDTF/HDTF_dataset --dry-run; hdtf3d hdtf download "
        "HDTF/HDTF_dataset -o raw/ --jobs 4 --rate-limit 4M --cookies cookies.txt\n\n"
        + exit_codes(0, 1, 2, c0="every video obtained (or --dry-run)",
                     c1="some videos failed (see the ledger)")
    ),
)
@click.argument("annotations_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("-o", "--out", "raw_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder for the videos (created if needed); required unless --dry-run.")
@click.option("--jobs", default=2, show_default=True, type=click.IntRange(1, 32),
              help="Videos downloaded at the same time (YouTube rate-limits many parallel downloads).")
@click.option("--rate-limit", default=None, metavar="R",
              help="Bytes per second per download, e.g. 500K, 4M (default: unlimited).")
@click.option("--cookies", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="Netscape cookies.txt for age-restricted videos or YouTube's 'not a bot' check.")
@click.option("--retries", default=3, show_default=True, type=click.IntRange(0, 20),
              help="Extra attempts after a network error or rate limit.")
@click.option("--retry-wait", default=5.0, show_default=True, type=click.FloatRange(0.0, 3600.0), metavar="S",
              help="Seconds before the first retry; doubles with each further one.")
@click.option("--dry-run", is_flag=True,
              help="Print the plan (videos, clips, hours per subset) from the lists; no network, no files.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@one_line_errors
def download(annotations_dir: Path, raw_dir: Path | None, jobs: int, rate_limit: str | None,
             cookies: Path | None, retries: int, retry_wait: float, dry_run: bool, as_json: bool) -> None:
    from hdtf3d.errors import require
    from pipelines.hdtf_download import VideoOutcome, format_summary, run_download
    from pipelines.hdtf_fetch import FetchConfig, find_deno, find_ffmpeg, parse_rate

    if raw_dir is None and not dry_run:
        raise click.UsageError("-o/--out RAW_DIR is required (or use --dry-run)")
    ffmpeg = deno = None
    if not dry_run:
        require("yt_dlp", extra="download")
        ffmpeg = find_ffmpeg()
        if ffmpeg is None:
            click.secho("WARNING: no ffmpeg (PATH or pip install imageio-ffmpeg): only single-file formats "
                        "(YouTube: at most 360p) can be fetched", err=True, fg="yellow")  # fmt: skip
        deno = find_deno()
        if deno is None:
            click.secho("WARNING: no deno (pip install deno): YouTube's player needs a JavaScript runtime, "
                        "without it yt-dlp may find few or no formats", err=True, fg="yellow")  # fmt: skip
    config = FetchConfig(rate_limit=parse_rate(rate_limit), cookies=cookies, retries=retries,
                         backoff_s=retry_wait, ffmpeg=ffmpeg, deno=deno)

    def progress(i: int, n: int, o: VideoOutcome) -> None:
        what = o.status if o.status != "failed" else f"FAILED ({o.reason}: {o.message})"
        size = f" {o.size_bytes / 1e6:.1f} MB" if o.size_bytes else ""
        height = f" {o.height}p" if o.height else ""
        click.echo(f"[{i}/{n}] {o.video.key}: {what}{height}{size}", err=True)

    summary = run_download(annotations_dir, raw_dir or Path("."), config, jobs, dry_run, progress)
    if as_json:
        emit_json(summary)
    else:
        click.echo(format_summary(summary))
    failed = 0 if dry_run else summary["total"]["failed"]["videos"]
    sys.exit(EXIT_PROBLEMS if failed else EXIT_OK)


COMMANDS: list[click.Command] = [hdtf]
