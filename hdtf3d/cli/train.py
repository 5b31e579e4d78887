"""CLI: ``hdtf3d train``, ``evaluate``, ``animate`` and ``emotion-template`` (the audio-driven trainer)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from hdtf3d.cli.common import assets_option, emit_json, one_line_errors

_EXIT = ("Exit codes: 0 ok; 2 usage or I/O error (bad options, unreadable labels/checkpoint options); "
         "3 unreadable audio; 5 face-model asset missing or corrupt; 6 shard, manifest or checkpoint "
         "unreadable or unusable.")

_DIR = click.Path(exists=True, file_okay=False, path_type=Path)
_FILE = click.Path(exists=True, dir_okay=False, path_type=Path)


def _geometry(assets_dir: Path | None) -> tuple[Any, Any]:
    from hdtf3d.assets.registry import resolve_assets
    from hdtf3d.train.geometry import load_geometry

    assets = resolve_assets(assets_dir)
    return load_geometry(assets.path("face_model"), assets.path("mediapipe_embedding")), assets


@click.command("train", help=(
    "Train the audio-driven animation network (paper §3.2) on the train split of a shard directory "
    "(clips whose manifest split is null count as train). Each sample is a window of T = 12 frames: per "
    "frame the 16x80 log-mel window of the clip's wav; targets are the expression psi (50) and jaw pose "
    "(3); the style code is one-hot over the training speakers (the manifest's speaker: `hdtf3d dataset "
    "--speakers FILE`, else the clip id without its trailing '_<k>') plus a last 'neutral' code for "
    "unseen speakers, fed instead of the speaker's with probability --style-dropout.\n\n"
    "Default preset (cpu), unlike the paper: clips are resampled to 25 fps; the log-mel features are "
    "normalised per clip (each bin minus its clip mean, over the clip's std: the recording channel "
    "removed); the network predicts psi/jaw minus its speaker's mean (stored in the checkpoint; the "
    "neutral code's is the training mean); Adam lr 1e-3. --preset paper keeps the paper's raw features, "
    "absolute targets and lr 1e-4 (also at 25 fps, with the neutral code).\n\n"
    "Stage 1: L2 regression on psi and jaw (eq. 9). Stage 2 adds the mouth-closure loss (eq. 10, weight "
    "0.1): all lip landmarks of the predicted mesh (MediaPipe's outer + inner contours of both lips, "
    "the 40 ids, those the face model's embedding holds), re-projected with each frame's camera, "
    "against the detected ones (landmarks_px), L1 in face-box units: (p - box centre) / (side / 2) with "
    "the frame's det_box_xyxy and side = max(width, height), so the face spans [-1, 1] whatever the "
    "resolution or framing (the paper's landmarks are face-crop coordinates; pixels / image size would "
    "weigh lambda_mc 3-5x less). Frames without landmarks, box or camera are left out. The paper's "
    "photometric and emotion-consistency losses are NOT implemented: they need a differentiable "
    "renderer and a pretrained emotion network.\n\n"
    "RUN_DIR gets last.pt (model, optimiser, step, RNG state), metrics.jsonl (one JSON line per step: "
    "step, loss, reg[, mc]) and config.json. --resume continues the same loss curve exactly (the batch "
    "of each step depends only on --seed and the step).\n\n"
    "--preset paper: the paper's sizes (512-d audio feature, Wav2Lip-sized encoder) and batch sizes "
    "(128 in stage 1, 16 in stage 2); --preset cpu (default): a small network that trains on a laptop "
    "CPU, batch 16. T = 12 and lambda_mc = 0.1 are the paper's in both. The paper's "
    "two-stage schedule: hdtf3d train shards/ --out runs/s1 --preset paper --steps N1; then hdtf3d "
    "train shards/ --out runs/s2 --preset paper --stage 2 --init runs/s1/last.pt --steps N2 (the paper "
    "does not give N1, N2).\n\n" + _EXIT))
@click.argument("shards", type=_DIR)
@click.option("--out", "run_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Run directory (created).")
@click.option("--steps", type=click.IntRange(min=1), default=1000, show_default=True,
              help="Total optimiser steps (a resumed run continues up to this number).")
@click.option("--batch-size", type=click.IntRange(min=1), default=None,
              help="Windows per step [default: the preset's: paper 128 (stage 1) / 16 (stage 2); cpu 16].")
@click.option("--lr", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Adam learning rate [default: the preset's: paper 1e-4, cpu 1e-3].")
@click.option("--style-dropout", type=click.FloatRange(0.0, 1.0), default=0.1, show_default=True,
              help="Probability that a window is fed the neutral style code (trains it for unseen speakers).")
@click.option("--val-speakers", type=click.IntRange(min=0), default=0, show_default=True,
              help="Hold out K training speakers (seeded); every --val-every steps score their mouth r with "
                   "the neutral style and keep the best step as RUN_DIR/best.pt (early stopping).")
@click.option("--val-every", type=click.IntRange(min=1), default=100, show_default=True,
              help="Steps between validations (with --val-speakers).")
@click.option("--split", "split", type=click.Choice(["train", "all"]), default="train", show_default=True,
              help="Train on the train split, or on every clip of SHARDS, test ones too: a release model, "
                   "once the test split's figures are taken with a model that never saw them (make proof's "
                   "final.pt). Not with --val-speakers.")
@click.option("--stage", type=click.IntRange(1, 2), default=1, show_default=True,
              help="1: regression only; 2: + mouth closure (needs the face model).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds weights, data order, dropout.")
@click.option("--resume", is_flag=True, help="Continue RUN_DIR/last.pt (same --stage/--seed/--batch-size).")
@click.option("--init", "init", type=_FILE, default=None,
              help="Start a new run from this checkpoint's weights (e.g. stage 2 from stage 1).")
@click.option("--checkpoint-every", type=click.IntRange(min=1), default=100, show_default=True,
              help="Steps between checkpoints (one is always written at the end).")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="CPU threads for torch (default: torch's choice; 1 is faster on a busy machine).")
@click.option("--preset", type=click.Choice(["cpu", "paper"]), default="cpu", show_default=True,
              help="Network and batch sizes: the paper's, or a small CPU-friendly network (the network "
                   "size is ignored with --resume/--init, which keep the checkpoint's).")
@click.option("--balance", type=click.Choice(["window", "speaker"]), default="window", show_default=True,
              help="Data order: every window once per epoch, or the same number of windows from each "
                   "speaker (drawn with replacement), so long clips do not outweigh short ones.")
@click.option("--lr-schedule", type=click.Choice(["constant", "cosine"]), default="constant",
              show_default=True, help="Learning rate per step: constant, or cosine-decayed to 0 at --steps.")
@click.option("--speeds", default="1", show_default=True,
              help="Speed perturbation: comma-separated speeds each training clip is also read at, audio "
                   "resampled and motion re-timed together (e.g. 0.9,1,1.1).")
@click.option("--freq-mask", type=click.IntRange(0, 40), default=0, show_default=True,
              help="Frequency masking: per training window up to this many adjacent mel bins zeroed.")
@click.option("--align-audio/--no-align-audio", default=None,
              help="Shift each training clip's audio windows by its measured audio-video offset "
                   "(hdtf3d.train.sync) [default: the preset's: off in both; ignored with --resume/--init].")
@assets_option
@click.option("--json", "as_json", is_flag=True, help="Print the final step and losses as JSON.")
@one_line_errors
def train_cmd(shards: Path, run_dir: Path, steps: int, batch_size: int | None, lr: float | None,
              style_dropout: float, val_speakers: int, val_every: int, split: str, stage: int,
              seed: int, resume: bool, init: Path | None, checkpoint_every: int, threads: int | None,
              preset: str, balance: str, lr_schedule: str, speeds: str, freq_mask: int,
              align_audio: bool | None, assets_dir: Path | None, as_json: bool) -> None:
    from dataclasses import replace

    from hdtf3d.train.config import PRESET_BATCH, PRESET_LR, DataConfig, TrainConfig, preset_model
    from hdtf3d.train.trainer import train

    if resume and init is not None:
        raise click.UsageError("--resume and --init exclude each other")
    if split == "all" and val_speakers:
        raise click.UsageError("--split all trains on every speaker: none is left to hold out "
                               "(--val-speakers needs --split train)")
    if batch_size is None:
        batch_size = PRESET_BATCH[preset][stage]
    if threads is not None:
        from hdtf3d import threads as thread_budget

        thread_budget.apply(thread_budget.ThreadBudget(intra_op=threads))
    config = TrainConfig(steps=steps, batch_size=batch_size, lr=PRESET_LR[preset] if lr is None else lr,
                         lr_schedule=lr_schedule,
                         stage=stage, seed=seed, checkpoint_every=checkpoint_every,
                         style_dropout=style_dropout, val_speakers=val_speakers, val_every=val_every,
                         split=split,
                         data=DataConfig(balance=balance, speeds=_speeds(speeds), freq_mask=freq_mask))
    geometry = _geometry(assets_dir)[0] if stage == 2 or val_speakers else None
    model_config = preset_model(preset)
    if align_audio is not None:
        model_config = replace(model_config, align_audio=align_audio)
    result = train(shards, run_dir, config, model_config, geometry, resume=resume, init=init,
                   progress=not as_json)
    summary = {"step": result.step, **result.losses, "checkpoint": str(result.checkpoint),
               "log": str(result.log), "skipped_no_audio": result.skipped_no_audio,
               "skipped_still_mouth": result.skipped_still_mouth}
    if as_json:
        emit_json(summary)
    else:
        click.echo(f"step {result.step}: " + ", ".join(f"{k} {v:.5g}" for k, v in result.losses.items())
                   + f"; checkpoint {result.checkpoint}")
        for skipped, why in ((result.skipped_no_audio, "without audio"),
                             (result.skipped_still_mouth, "whose face does not articulate")):
            if skipped:
                more = " ..." if len(skipped) > 10 else ""
                click.echo(f"skipped {len(skipped)} clips {why}: {', '.join(skipped[:10])}{more}")


def _speeds(text: str) -> tuple[float, ...]:
    """'0.9,1,1.1' -> (0.9, 1.0, 1.1): distinct positive speeds in the order given."""
    try:
        values = tuple(dict.fromkeys(float(v) for v in text.split(",") if v.strip()))
    except ValueError:
        raise click.BadParameter(f"{text!r}: comma-separated numbers, e.g. 0.9,1,1.1",
                                 param_hint="--speeds") from None
    if not values or any(not 0.5 <= v <= 2.0 for v in values):
        raise click.BadParameter(f"{text!r}: speeds between 0.5 and 2", param_hint="--speeds")
    from hdtf3d.train.features import speed_ratio

    for v in values:
        try:
            speed_ratio(v)
        except ValueError as err:
            raise click.BadParameter(str(err), param_hint="--speeds") from None
    return values


@click.command("evaluate", help=(
    "Score a checkpoint with the paper's metrics (§4.2) on the --split clips of a shard directory, next "
    "to two baselines on the same windows, so every number has a reference: 'mean' = the train split's "
    "mean psi/jaw held still (a model that ignores the audio), 'shifted' = the clip's own ground truth "
    "one window (T frames) later (real lip motion at the wrong time). A useful model beats both.\n\n"
    "Two readings of each metric, labelled: the paper's (LDE/LVE/EDE/EVE, metres of face-model space: "
    "per frame the L2 norm of the whole flattened vertex-set difference, eqs. 17-18) and the per-vertex "
    "mean distance (LDE_mm ... EVE_mm, millimetres; velocity errors in mm per frame). LDE/LVE use the "
    "MediaPipe inner upper + inner lower lip points, EDE/EVE all vertices. mouth_open_r: Pearson r "
    "between predicted and tracked (posed mesh) inner-lip opening, per clip then frame-weighted mean; "
    "mouth_open_r_detected: the same against the detected landmarks' opening. A clip whose face does "
    "not articulate (a closed mouth over a voice-over) is scored but left out of the overall r "
    "(still_mouth_clips).\n\n"
    "Predicted and ground-truth meshes share the clip identity; clips are cut into non-overlapping "
    "windows of T frames. Clips of training speakers use their style; others use --style. A folder "
    "made without --split-test has no test clips: make one (hdtf3d dataset ... --split-test K) or use "
    "--split all (then the scores include training frames and say nothing about generalisation).\n\n"
    + _EXIT))
@click.argument("checkpoint", type=_FILE)
@click.argument("shards", type=_DIR)
@click.option("--split", type=click.Choice(["test", "train", "all"]), default="test", show_default=True,
              help="Which manifest clips to score (null split counts as train).")
@click.option("--style", default="neutral", show_default=True,
              help="Style of speakers not seen in training: 'neutral', a style index or a training speaker.")
@click.option("--reference-seconds", type=click.FloatRange(min=0), default=None,
              help="> 0: each clip's first S seconds are its speaker's reference and are not scored; their "
                   "mean tracked psi/jaw replaces the style's stored mean in the model's output (an unseen "
                   "speaker's resting mouth is identity, which no audio carries), and a fourth predictor "
                   "'ref_mean' holds that mean still (what the reference alone gives). 0: no reference "
                   "(the paper's protocol). [default: auto = 2 s for every clip with at least two windows "
                   "after them, none for shorter clips]")
@assets_option
@click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON.")
@one_line_errors
def evaluate_cmd(checkpoint: Path, shards: Path, split: str, style: str, reference_seconds: float | None,
                 assets_dir: Path | None,
                 as_json: bool) -> None:
    from hdtf3d.train.evaluate import evaluate, format_table

    result = evaluate(checkpoint, shards, _geometry(assets_dir)[0], split=split, style=style,
                      reference_s=reference_seconds)
    if as_json:
        emit_json(result)
    else:
        for line in format_table(result):
            click.echo(line)


@click.command("animate", help=(
    "Synthesise per-frame FLAME parameters from an audio file (paper §3.4, eq. 14) into a shard of the "
    "frame schema (validates with hdtf3d validate), plus OUT's .wav next to it; watch it with hdtf3d "
    "render OUT -o OUT.mp4. Frames: round(duration x --fps) at t = i/fps. Expression and jaw come from "
    "the network with style --style; identity (shape, albedo, light) and the neck and eye poses from "
    "--reference; the head pose from --camera-from, followed frame by frame: its fitted camera is "
    "interpolated at the output frame times (rotations by slerp); when the audio is longer than that "
    "clip the camera plays back and forth (ping-pong), so the head never freezes or jumps.\n\n"
    "--reference and --camera-from take a shard (.parquet) or a video / still image, tracked on the fly "
    "with the default track settings and --assets (a reference video over its first "
    "--reference-seconds, a camera video whole).\n\n"
    "Rows are synthesised, not measured: face_found, fit_ok and interpolated are false and the "
    "detector and fit measurements (det_box, det_score, landmark_confidence, reprojection_px, the "
    "encoder's cam_weak / pose_global) are NaN; landmarks_px are the synthesised face's landmarks "
    "projected with each frame's camera (NaN for ids the face model does not embed). --emotion NAME "
    "adds --emotion-weight x the template from --templates (eq. 16) with psi components 1 and 4 "
    "(mouth) masked out.\n\n" + _EXIT))
@click.argument("audio", type=_FILE)
@click.option("--checkpoint", required=True, type=_FILE, help="Trained checkpoint (RUN_DIR/last.pt).")
@click.option("--style", default="neutral", show_default=True,
              help="Style: 'neutral' (any speaker; the training mean plus the motion shared by all "
                   "training speakers), a training speaker's name, or its index (config.json lists them).")
@click.option("--reference", required=True, type=_FILE,
              help="Identity + neck/eye poses: a shard, or a video / image tracked on the fly.")
@click.option("--camera-from", required=True, type=_FILE,
              help="Head pose followed frame by frame: a shard, or a video tracked on the fly.")
@click.option("--reference-seconds", type=click.FloatRange(min=0, min_open=True), default=4.0,
              show_default=True, help="Seconds of a --reference video tracked for the identity.")
@click.option("--speaker-mean", type=click.Choice(["style", "reference"]), default="style", show_default=True,
              help="The resting psi/jaw the predicted motion is added to: the style's stored mean (a "
                   "training speaker's own; the training mean for 'neutral'), or the --reference's own "
                   "mean over its face frames (an unseen speaker's resting mouth, as evaluate's speaker "
                   "reference; best with a reference video of the speaker talking).")
@click.option("-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Output shard (.parquet); its stem is the clip id.")
@click.option("--fps", type=click.FloatRange(min=0, min_open=True), default=25.0, show_default=True,
              help="Output frame rate.")
@click.option("--emotion", default=None, help="Emotion template name (e.g. angry).")
@click.option("--emotion-weight", type=click.FloatRange(0.0, 1.0), default=0.5, show_default=True,
              help="Emotion intensity w in [0, 1].")
@click.option("--templates", type=_FILE, default=None, help="templates.npz from hdtf3d emotion-template.")
@assets_option
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary.")
@one_line_errors
def animate_cmd(audio: Path, checkpoint: Path, style: str, reference: Path, camera_from: Path,
                reference_seconds: float, speaker_mean: str, out_path: Path, fps: float,
                emotion: str | None, emotion_weight: float, templates: Path | None, assets_dir: Path | None,
                as_json: bool) -> None:
    import tempfile

    from hdtf3d.train.animate import AnimateConfig, animate
    from hdtf3d.train.emotion import load_templates
    from pipelines.reference import shard_for

    template = None
    if emotion is not None:
        if templates is None:
            raise click.UsageError("--emotion needs --templates")
        template = load_templates(templates).template(emotion, templates)
    geometry, assets = _geometry(assets_dir)
    config = AnimateConfig(fps=fps, style=style, emotion=emotion, emotion_weight=emotion_weight,
                           speaker_mean=speaker_mean)
    with tempfile.TemporaryDirectory(prefix="hdtf3d-animate-") as tmp:
        ref_shard = shard_for(reference, "reference", assets, Path(tmp), reference_seconds)
        cam_shard = shard_for(camera_from, "camera", assets, Path(tmp))
        summary = animate(audio, checkpoint, ref_shard, cam_shard, out_path, geometry, config, template,
                          assets=assets.describe(), demo_assets=assets.any_demo,
                          inputs={"reference": str(reference), "camera_from": str(camera_from)})
    if as_json:
        emit_json(summary)
    else:
        click.echo(f"wrote {summary['shard']} ({summary['frames']} frames at {fps:g} fps), {summary['wav']}")


@click.command("emotion-template", help=(
    "Build emotion templates (paper §3.5): for each emotion in LABELS (CSV with header "
    "clip_id,frame_index,emotion), the mean expression psi over the labelled frames of SHARDS that have "
    "a measured face. --source expression_coarse (default, as the paper: E_c's psi) or expression (the "
    "stored training target: E_e's psi or the landmark-fitted one). The paper picks the frames with a "
    "pretrained emotion network run on MEAD; that network is not available here, so the labels come "
    "from you (any per-frame classifier). Writes an .npz with names, templates (E, 50), counts and "
    "source, for hdtf3d animate --emotion.\n\n" + _EXIT))
@click.argument("shards", type=_DIR)
@click.option("--labels", required=True, type=_FILE, help="CSV: clip_id,frame_index,emotion.")
@click.option("-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Output templates.npz.")
@click.option("--source", type=click.Choice(["expression_coarse", "expression"]), default="expression_coarse",
              show_default=True, help="Shard column averaged: E_c's psi (paper) or the training target.")
@click.option("--json", "as_json", is_flag=True, help="Print frame counts per emotion as JSON.")
@one_line_errors
def emotion_template_cmd(shards: Path, labels: Path, out_path: Path, source: str, as_json: bool) -> None:
    from hdtf3d.shards.writer import atomic_write_bytes
    from hdtf3d.train.emotion import build_templates, save_templates

    t = build_templates(shards, labels, source)
    atomic_write_bytes(out_path, save_templates(t))
    counts = {n: int(c) for n, c in zip(t.names, t.counts, strict=True)}
    if as_json:
        emit_json({"out": str(out_path), "counts": counts, "source": t.source})
    else:
        click.echo(f"wrote {out_path}: " + ", ".join(f"{n} ({c} frames)" for n, c in counts.items()))


@click.command("calibrate", help=(
    "Fit the post-processing of a checkpoint for unseen speakers on its held-out TRAINING speakers "
    "(train --val-speakers K; never the test split) and write the checkpoint with it to --out. Three "
    "corrections of the predicted deviation from the style's mean, on the model's 25 fps grid: an "
    "advance (frame t takes the network's frame t + k, -3..3, picked by the held-out speakers' "
    "mouth-opening r at lag 0, per clip, each clip once: a network that lags the audio is put back in "
    "sync), a Gaussian smoothing over time (sigma in frames, picked by that r) "
    "and a shrink factor (0 = the mean held still, 1 = unchanged; picked by the smallest LDE_mm/still + "
    "LVE_mm/still). evaluate and animate apply what the checkpoint stores; a checkpoint without it is "
    "used unchanged. --json prints the whole grid.\n\n"
    "Example: hdtf3d calibrate runs/s2/last.pt shards --out runs/final.pt\n\n"
    "--from CALIBRATED.pt (no SHARDS): copy the post-processing of a run of the same recipe that was "
    "calibrated with speakers held out, onto a model refitted on all of them (make proof does this).\n\n"
    + _EXIT))
@click.argument("checkpoint", type=_FILE)
@click.argument("shards", type=_DIR, required=False)
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Where the calibrated checkpoint is written (may be CHECKPOINT itself).")
@click.option("--from", "source", type=_FILE, default=None,
              help="Copy the post-processing of this calibrated checkpoint instead of fitting it.")
@assets_option
@click.option("--json", "as_json", is_flag=True, help="Print the chosen values and the grid as JSON.")
@one_line_errors
def calibrate_cmd(checkpoint: Path, shards: Path | None, out_path: Path, source: Path | None,
                  assets_dir: Path | None, as_json: bool) -> None:
    from hdtf3d.train.calibrate import calibrate, copy_postprocess

    if (shards is None) == (source is None):
        raise click.UsageError("give SHARDS (fit on the held-out speakers) or --from CALIBRATED.pt, not both")
    if source is not None:
        copied = copy_postprocess(checkpoint, source, out_path)
        if as_json:
            emit_json(copied)
        else:
            click.echo(f"wrote {out_path}: post-processing {copied['postprocess']} from {source}")
        return
    assert shards is not None
    result = calibrate(checkpoint, shards, _geometry(assets_dir)[0], out_path)
    if as_json:
        emit_json(result)
    else:
        post, got, still = result["postprocess"], result["chosen"], result["still"]
        click.echo(f"wrote {out_path}: smooth_frames {post['smooth_frames']:g}, shrink {post['shrink']:g} "
                   f"(held-out speakers {', '.join(result['val_speakers'])}: LDE_mm {got['LDE_mm']:.4f} vs "
                   f"still {still['LDE_mm']:.4f}, LVE_mm {got['LVE_mm']:.4f} vs {still['LVE_mm']:.4f}, "
                   f"mouth r {got['mouth_open_r']})")


@click.command("ensemble", help=(
    "Write one checkpoint whose output is the mean of several trainings of the same recipe on the same "
    "data (other --seed), e.g. three seeds of stage 2. Seeds trained on a few minutes of video differ a lot "
    "on unseen speakers; their mean is steadier (docs/training.md). The members must share the speakers, "
    "their stored means and the network configuration. evaluate, animate and calibrate read the result "
    "like any checkpoint; it cannot start or continue a training run.\n\n"
    "Example: hdtf3d ensemble runs/s2_seed0/last.pt runs/s2_seed1/last.pt runs/s2_seed2/last.pt "
    "--out runs/mean.pt\n\n" + _EXIT))
@click.argument("checkpoints", nargs=-1, required=True, type=_FILE)
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Where the ensemble checkpoint is written.")
@click.option("--json", "as_json", is_flag=True, help="Print the members as JSON.")
@one_line_errors
def ensemble_cmd(checkpoints: tuple[Path, ...], out_path: Path, as_json: bool) -> None:
    from hdtf3d.train.ensemble import ensemble

    result = ensemble(list(checkpoints), out_path)
    if as_json:
        emit_json(result)
    else:
        click.echo(f"wrote {out_path}: the mean of {len(result['members'])} networks")


COMMANDS: list[click.Command] = [train_cmd, evaluate_cmd, animate_cmd, emotion_template_cmd, calibrate_cmd,
                                 ensemble_cmd]
