"""CLI: ``hdtf3d dataset`` — many videos (or HDTF annotations) into one resumable shard directory."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from hdtf3d.cli.common import assets_option, emit_json, exit_codes, one_line_errors
from hdtf3d.cli.track import av_offset_config, av_offset_options, fit_mode_options, run_config
from hdtf3d.errors import EXIT_OK, EXIT_PROBLEMS


@click.command(
    "dataset",
    help=(
        "Track many videos into one shard directory, in parallel, resumably.\n\n"
        "INPUT: video files, folders (searched recursively), globs, or .txt files listing paths. With "
        "--hdtf-annotations DIR (the HDTF_dataset folder of github.com/MRzzm/HDTF) each annotated interval "
        "of a source video (RD_Radio11.mp4 or Radio11.mp4) becomes clip RD_Radio11_<k>.\n\n"
        "Clips whose shard is valid and made with the same config + assets are skipped, so an "
        "interrupted run (even kill -9) is resumed by running the same command again. Failed clips go to "
        "SHARDS/_failures.jsonl and never stop the batch. Each clip runs in its own process: one that "
        "kills it (segfault, OOM kill) or whose worker/node is lost is retried --max-retries times in a "
        "fresh process, then recorded with its signal and stage; application errors are not retried.\n\n"
        "Cluster: start Ray on every machine (`ray start --head` on one, `ray start --address HEAD:6379` on "
        "the others), put INPUTs and SHARDS on a file system all of them see at the same path, and run "
        "with --backend ray --ray-address auto on the head (see docs/dataset.md, 'Many machines').\n\n"
        + exit_codes(0, 1, 2, 5, 6, c0="every clip ok", c1="some clips failed (see _failures.jsonl)")
    ),
)
@click.argument("inputs", nargs=-1, required=True, metavar="INPUT...")
@click.option("-o", "--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Shard directory (created if needed).")
@click.option("--workers", default=1, show_default=True, type=click.IntRange(min=1),
              help="Clips tracked in parallel; threads per worker = cores // workers (Ray: tasks in "
                   "flight over the cluster, CPUs per task = cluster CPUs // workers, at most one node's).")
@click.option("--backend", default="loky", show_default=True, type=click.Choice(["loky", "ray"]),
              help="loky: local process pool; ray: Ray tasks (pip install 'hdtf3d[ray]').")
@click.option("--ray-address", default=None, metavar="ADDR",
              help="Ray cluster to join ('auto' after `ray start --head`, or ray://host:10001); "
                   "default: a local Ray instance.")
@click.option("--max-retries", default=2, show_default=True, type=click.IntRange(min=0),
              help="Extra attempts of a clip whose process, worker or node died (never for bad input).")
@click.option("--gpus-per-worker", default=0.0, show_default=True, type=click.FloatRange(min=0.0),
              help="GPUs Ray reserves per worker; fractions share a GPU (0.25: four workers per GPU). "
                   "Ray only; the encoders use it only with a GPU runtime installed.")
@click.option("--hdtf-annotations", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder with HDTF's <RD|WDA|WRA>_annotion_time.txt (+ crop/resolution/url files).")
@click.option("--split-test", type=int, default=None, metavar="K",
              help="Seeded speaker-disjoint split with about K test clips.")
@click.option("--split-test-speakers", type=click.IntRange(min=1), default=None, metavar="K",
              help="Seeded speaker-disjoint split with exactly K test speakers (all their clips).")
@click.option("--split-file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Split file: lines '<clip_id> train|test', or JSON.")
@click.option("--speakers", "speakers_file", type=click.Path(dir_okay=False, exists=True, path_type=Path),
              default=None, help="CSV 'clip,speaker' (every clip listed; optional header): the speaker of "
              "each clip, stored in the manifest and used by the speaker splits and the trainer's style "
              "codes. Default: the clip id without a trailing '_<k>' (HDTF naming).")  # fmt: skip
@click.option("--seed", default=0, show_default=True, type=int,
              help="Seed of --split-test / --split-test-speakers.")
@click.option("--precision", type=click.Choice(["auto", "fp32", "bf16", "int8", "fp16"]), default="auto",
              show_default=True, help="Encoder precision, as in `hdtf3d track --precision` (resolved once, "
              "hashed into every shard's config).")  # fmt: skip
@fit_mode_options
@av_offset_options
@assets_option
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@one_line_errors
def dataset(
    inputs: tuple[str, ...],
    out_dir: Path,
    workers: int,
    backend: str,
    ray_address: str | None,
    max_retries: int,
    gpus_per_worker: float,
    hdtf_annotations: Path | None,
    split_test: int | None,
    split_test_speakers: int | None,
    split_file: Path | None,
    speakers_file: Path | None,
    seed: int,
    precision: str,
    expression_fit: str,
    encoders: str,
    max_av_offset: float | None,
    av_offset_action: str,
    av_align: bool,
    assets_dir: Path | None,
    as_json: bool,
) -> None:
    from hdtf3d.encoders.choice import demo_closing_line
    from pipelines.dataset import RunOptions, choose_split, plan_dataset, run_dataset, with_speakers
    from pipelines.dataset_summary import format_summary
    from pipelines.track import TrackConfig

    if encoders == "off" and expression_fit == "off":  # before anything is read or said
        raise click.UsageError("--encoders off needs --expression-fit on (nothing else gives the expression)")
    if sum(x is not None for x in (split_test, split_test_speakers, split_file)) > 1:
        raise click.UsageError("--split-test, --split-test-speakers and --split-file are mutually exclusive")
    if ray_address is not None and backend != "ray":
        raise click.UsageError("--ray-address needs --backend ray")
    if gpus_per_worker > 0 and backend != "ray":
        raise click.UsageError("--gpus-per-worker needs --backend ray")
    if backend == "ray":
        from hdtf3d.errors import require

        require("ray", extra="ray")
    plan = with_speakers(plan_dataset(inputs, hdtf_annotations), speakers_file)
    split = choose_split(plan, split_test, split_file, seed, out_dir, split_test_speakers)

    base = TrackConfig(av_offset=av_offset_config(max_av_offset, av_offset_action, av_align))
    run = run_config(base, expression_fit, encoders, assets_dir, precision=precision)  # hashed
    config, assets = run.config, run.assets
    options = RunOptions(workers=workers, backend=backend, ray_address=ray_address, max_retries=max_retries,
                         gpus_per_worker=gpus_per_worker, progress=sys.stderr.isatty() or not as_json)
    summary = run_dataset(plan, split, out_dir, config, assets, options)
    summary["demo_assets"] = bool(assets.any_demo)
    if as_json:
        emit_json(summary)
    else:
        click.echo(format_summary(summary))
        if assets.any_demo:
            closing = demo_closing_line(config.encoders, config.expression_fit.enabled)
            click.secho(closing, fg="yellow", bold=True)
    sys.exit(EXIT_PROBLEMS if summary["clips"]["failed"] else EXIT_OK)


COMMANDS: list[click.Command] = [dataset]
