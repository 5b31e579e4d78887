"""Training and evaluation loops, checkpoints and the metrics log.

A run directory holds ``last.pt`` (model + optimiser + step + RNG state + configs + style speakers),
``metrics.jsonl`` (one JSON line per logged step) and ``config.json``. The batch of step ``s`` is a pure
function of (seed, s) (see :func:`hdtf3d.train.dataset.step_indices`) and the torch RNG state is saved, so
a resumed run continues exactly the loss curve of an uninterrupted one (the style dropout draws are a
function of (seed, s) too).

The checkpoint also stores the training set's per-style mean psi/jaw and overall mean
(:mod:`hdtf3d.train.offsets`): a ``target = "offset"`` network predicts psi/jaw minus its speaker's mean,
and ``evaluate``'s still-mean baseline needs no train split.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import default_collate
from tqdm import tqdm

from hdtf3d.errors import ShardError
from hdtf3d.shards.writer import atomic_write_bytes
from hdtf3d.train.checkpoints import Checkpoint, load_checkpoint, save_checkpoint
from hdtf3d.train.config import ModelConfig, TrainConfig
from hdtf3d.train.dataset import ShardWindows, step_indices
from hdtf3d.train.geometry import FaceGeometry
from hdtf3d.train.losses import mouth_closure_loss, predicted_lips_px, regression_loss
from hdtf3d.train.model import AnimationNet, one_hot
from hdtf3d.train.offsets import Offsets, compute_offsets
from hdtf3d.train.validation import choose_val_speakers

CHECKPOINT_NAME = "last.pt"
BEST_NAME = "best.pt"  #: the step with the best validation mouth r (with TrainConfig.val_speakers)
LOG_NAME = "metrics.jsonl"
STILL_KEY = "still_mouth_clips"  #: state key: the clips training left out (their face does not articulate)


@dataclass(frozen=True)
class TrainResult:
    """Outcome of :func:`train`: final step, last logged losses, run files."""

    step: int
    loss: float
    losses: dict[str, float]
    checkpoint: Path
    log: Path
    skipped_no_audio: list[str]  #: manifest clips left out because they have no audio
    #: clips left out because their face does not articulate (a closed mouth over a voice-over)
    skipped_still_mouth: list[str]


def _truncate_log(log: Path, step: int) -> None:
    """Keep only the log lines up to ``step`` (lines written after the last checkpoint are replayed)."""
    if not log.exists():
        return
    lines = []
    for ln in log.read_text().splitlines():
        try:
            if json.loads(ln)["step"] <= step:
                lines.append(ln)
        except (ValueError, KeyError, TypeError):  # a line cut short by a crash: it is replayed anyway
            continue
    atomic_write_bytes(log, "".join(ln + "\n" for ln in lines).encode())


def _batch(dataset: ShardWindows, indices: np.ndarray) -> dict[str, torch.Tensor]:
    return default_collate([dataset[int(i)] for i in indices])


def batch_losses(model: AnimationNet, batch: dict[str, torch.Tensor], config: TrainConfig,
                 geometry: FaceGeometry | None, offsets: torch.Tensor | None = None,
                 codes: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Forward one collated batch; returns ``loss`` (weighted total), ``reg`` and, in stage 2, ``mc``.

    offsets: (S, 53) per-style mean psi/jaw subtracted from the targets (``target = "offset"``; the
    speaker's own row, whatever code the window is fed); codes: (B,) style codes fed to the network
    (default: the speakers' own, ``batch["style"]``).
    """
    codes = batch["style"] if codes is None else codes
    pred_e, pred_j = model(batch["mel"], one_hot(codes, model.config.num_styles))
    if offsets is not None:
        off = offsets[batch["style"]][:, None, :]
        pred_e, pred_j = pred_e + off[..., :pred_e.shape[-1]], pred_j + off[..., pred_e.shape[-1]:]
    out = {"reg": regression_loss(pred_e, pred_j, batch["expression"], batch["pose_jaw"])}
    total = config.loss.reg_weight * out["reg"]
    if config.stage == 2:
        if geometry is None:
            raise ValueError("stage 2 needs the face-model geometry")
        b, t = pred_j.shape[:2]
        pred_px = predicted_lips_px(geometry, batch, pred_e, pred_j)
        out["mc"] = mouth_closure_loss(pred_px, batch["lips_px"].reshape(b * t, *batch["lips_px"].shape[2:]),
                                       batch["face_box"].reshape(b * t, 4), batch["lip_mask"].reshape(-1))
        total = total + config.loss.mc_weight * out["mc"]
    out["loss"] = total
    return out


def _codes(style: torch.Tensor, model: ModelConfig, config: TrainConfig, step: int) -> torch.Tensor:
    """Style codes fed at ``step``: each window's own, or the neutral code with ``style_dropout``
    probability (a pure function of (seed, step), so a resumed run draws the same)."""
    if not model.neutral_style or config.style_dropout <= 0:
        return style
    drop = np.random.default_rng([config.seed, step, 7]).random(len(style)) < config.style_dropout
    return torch.where(torch.from_numpy(drop), model.num_styles - 1, style)


def _masked_mel(mel: torch.Tensor, config: TrainConfig, step: int) -> torch.Tensor:
    """mel (B, T, 16, 80) -> the same with, per window, a band of up to ``data.freq_mask`` adjacent mel
    bins set to 0 over all its frames (the clip mean with the default per-clip normalised features; with
    raw Wav2Lip features, ``--preset paper``, 0 is a mid-level value): SpecAugment's frequency
    masking (Park et al., 2019), so no single band carries the prediction. A pure function of (seed, step)."""
    width_max = config.data.freq_mask
    if width_max <= 0:
        return mel
    rng = np.random.default_rng([config.seed, step, 11])
    bins = mel.shape[-1]
    widths = rng.integers(0, width_max + 1, len(mel))
    starts = rng.integers(0, bins - widths + 1)
    band = np.arange(bins)[None, :]
    keep = ~((band >= starts[:, None]) & (band < (starts + widths)[:, None]))  # (B, bins)
    return mel * torch.from_numpy(keep.astype(np.float32))[:, None, None, :]


def step_lr(config: TrainConfig, step: int) -> float:
    """The learning rate of optimiser step ``step`` (0-based): constant, or cosine-decayed to 0 at
    ``config.steps`` (a pure function of the step, so a resumed run continues the same schedule)."""
    if config.lr_schedule == "constant":
        return config.lr
    if config.lr_schedule != "cosine":
        raise ValueError(f"lr_schedule must be 'constant' or 'cosine', not {config.lr_schedule!r}")
    return config.lr * 0.5 * (1.0 + math.cos(math.pi * step / max(1, config.steps)))


def _held_out(shard_dir: Path, config: TrainConfig, base: Checkpoint | None) -> list[str] | None:
    """Validation speakers: the resumed / --init checkpoint's, else chosen when val_speakers > 0."""
    if base is not None and base.state.get("val_speakers") is not None:
        return list(base.state["val_speakers"])
    return choose_val_speakers(shard_dir, config.val_speakers, config.seed) if config.val_speakers else None


def _check_split(config: TrainConfig, base: Checkpoint | None, init: Path | None,
                 val: list[str] | None) -> None:
    """A run starts from weights of its own split (``base``: the --init checkpoint), and a ``--split
    all`` run holds nobody out (``val``: the validation speakers it would inherit)."""
    if base is not None and base.trained_split != config.split:
        raise ShardError(init, f"was trained with --split {base.trained_split}: start a --split "
                               f"{config.split} run from a checkpoint of the same split")
    if config.split == "all" and val:
        raise ShardError(init, f"holds out {', '.join(val)} for validation: a --split all run trains on "
                               "every speaker (start it from a checkpoint without --val-speakers)")


class _EarlyStop:
    """Validation on held-out speakers (:mod:`hdtf3d.train.validation`): writes ``best.pt``."""

    def __init__(self, shard_dir: Path, run_dir: Path, speakers: list[str], val: list[str] | None,
                 geometry: FaceGeometry | None, window: int, align_audio: bool = False) -> None:
        self.speakers, self.path, self.best = speakers, run_dir / BEST_NAME, -np.inf
        self.extra: dict[str, Any] = {"val_speakers": list(val)} if val else {}
        self.validator = None
        if val:
            if geometry is None:
                raise ValueError("validation speakers need the face-model geometry")
            from hdtf3d.train.validation import Validator

            self.validator = Validator(shard_dir, speakers, list(val), geometry, window, align_audio)

    def check(self, step: int, model: AnimationNet, optimizer: torch.optim.Optimizer, config: TrainConfig,
              stats: Offsets, log: Any) -> None:
        if self.validator is None:
            return
        r = self.validator.score(model, self.speakers, stats)
        log.write(json.dumps({"step": step, "val_mouth_r": r}) + "\n")
        if np.isfinite(r) and r > self.best:
            self.best = r
            save_checkpoint(self.path, model, optimizer, step, config, self.speakers, stats,
                            {**self.extra, "val_mouth_r": r})


def _resumed(ckpt_path: Path, config: TrainConfig, speakers: list[str], still: list[str]
             ) -> tuple[AnimationNet, torch.optim.Optimizer, int]:
    """Model, optimizer and step of the run's checkpoint (``--resume``), with the torch RNG restored;
    ShardError when the checkpoint is missing or was made with another stage, seed, batch or speakers."""
    if not ckpt_path.exists():
        raise ShardError(ckpt_path, "--resume given but the run has no checkpoint")
    ckpt = load_checkpoint(ckpt_path)
    saved = ckpt.state["train_config"]
    if any(saved[k] != getattr(config, k) for k in ("stage", "seed", "batch_size")):
        raise ShardError(ckpt_path, "resume needs the same --stage, --seed and --batch-size as the run")
    differs = _resume_differences(saved, config)
    if differs:
        raise ShardError(ckpt_path, "resume needs the run's own " + "; ".join(differs))
    if ckpt.state.get(STILL_KEY, []) != still:  # the clips trained on would differ from the run's
        raise ShardError(ckpt_path, f"the run's clips left out as not articulating differ from now's "
                                    f"({still or 'none'}): start a new run")
    if ckpt.speakers != speakers:
        raise ShardError(ckpt_path, "the shard directory's training speakers differ from the run's")
    optimizer = torch.optim.Adam(ckpt.model.parameters(), lr=config.lr)
    optimizer.load_state_dict(ckpt.state["optimizer"])
    torch.set_rng_state(ckpt.state["torch_rng"])
    return ckpt.model, optimizer, int(ckpt.state["step"])


def _resume_differences(saved: dict[str, Any], config: TrainConfig) -> list[str]:
    """What of ``config`` differs from the run's saved train config in a way that would change the rest
    of the run (the learning rate and its schedule, the data order and augmentations; with a cosine
    schedule the total steps), each as "--flag (the run's value)"; keys an older checkpoint lacks take
    their defaults."""
    default = TrainConfig()
    out = []
    if saved.get("split", default.split) != config.split:
        out.append(f"--split ({saved.get('split', default.split)})")
    if saved.get("lr", config.lr) != config.lr:
        out.append(f"--lr ({saved['lr']:g})")
    schedule = saved.get("lr_schedule", default.lr_schedule)
    if schedule != config.lr_schedule:
        out.append(f"--lr-schedule ({schedule})")
    elif schedule != "constant" and saved["steps"] != config.steps:
        out.append(f"--steps ({saved['steps']}: the {schedule} schedule spans them)")
    data = {**asdict(default.data), **saved.get("data", {})}
    for key, value in asdict(config.data).items():
        if json.dumps(data[key]) != json.dumps(value):
            shown = ",".join(f"{v:g}" for v in data[key]) if key == "speeds" else data[key]
            out.append(f"{DATA_FLAGS.get(key, 'data ' + key)} ({shown})")
    return out


DATA_FLAGS = {"balance": "--balance", "speeds": "--speeds", "freq_mask": "--freq-mask"}  #: DataConfig -> CLI


def _optimiser_step(model: AnimationNet, optimizer: torch.optim.Optimizer, dataset: ShardWindows,
                    config: TrainConfig, geometry: FaceGeometry | None, offsets: torch.Tensor | None,
                    step: int) -> dict[str, float]:
    """Step ``step`` (0-based) of a run: its batch (augmented), its learning rate, one Adam update;
    returns the step's losses."""
    batch = _batch(dataset, step_indices(dataset, config.seed, step, config.batch_size))
    batch["mel"] = _masked_mel(batch["mel"], config, step)
    losses = batch_losses(model, batch, config, geometry, offsets,
                          _codes(batch["style"], model.config, config, step))
    if config.lr_schedule != "constant":
        for group in optimizer.param_groups:
            group["lr"] = step_lr(config, step)
    optimizer.zero_grad(set_to_none=True)
    losses["loss"].backward()
    optimizer.step()
    return {k: float(v.detach()) for k, v in losses.items()}


def train(shard_dir: Path, run_dir: Path, config: TrainConfig, model_config: ModelConfig | None = None,
          geometry: FaceGeometry | None = None, resume: bool = False, init: Path | None = None,
          progress: bool = False) -> TrainResult:
    """Train (or resume) a run in ``run_dir`` on ``config.split`` of ``shard_dir`` (the train split, or
    every clip).

    model_config: network sizes (num_styles and window are set from the data); ignored on resume.
    geometry: face model + landmark embedding, required for stage 2 (mouth closure).
    init: a checkpoint whose weights start a new run (e.g. stage 2 from a stage-1 run).
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path, log_path = run_dir / CHECKPOINT_NAME, run_dir / LOG_NAME
    lip_ids = geometry.mouth_ids if geometry is not None else None
    source = ckpt_path if resume and ckpt_path.exists() else None if resume else init
    base = load_checkpoint(source) if source is not None else None
    if base is not None and base.members:
        raise ShardError(source, "an ensemble (hdtf3d ensemble) cannot start or continue a training run: "
                                 "use one of its members")
    mc = base.model.config if base is not None else (model_config or ModelConfig())
    val = _held_out(shard_dir, config, base)
    _check_split(config, None if resume else base, init, val)
    dataset = ShardWindows(shard_dir, config.split, config.data, lip_ids=lip_ids, fps=mc.fps,
                           mel_norm=mc.mel_norm, speaker_filter=(False, frozenset(val)) if val else None,
                           align_audio=mc.align_audio, drop_still_mouth=True)
    start = 0
    if resume:
        model, optimizer, start = _resumed(ckpt_path, config, dataset.speakers, dataset.still_mouth_clips)
        _truncate_log(log_path, start)
    else:
        if ckpt_path.exists():
            raise ShardError(run_dir, "holds a run already: pass --resume to continue it, or a new --out")
        torch.manual_seed(config.seed)
        if init is not None and base is not None:
            if base.speakers != dataset.speakers:
                still = (f" ({', '.join(dataset.still_mouth_clips)} left out: their face does not articulate)"
                         if dataset.still_mouth_clips else "")
                raise ShardError(init, "the shard directory's training speakers differ from the checkpoint's"
                                       + still)
            if base.model.config.window != config.data.window:
                t_ckpt = base.model.config.window
                raise ShardError(init, f"checkpoint T={t_ckpt} != window {config.data.window}")
            model = base.model
        else:
            mc = ModelConfig.from_dict({**mc.to_dict(), "window": config.data.window,
                                        "num_styles": len(dataset.speakers) + int(mc.neutral_style)})
            model = AnimationNet(mc)
        optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
        log_path.unlink(missing_ok=True)
        atomic_write_bytes(run_dir / "config.json", json.dumps(
            {"train": config.to_dict(), "model": model.config.to_dict(), "speakers": dataset.speakers,
             "shards": str(shard_dir), "init": str(init) if init else None}, indent=2).encode())
    stats = compute_offsets(dataset, model.config.neutral_style)
    offsets = torch.from_numpy(stats.style_offsets) if model.config.target == "offset" else None
    early = _EarlyStop(shard_dir, run_dir, dataset.speakers, val, geometry, model.config.window,
                       model.config.align_audio)
    early.extra[STILL_KEY] = dataset.still_mouth_clips  # recorded in every checkpoint; --resume compares
    model.train()
    last: dict[str, float] = {}
    bar = tqdm(range(start, config.steps), initial=start, total=config.steps, disable=not progress,
               desc=f"train stage {config.stage}")
    with open(log_path, "a") as log:
        for step in bar:
            last = _optimiser_step(model, optimizer, dataset, config, geometry, offsets, step)
            bar.set_postfix(loss=f"{last['loss']:.4g}")
            done = step + 1
            if done % config.log_every == 0 or done == config.steps:
                log.write(json.dumps({"step": done, **last}) + "\n")
                log.flush()
            if config.val_speakers and (done % config.val_every == 0 or done == config.steps):
                early.check(done, model, optimizer, config, stats, log)
            if done % config.checkpoint_every == 0 or done == config.steps:
                save_checkpoint(ckpt_path, model, optimizer, done, config, dataset.speakers, stats,
                                early.extra)
    if not last:  # nothing left to do: report the checkpoint's state
        save_checkpoint(ckpt_path, model, optimizer, start, config, dataset.speakers, stats, early.extra)
    return TrainResult(step=max(start, config.steps), loss=last.get("loss", float("nan")), losses=last,
                       checkpoint=ckpt_path, log=log_path, skipped_no_audio=dataset.skipped_no_audio,
                       skipped_still_mouth=dataset.still_mouth_clips)
