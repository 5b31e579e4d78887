"""The audio-to-expression network of paper §3.2 (torch).

Audio encoder (Wav2Lip-style 2D conv stack with residual blocks) -> per-frame feature a'_t -> linear +
learned positional embedding -> temporal self-attention layers -> linear -> A~; the one-hot style code ->
embedding s_emb -> MLP -> (gamma, delta), B = gamma * A~ + delta; two MLP heads give psi~ and jaw~.
"""

from __future__ import annotations

import torch
from torch import nn

from hdtf3d.train.config import ModelConfig


class ConvBlock(nn.Module):
    """Conv2d + BatchNorm + ReLU; with ``residual`` the input is added before the ReLU (Wav2Lip block)."""

    def __init__(self, cin: int, cout: int, stride: int = 1, residual: bool = False) -> None:
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel_size=3, stride=stride, padding=1)
        self.norm = nn.BatchNorm2d(cout)
        self.residual = residual

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (N, cin, H, W) -> (N, cout, H', W')."""
        y = self.norm(self.conv(x))
        if self.residual:
            y = y + x
        return torch.relu(y)


class AudioEncoder(nn.Module):
    """Mel window (N, 16, 80) -> audio feature (N, audio_dim).

    The window is laid out as a one-channel image of (mel bins x time), as in Wav2Lip; the first stage
    has stride ``first_stride``, every later one halves both axes, then a global average pool and a
    linear layer give the feature.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        cin = 1
        for i, cout in enumerate(config.conv_channels):
            layers.append(ConvBlock(cin, cout, stride=config.first_stride if i == 0 else 2))
            layers.extend(ConvBlock(cout, cout, residual=True) for _ in range(config.res_blocks))
            cin = cout
        self.convs = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.out = nn.Linear(cin, config.audio_dim)

    def forward(self, mel: torch.Tensor) -> torch.Tensor:
        """mel: (N, 16, 80) -> (N, audio_dim)."""
        x = mel.transpose(1, 2).unsqueeze(1)  # (N, 1, 80 mel bins, 16 time steps)
        x = self.pool(self.convs(x)).flatten(1)
        return torch.relu(self.out(x))


def _mlp(din: int, hidden: int, dout: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(din, hidden), nn.ReLU(), nn.Linear(hidden, dout))


class StyleModulation(nn.Module):
    """One-hot style (B, S) -> s_emb -> MLP -> (gamma, delta); B = gamma * A~ + delta (paper eqs. 7-8).

    gamma is parameterised as 1 + MLP output so an untrained block starts close to the identity.
    """

    def __init__(self, num_styles: int, style_dim: int, feature_dim: int) -> None:
        super().__init__()
        self.embed = nn.Linear(num_styles, style_dim, bias=False)  # embedding layer applied to a one-hot
        self.mlp = _mlp(style_dim, feature_dim, 2 * feature_dim)

    def forward(self, features: torch.Tensor, style: torch.Tensor) -> torch.Tensor:
        """features: (B, T, d), style: (B, S) one-hot -> (B, T, d)."""
        gamma, delta = self.mlp(self.embed(style)).chunk(2, dim=-1)
        return (1.0 + gamma).unsqueeze(1) * features + delta.unsqueeze(1)


class AnimationNet(nn.Module):
    """Audio windows + style -> expression and jaw sequences."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.audio = AudioEncoder(config)
        self.proj_in = nn.Linear(config.audio_dim, config.model_dim)
        self.pos = nn.Parameter(torch.zeros(1, config.window, config.model_dim))
        nn.init.normal_(self.pos, std=0.02)
        layer = nn.TransformerEncoderLayer(config.model_dim, config.heads, config.ff_dim, config.dropout,
                                           batch_first=True)
        self.tsa = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False)
        self.proj_out = nn.Linear(config.model_dim, config.model_dim)
        self.style = StyleModulation(config.num_styles, config.style_dim, config.model_dim)
        self.head_expression = _mlp(config.model_dim, config.head_hidden, config.n_expression)
        self.head_jaw = _mlp(config.model_dim, config.head_hidden, config.n_jaw)

    def forward(self, mel: torch.Tensor, style: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """mel: (B, T, 16, 80), style: (B, S) one-hot -> (expression (B, T, 50), jaw (B, T, 3)).

        T may be at most ``config.window`` (the positional embedding length).
        """
        b, t = mel.shape[:2]
        if t > self.config.window:
            raise ValueError(f"window of {t} frames exceeds the model's T = {self.config.window}")
        a = self.audio(mel.reshape(b * t, *mel.shape[2:])).reshape(b, t, -1)
        a_hat = self.proj_in(a) + self.pos[:, :t]
        a_tilde = self.proj_out(self.tsa(a_hat))
        feats = self.style(a_tilde, style)
        return self.head_expression(feats), self.head_jaw(feats)


def one_hot(index: torch.Tensor, num_styles: int) -> torch.Tensor:
    """index: (B,) int64 -> (B, num_styles) float32 one-hot style codes."""
    return torch.nn.functional.one_hot(index, num_styles).to(torch.float32)
