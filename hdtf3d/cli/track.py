"""CLI: ``hdtf3d track VIDEO`` — one video -> one validated shard."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from hdtf3d.cli.common import assets_option, emit_json, exit_codes, one_line_errors
from hdtf3d.progress import Progress

if TYPE_CHECKING:
    from hdtf3d.assets.registry import AssetSet
    from hdtf3d.encoders.choice import EncoderChoice
    from hdtf3d.quality.av_offset import AvOffsetConfig
    from pipelines.track import TrackConfig, TrackResult


class Seconds(click.ParamType):
    """A finite, non-negative number of seconds (``nan``, ``inf`` and ``-1`` are usage errors, exit 2)."""

    name = "seconds"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> float:
        try:
            seconds = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number of seconds", param, ctx)
        if not math.isfinite(seconds) or seconds < 0:
            self.fail(f"{value!r} must be a finite number of seconds >= 0", param, ctx)
        return seconds


def _num(value: float, digits: int = 2) -> str:
    """A measured value, or "n/a" when it could not be measured (NaN, e.g. jitter of a 1-frame clip)."""
    return f"{value:.{digits}f}" if math.isfinite(value) else "n/a"


def _summary_lines(r: TrackResult) -> list[str]:
    lines = [
        f"clip            {r.clip_id}",
        f"shard           {r.shard_path}",
        f"audio           {r.wav_path or 'none (no audio stream)'}",
        f"frames          {r.num_frames} ({r.duration_s:.2f} s)",
        f"face found      {100 * r.face_ratio:.1f} %",
        f"residual px     median {_num(r.residual_median_px)}, p95 {_num(r.residual_p95_px)}",
        f"jitter          {r.jitter_source or 'raw'} {_num(r.jitter_raw, 4)} -> smoothed "
        f"{_num(r.jitter_smoothed, 4)} (|d[psi,jaw]|/frame)",
        f"wall time       {r.wall_s:.1f} s ({r.fps:.1f} fps)",
        f"encoders        {r.encoder_runtime}",
    ]
    if r.shot.get("segments", 1) > 1:  # the interval was split at cuts / identity switches
        after = f" (cut: {r.shot['cut']})" if r.shot.get("cut") else ""
        lines.append(f"shot            {r.shot['index']} of {r.shot['of']}, frames {r.shot['first_frame']}-"
                     f"{r.shot['first_frame'] + r.shot['num_frames'] - 1}{after}")
    if r.truncated:
        lines.append(f"INCOMPLETE INPUT {r.truncated}")
    return lines


def fit_mode_options(command: Callable[..., None]) -> Callable[..., None]:
    """``--expression-fit on|off`` and ``--encoders auto|on|off`` (``track`` and ``dataset``); turn them
    into the TrackConfig with :func:`run_config`."""
    command = click.option(
        "--encoders",
        type=click.Choice(["auto", "on", "off"]),
        default="auto",
        show_default=True,
        help="auto: run the EMOCA encoders only when real encoder weights are installed (the bundled demo "
        "weights are random and measure nothing), saying which once. off: landmarks only; no encoder is "
        "loaded (several times faster on a CPU); expression, jaw, eyes and shape come from the landmark "
        "fit; the encoder columns are null. on: always run them, demo weights included.",
    )(command)
    return click.option(
        "--expression-fit",
        type=click.Choice(["on", "off"]),
        default="on",
        show_default=True,
        help="Fit expression, jaw, eye poses and the clip shape to the landmarks (docs/expression-fit.md); "
        "off reproduces the paper's pipeline exactly (expression and jaw from the encoders, eyes zero).",
    )(command)


def av_offset_options(command: Callable[..., None]) -> Callable[..., None]:
    """``--max-av-offset``, ``--av-offset-action``, ``--av-align`` (``track`` and ``dataset``; see
    docs/in-the-wild.md); :func:`av_offset_config` turns them into the hashed ``TrackConfig.av_offset``."""
    command = click.option(
        "--av-align", is_flag=True,
        help="Shift the stored wav by the measured audio-video offset when its confidence is >= 0.1 (the "
        "footer records the measurement and the shift, stats.av_offset).",
    )(command)
    command = click.option(
        "--av-offset-action", type=click.Choice(["flag", "skip"]), default="flag", show_default=True,
        help="With --max-av-offset: flag such clips (footer and manifest 'flagged') or skip them (not "
        "published; exit 3 for track, a failed clip for dataset).",
    )(command)
    return click.option(
        "--max-av-offset", type=click.FloatRange(min=0), default=None, metavar="FRAMES",
        help="Flag (or skip) clips whose audio leads or lags the lips by more than FRAMES video frames "
        "(confident estimates only; every shard stores the estimate anyway).",
    )(command)


def av_offset_config(max_av_offset: float | None, av_offset_action: str, av_align: bool) -> AvOffsetConfig:
    """The ``TrackConfig.av_offset`` of the :func:`av_offset_options`."""
    from hdtf3d.quality.av_offset import AvOffsetConfig

    return AvOffsetConfig(max_offset_frames=max_av_offset, beyond_max=av_offset_action, align=av_align)


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """What ``track``/``dataset`` options resolve to, decided once per command."""

    config: TrackConfig  #: hashed into every shard
    assets: AssetSet  #: the assets this run uses (no encoder entries when the encoders are off)
    choice: EncoderChoice  #: what ``--encoders`` resolved to, and why


def run_config(config: TrackConfig, expression_fit: str, encoders: str, assets_dir: Path | None,
               device: str | None = None, precision: str | None = None) -> RunConfig:
    """``config`` with the :func:`fit_mode_options` (and encoder device/precision when given) applied,
    against the assets resolved from ``assets_dir``; prints the demo warning (and the ``auto`` decision)
    once on stderr. UsageError (exit 2) for ``--encoders off --expression-fit off``."""
    from hdtf3d.assets.registry import resolve_assets
    from hdtf3d.encoders.choice import choose_encoders, demo_warning
    from pipelines.track import used_assets

    if encoders == "off" and expression_fit == "off":
        raise click.UsageError("--encoders off needs --expression-fit on (nothing else gives the expression)")
    resolved = resolve_assets(assets_dir)
    choice = choose_encoders(encoders, resolved, expression_fit == "on")
    encoder = config.encoder_session
    if device is not None:
        encoder = dataclasses.replace(encoder, device=device)
    if precision is not None:
        encoder = dataclasses.replace(encoder, precision=precision)
    fit = dataclasses.replace(config.expression_fit, enabled=expression_fit == "on")
    config = dataclasses.replace(config, encoder_session=encoder, expression_fit=fit, encoders=choice.run)
    assets = used_assets(config, resolved)
    if assets.any_demo:
        click.secho(f"WARNING: {demo_warning(choice.run)}", err=True, fg="yellow", bold=True)
    if encoders == "auto":
        click.echo(choice.reason, err=True)
    for warning in assets.warnings:  # e.g. FLAME 2023 with EMOCA's FLAME 2020 codes
        click.secho(warning, err=True, fg="yellow")
    return RunConfig(config, assets, choice)


@click.command(
    "track",
    help=(
        "Track one video into the dataset folder OUT_DIR: OUT_DIR/frames/<clip_id>.parquet (+ "
        "OUT_DIR/audio/<clip_id>.wav, 16 kHz mono), and update OUT_DIR/_manifest.json and the dataset card "
        "OUT_DIR/README.md.\n\n"
        "Stages: decode (PyAV) -> face detection + 478 MediaPipe landmarks -> 224x224 crops -> EMOCA "
        "encoders (E_c, E_e) -> landmark fit (expression, jaw, eyes, clip shape, camera) -> RTS "
        "smoothing -> shard. The shard passes `hdtf3d validate OUT_DIR`.\n\n"
        "The encoders run only when real EMOCA weights are installed (`--encoders auto`, the default): the "
        "bundled demo weights are random and measure nothing, so with them `track` is landmarks only "
        "(a line says so, and so does every shard's metadata; `--encoders on` runs them anyway). The "
        "paper's encoder-only expression: `--expression-fit off`. Every shard also stores the clip's "
        "audio-video offset (`--max-av-offset`, `--av-align`: docs/in-the-wild.md). Install real assets "
        "with `hdtf3d assets`.\n\n"
        + exit_codes(0, 2, 3, 4, 5, 6)
    ),
)
@click.argument("video", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "-o",
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("shards"),
    show_default=True,
    help="Shard directory.",
)
@click.option(
    "--clip-id",
    default=None,
    help="Clip id (default: the video's file stem): names its files, so no '/', no leading '_' or '.', "
    "at most 200 bytes.",
)
@assets_option
@click.option("--start", "start_s", type=Seconds(), default=None, help="Clip start, seconds (>= 0).")
@click.option("--end", "end_s", type=Seconds(), default=None, help="Clip end (exclusive), seconds.")
@click.option(
    "--batch-size",
    type=click.IntRange(1, 1024),
    default=32,
    show_default=True,
    help="Frames per batch through perception and the encoders.",
)
@click.option(
    "--device",
    type=click.Choice(["auto", "cpu", "cuda"]),
    default="auto",
    show_default=True,
    help="Execution provider for the encoders (auto: CUDA when onnxruntime has it).",
)
@click.option(
    "--precision",
    type=click.Choice(["auto", "fp32", "bf16", "int8", "fp16"]),
    default="auto",
    show_default=True,
    help="Encoder precision. auto: the fastest one this machine supports (fp16 on a GPU; int8, then "
    "bf16 with OpenVINO on CPUs with VNNI/AMX/AVX512-BF16) whose parity with fp32, measured once on "
    "real face crops and cached, is within tolerance; else fp32, saying why. The choice, its runtime "
    "and parity are recorded in the shard.",
)
@click.option(
    "--threads",
    type=click.IntRange(1, 256),
    default=None,
    help="Threads per inference session (default: all cores).",
)
@click.option(
    "--split",
    type=click.Choice(["train", "test"]),
    default=None,
    help="Split recorded for this clip in the manifest (default: keep the recorded one, else none).",
)
@fit_mode_options
@av_offset_options
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@click.option("--no-progress", is_flag=True,
              help="No progress (a bar on a terminal; in a log a plain line every 5 s and the stages).")
@one_line_errors
def track_command(
    video: Path,
    out_dir: Path,
    clip_id: str | None,
    assets_dir: Path | None,
    start_s: float | None,
    end_s: float | None,
    batch_size: int,
    device: str,
    precision: str,
    threads: int | None,
    split: str | None,
    expression_fit: str,
    encoders: str,
    max_av_offset: float | None,
    av_offset_action: str,
    av_align: bool,
    as_json: bool,
    no_progress: bool,
) -> None:
    from hdtf3d.code_cache import imports_without_gc

    with imports_without_gc():  # the console script's start-up (hdtf3d/code_cache.py)
        from hdtf3d import threads as thread_budget
        from hdtf3d.encoders.choice import demo_closing_line
        from hdtf3d.media.decode import probe_video
        from hdtf3d.shards.card import write_card
        from hdtf3d.shards.manifest import load_manifest, update_manifest
        from pipelines.track import ClipSpec, TrackConfig, track_clip

    if threads is not None:
        thread_budget.apply(thread_budget.ThreadBudget(intra_op=threads))
    if clip_id is None:  # --clip-id '' is an empty clip id (exit 2, checked by track_clip), not the stem
        clip_id = video.stem
    info = probe_video(video)  # bad input fails here, before anything else is said or loaded
    load_manifest(out_dir, missing_ok=True)  # so does a folder whose manifest is unsafe (exit 6), before work
    base = TrackConfig(batch_size=batch_size, av_offset=av_offset_config(max_av_offset, av_offset_action,
                                                                          av_align))
    run = run_config(base, expression_fit, encoders, assets_dir, device, precision)
    config, assets = run.config, run.assets
    spec = ClipSpec(video=video, clip_id=clip_id, start_s=start_s, end_s=end_s)
    span = (end_s if end_s is not None else info.duration_s) - (start_s or 0.0)
    total = max(1, round(span * info.fps)) if info.fps > 0 else None

    def record(clip: str, entry: dict[str, Any]) -> None:  # the published clip's checked entry, right
        # after its files are in place, in the block no signal cuts short: one manifest and card write
        kept = load_manifest(out_dir, missing_ok=True)["clips"].get(clip, {}).get("split")
        update_manifest(out_dir, {clip: {**entry, "split": split if split is not None else kept}})
        write_card(out_dir)

    with Progress(total, spec.clip_id, enabled=not (no_progress or as_json)) as bar:
        result = track_clip(spec, out_dir, config, assets, progress=bar.update, on_stage=bar.stage,
                            on_published=record, probed=info)  # fmt: skip
    _drop_replaced(out_dir, spec.clip_id, {r.clip_id for r in result.shots or [result]})
    for warning in result.warnings:  # partial input: said on stderr, recorded in the metadata
        click.secho(warning, err=True, fg="yellow")
    if as_json:
        emit_json(result.to_json())
    else:
        for part in result.shots or [result]:  # one clip per shot when the interval has cuts
            for line in _summary_lines(part):
                click.echo(line)
        if assets.any_demo:
            closing = demo_closing_line(config.encoders, config.expression_fit.enabled)
            click.secho(closing, fg="yellow", bold=True)


def _drop_replaced(out_dir: Path, source: str, published: set[str]) -> None:
    """Clips an earlier ``track`` of the same interval published and this one did not (another shot split,
    e.g. ``<clip>`` before a cut was found): their files and manifest entries go, the card is rewritten."""
    from hdtf3d.shards.card import write_card
    from hdtf3d.shards.layout import ShardLayout
    from hdtf3d.shards.manifest import load_manifest, update_manifest
    from pipelines.dataset_shots import source_of

    clips = load_manifest(out_dir, missing_ok=True)["clips"]
    stale = sorted(c for c, e in clips.items() if source_of(c, e) == source and c not in published)
    if not stale:
        return
    layout = ShardLayout.for_writing(out_dir, create=False)
    for clip_id in stale:
        layout.shard(clip_id).unlink(missing_ok=True)
        layout.wav(clip_id).unlink(missing_ok=True)
    update_manifest(out_dir, dict.fromkeys(stale))
    write_card(out_dir)


COMMANDS: list[click.Command] = [track_command]
