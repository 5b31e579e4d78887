"""CLI: ``hdtf3d assets list|check|install-flame|export-emoca|build-demo``."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from hdtf3d.assets.registry import ENV_VAR, USER_CACHE_TEXT, AssetSet, resolve_assets
from hdtf3d.cli.common import assets_option, emit_json, exit_codes, one_line_errors
from hdtf3d.errors import EXIT_ASSET, EXIT_OK

ORDER_HELP = (
    f"Resolution order, first match per asset: --assets DIR, ${ENV_VAR}, the user cache dir "
    f"(assets/ in {USER_CACHE_TEXT}), the bundled demo assets."
)



@click.group(
    "assets",
    help=(
        "Model files the pipeline uses: FLAME face model + MediaPipe embedding, EMOCA-v2 encoders, "
        "MediaPipe detector/mesh/iris. Real FLAME/EMOCA weights are registration-only: install them with "
        "install-flame / export-emoca; otherwise the bundled, clearly labelled demo assets are used.\n\n"
        + ORDER_HELP
    ),
)
def assets() -> None:
    pass


def _print_table(describe: dict[str, dict[str, object]], problems: dict[str, str | None]) -> None:
    for asset_id, info in describe.items():
        kind = "DEMO" if info["demo"] else "real"
        sha = str(info["sha256"] or "-")[:12]
        status = "" if problems.get(asset_id, None) is None else "  PROBLEM"
        click.echo(f"{asset_id:20s} {kind:4s} {str(info['source']):15s} {sha:12s} {info['file']}{status}")


@assets.command("list", help="List the asset in use for each id: demo or real, where from, sha256.\n\n"
                + ORDER_HELP + "\n\nExit codes: 0 ok; 5 a manifest is unreadable.")  # fmt: skip
@assets_option
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@one_line_errors
def list_assets(assets_dir: Path | None, as_json: bool) -> None:
    found = resolve_assets(assets_dir)
    if as_json:
        emit_json({"assets": found.describe(), "any_demo": found.any_demo, "problems": found.problems})
        return
    _print_table(found.describe(), dict(found.problems))
    for problem in found.problems.values():
        click.echo(problem, err=True)


@assets.command(
    "check",
    help=(
        "Verify every asset the pipeline needs: present and matching its manifest sha256 (cached by size "
        "and mtime). Prints one line per problem, with the command that fixes it.\n\n"
        + ORDER_HELP
        + "\n\nExit codes: 0 all assets usable; 5 something is missing or corrupt."
    ),
)
@assets_option
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@one_line_errors
def check(assets_dir: Path | None, as_json: bool) -> None:
    found = resolve_assets(assets_dir)
    problems = found.check()
    bad = {k: v for k, v in problems.items() if v is not None}
    fast = _precision_status(found, bad)
    if as_json:
        emit_json({"assets": found.describe(), "any_demo": found.any_demo, "problems": bad, "ok": not bad,
                   "encoder_precision": fast})  # fmt: skip
    else:
        _print_table(found.describe(), dict(problems))
        for line in bad.values():
            click.echo(f"hdtf3d: error: {line}", err=True)
        click.echo(f"{len(problems) - len(bad)}/{len(problems)} assets ok" + (
            "; DEMO assets in use (outputs are not meaningful)" if found.any_demo else ""))  # fmt: skip
        for line in fast["lines"]:
            click.echo(line)
    sys.exit(EXIT_ASSET if bad else EXIT_OK)


def _precision_status(found: AssetSet, bad: dict[str, str]) -> dict[str, Any]:
    """int8 model state and the cached parity records of the encoder files in use (optional extras)."""
    if "encoder_coarse" in bad or "encoder_expression" in bad:
        return {"int8": None, "parity": [], "lines": []}
    from hdtf3d.encoders.int8 import int8_problem, read_sidecar
    from hdtf3d.encoders.parity import DEFAULT_TOLERANCE, cached_records, line, summarise

    files = [found.path("encoder_coarse"), found.path("encoder_expression")]
    int8 = next((p for p in map(int8_problem, files) if p), None)
    shas = {found.entry(k).sha256 for k in ("encoder_coarse", "encoder_expression")}
    current = shas | {str((read_sidecar(f) or {}).get("sha256")) for f in files}
    records = [r for r in cached_records() if shas <= set(r.get("files_sha256", {}).values()) <= current]
    lines = [f"int8 encoders    {'ok' if int8 is None else int8}"]
    records = [summarise(r, DEFAULT_TOLERANCE) for r in records]
    lines += [f"{line(r)}  [{r['cache_file']}]" for r in records]
    if not records:
        lines.append("parity           none measured yet for these encoders (measured on first fast use)")
    return {"int8": int8 or "ok", "parity": records, "lines": lines}


@assets.command(
    "build-int8",
    help=(
        "Build the static int8 (QDQ) copies of the encoders in use, next to their fp32 ONNX files: "
        "<name>.int8.onnx plus <name>.int8.json (sha256 of both files, calibration frames). Calibrated "
        "on 64 real face crops of the bundled demo clip (even frames; parity is checked on odd ones); "
        "the same inputs give the same file. Used by --precision int8 / auto; run by `make setup` "
        "(about 20 s on 2 cores).\n\n" + exit_codes(0, 2, 5)
    ),
)
@assets_option
@one_line_errors
def build_int8_cmd(assets_dir: Path | None) -> None:
    from hdtf3d.encoders.int8 import build_int8, read_sidecar

    found = resolve_assets(assets_dir)
    for asset_id in ("encoder_coarse", "encoder_expression"):
        fp32 = found.path(asset_id)
        out = build_int8(fp32)
        record = read_sidecar(fp32) or {}
        click.echo(f"wrote {asset_id} int8: {out} sha256 {str(record.get('sha256'))[:12]}")


PARITY_HELP = (
    "Measure (or show the cached) parity with fp32 of every fast precision this machine can run, for the "
    "encoders in use, on 32 real face crops of the demo clip, and say what --precision auto picks and "
    "why. Measured once per set of encoder files (cached by sha256); `make setup` runs it.\n\n"
)


@assets.command("parity", help=PARITY_HELP + exit_codes(0, 2, 5))
@assets_option
@one_line_errors
def parity_cmd(assets_dir: Path | None) -> None:
    from hdtf3d.encoders.runtime import parity_report

    found = resolve_assets(assets_dir)
    click.echo("\n".join(parity_report(found.path("encoder_coarse"), found.path("encoder_expression"))))


@assets.command(
    "install-flame",
    help=(
        "Validate a FLAME model (FLAME 2020 generic_model.pkl, FLAME 2023 .pkl, or .npz; loaded without "
        "chumpy and without running pickled code) and its MediaPipe landmark embedding "
        "(mediapipe_landmark_embedding.npz), copy both into DIR (default: the user cache dir) and record "
        "their sha256 in DIR/manifest.json.\n\n"
        "Example: hdtf3d assets install-flame FLAME2020/generic_model.pkl --embedding "
        "mediapipe_landmark_embedding.npz\n\n" + exit_codes(0, 2, 5)
    ),
)
@click.argument("model", type=click.Path(path_type=Path, dir_okay=False, exists=True))
@click.option("--embedding", type=click.Path(path_type=Path, dir_okay=False, exists=True),
              help="FLAME's MediaPipe landmark embedding .npz (needed unless DIR has one).")  # fmt: skip
@click.option("--to", "to", type=click.Path(path_type=Path, file_okay=False), default=None,
              help=f"Assets folder to install into [default: assets/ in {USER_CACHE_TEXT}].")  # fmt: skip
@click.option("--flame-release", type=click.Choice(["2020", "2023"]), default=None,
              help="Which FLAME release the file is (default: from its name or folder, e.g. "
                   "FLAME2020/generic_model.pkl). EMOCA expects 2020; 2023 gets a warning.")  # fmt: skip
@click.option("--json", "as_json", is_flag=True, help="Print what was written as JSON on stdout.")
@one_line_errors
def install_flame_cmd(
    model: Path, embedding: Path | None, to: Path | None, flame_release: str | None, as_json: bool
) -> None:
    from hdtf3d.assets.install import install_flame

    entries = install_flame(model, embedding, to, flame_release)
    if as_json:
        emit_json({"ok": True, "installed": entries})
    else:
        for asset_id, entry in entries.items():
            click.echo(f"installed {asset_id}: {entry['file']} sha256 {entry['sha256'][:12]}")
    face = entries["face_model"]
    if face.get("warning"):
        click.secho(f"{model}: warning: {face['warning']}", err=True, fg="yellow")
    elif "flame_release" in face and face["flame_release"] is None:
        click.echo(f"{model}: note: FLAME release not in the file name; recorded as unknown "
                   "(EMOCA expects FLAME 2020; say so with --flame-release 2020)", err=True)  # fmt: skip


@assets.command(
    "export-emoca",
    help=(
        "Export a real EMOCA(-v2) checkpoint's coarse (E_c) and expression (E_e) encoders to ONNX "
        "(opset 17, dynamic batch; input 'image' (B,3,224,224) float32 RGB in [0,1]), check onnxruntime "
        "against torch on a random batch (max abs diff <= 1e-4, printed) and write DIR/manifest.json with "
        "the sha256s. The checkpoint is read without running pickled code.\n\n"
        "Example: hdtf3d assets export-emoca EMOCA_v2_lr_mse_20/detail/checkpoints/deca-epoch=10.ckpt "
        "-o ~/.cache/hdtf3d/assets\n\n" + exit_codes(0, 2, 5)
    ),
)
@click.argument("checkpoint", type=click.Path(path_type=Path, dir_okay=False, exists=True))
@click.option("-o", "--out", "out_dir", type=click.Path(path_type=Path, file_okay=False), required=True,
              help="Assets folder to write the ONNX files and manifest.json into.")  # fmt: skip
@click.option("--expression-pose", type=click.Choice(["jaw", "global"]), default=None,
              help="What E_e's 3 extra outputs are if it has 53 (default: jaw, as in EMOCA-v2).")  # fmt: skip
@click.option("--json", "as_json", is_flag=True, help="Print what was written as JSON on stdout.")
@one_line_errors
def export_emoca_cmd(checkpoint: Path, out_dir: Path, expression_pose: str | None, as_json: bool) -> None:
    from hdtf3d.encoders.export import export_emoca

    entries = export_emoca(checkpoint, out_dir, expression_pose)  # type: ignore[arg-type]
    if as_json:
        emit_json({"ok": True, "written": entries, "out": str(out_dir)})
        return
    for asset_id, entry in entries.items():
        click.echo(f"wrote {asset_id}: {out_dir / entry['file']} sha256 {entry['sha256'][:12]} "
                   f"outputs {','.join(entry['outputs'])}")  # fmt: skip


@assets.command(
    "build-demo",
    help=(
        "Rebuild the bundled demo assets in hdtf3d/assets/demo: MediaPipe models from the "
        "mediapipe==0.10.21 wheel (pip download), the demo face model on MediaPipe's canonical mesh, and "
        "the demo EMOCA-v2 encoders (seeded weights, DEMO — NOT MEANINGFUL; ~200 MB, not committed, "
        "built by `make setup` with --encoders-only). Rewrites the demo manifest.json.\n\n"
        + exit_codes(0, 2, 5)
    ),
)
@click.option("--encoders-only", is_flag=True, help="Only (re)build the demo encoders (no download).")
@click.option("--wheel", type=click.Path(path_type=Path, dir_okay=False, exists=True), default=None,
              help="Use this mediapipe wheel instead of downloading it.")  # fmt: skip
@click.option("--json", "as_json", is_flag=True, help="Print what was written as JSON on stdout.")
@one_line_errors
def build_demo_cmd(encoders_only: bool, wheel: Path | None, as_json: bool) -> None:
    from hdtf3d.assets.build_demo import build_demo

    written = [str(p) for p in build_demo(encoders_only=encoders_only, wheel=wheel)]
    if as_json:
        emit_json({"ok": True, "written": written})
    else:
        for path in written:
            click.echo(f"wrote {path}")


COMMANDS: list[click.Command] = [assets]
