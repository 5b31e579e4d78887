"""Typed configs of the trainer: one dataclass per concern, each field documented once with its default."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of the animation network (paper §3.2). The default is small enough to train on a CPU
    (``--preset cpu``); ``ModelConfig.paper()`` (``--preset paper``) gives the paper's 512-d audio
    feature with a Wav2Lip-sized encoder. The paper does not state the transformer's width, depth or
    heads; the paper preset's 512 / 4 / 8 are our choice."""

    mel_frames: int = 16  #: mel frames per video frame window (0.2 s at 80 mel frames/s)
    mel_bins: int = 80  #: mel bins
    conv_channels: tuple[int, ...] = (16, 32, 64)  #: channels of each conv stage of the audio encoder
    res_blocks: int = 1  #: residual blocks after each strided conv stage
    first_stride: int = 2  #: stride of the first conv stage (Wav2Lip and the paper preset: 1; 2: ~3x cheaper)
    audio_dim: int = 128  #: per-frame audio feature a'_t (paper: 512)
    model_dim: int = 128  #: transformer width d
    heads: int = 4  #: attention heads
    layers: int = 2  #: temporal self-attention (transformer encoder) layers
    ff_dim: int = 256  #: transformer feed-forward width
    dropout: float = 0.0  #: dropout in the transformer layers
    window: int = 12  #: temporal length T (learned positional embedding size)
    num_styles: int = 1  #: number of speaking styles (one-hot size = training speakers)
    style_dim: int = 32  #: style embedding size s_emb
    head_hidden: int = 128  #: hidden width of the expression and jaw MLP heads
    n_expression: int = 50  #: expression psi size
    n_jaw: int = 3  #: jaw pose size
    fps: float | None = 25.0  #: model frame rate; clips at another rate are resampled onto it (None: native)
    mel_norm: str = "clip"  #: audio features: "clip" (log-mel normalised per clip) or "none" (Wav2Lip's)
    target: str = "offset"  #: "offset": psi/jaw minus the style's mean (stored per style); "absolute" (paper)
    neutral_style: bool = True  #: last style code "neutral" (unseen speakers; trained by style dropout)
    align_audio: bool = False  #: train on audio windows shifted by each clip's measured A/V offset (sync.py)

    @classmethod
    def paper(cls, num_styles: int) -> ModelConfig:
        """Sizes closer to the paper (Wav2Lip-like encoder, 512-d audio feature)."""
        return cls(conv_channels=(32, 64, 128, 256), res_blocks=2, first_stride=1, audio_dim=512,
                   model_dim=512, heads=8, layers=4, ff_dim=1024, dropout=0.1, num_styles=num_styles,
                   style_dim=64, head_hidden=256, mel_norm="none", target="absolute")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["conv_channels"] = list(self.conv_channels)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; keys a checkpoint of an older version lacks get that version's
        behaviour (native frame rate, raw mel, absolute targets, no neutral style)."""
        d = {**LEGACY_MODEL, **d}
        d["conv_channels"] = tuple(d["conv_channels"])
        return cls(**d)


#: what a checkpoint written before the keys existed meant by them
LEGACY_MODEL: dict[str, Any] = {"fps": None, "mel_norm": "none", "target": "absolute", "neutral_style": False,
                                "align_audio": False}


#: stage -> windows per optimiser step of each preset (paper §4.1: 128 in stage 1, 16 in stage 2)
PRESET_BATCH: dict[str, dict[int, int]] = {"paper": {1: 128, 2: 16}, "cpu": {1: 16, 2: 16}}
#: Adam learning rate of each preset (paper: 1e-4; the small cpu network learns 10x faster at 1e-3)
PRESET_LR: dict[str, float] = {"paper": 1e-4, "cpu": 1e-3}


def preset_model(preset: str) -> ModelConfig:
    """The network sizes of a preset: ``paper`` (512-d audio feature) or ``cpu`` (the small default)."""
    if preset not in PRESET_BATCH:
        raise ValueError(f"unknown preset {preset!r} (paper or cpu)")
    return ModelConfig.paper(num_styles=1) if preset == "paper" else ModelConfig()


@dataclass(frozen=True)
class DataConfig:
    """How windows are cut from the shards."""

    window: int = 12  #: frames per training window T (paper: 12)
    stride: int = 1  #: frame step between consecutive training windows of a clip
    cache_clips: int = 64  #: clips kept decoded in memory (the data order visits clips in blocks of it)
    balance: str = "window"  #: "window": every window once per epoch; "speaker": each speaker alike
    speeds: tuple[float, ...] = (1.0,)  #: speed perturbation: each clip also at these speeds (audio + motion)
    freq_mask: int = 0  #: SpecAugment-style: up to this many adjacent mel bins of a window zeroed (0: off)


@dataclass(frozen=True)
class LossConfig:
    """Loss weights (paper §4.1)."""

    reg_weight: float = 1.0  #: lambda_reg, regression loss weight
    mc_weight: float = 0.1  #: lambda_mc, mouth-closure loss weight (stage 2 only)


@dataclass(frozen=True)
class TrainConfig:
    """One training run."""

    steps: int = 1000  #: total optimiser steps (a resumed run continues up to this number)
    batch_size: int = 16  #: windows per step (paper: 128 in stage 1, 16 in stage 2)
    lr: float = 1e-4  #: Adam learning rate (paper: 1e-4)
    lr_schedule: str = "constant"  #: "constant", or "cosine": lr * (1 + cos(pi * step / steps)) / 2
    stage: int = 1  #: 1 = regression only; 2 = regression + mouth closure
    style_dropout: float = 0.1  #: probability that a window's style code is replaced by the neutral one
    val_speakers: int = 0  #: training speakers held out (seeded) to pick the best step by their mouth r
    val_every: int = 100  #: steps between validations (with val_speakers > 0)
    seed: int = 0  #: seeds the weights, the data order and dropout
    #: the manifest split trained on: "train", or "all" (every clip, test ones too: a release model
    #: trained once the held-out figures are taken, e.g. ``make proof``'s final.pt)
    split: str = "train"
    checkpoint_every: int = 100  #: steps between checkpoints (one is always written at the end)
    log_every: int = 1  #: steps between metrics.jsonl lines
    data: DataConfig = field(default_factory=DataConfig)  #: windowing
    loss: LossConfig = field(default_factory=LossConfig)  #: loss weights

    def __post_init__(self) -> None:
        if self.split not in ("train", "all"):
            raise ValueError(f"split must be 'train' or 'all', not {self.split!r}")
        if self.split == "all" and self.val_speakers:
            raise ValueError("split 'all' trains on every speaker: none is left to hold out (val_speakers)")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
