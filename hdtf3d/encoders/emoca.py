"""EMOCA-v2 encoders as torch modules whose parameter names match EMOCA's Lightning checkpoint.

EMOCA (Danecek et al., CVPR 2022; code: radekd91/emoca ``gdl/models/DECA.py``, ``DecaEncoder.py``) wraps
two ``ResnetEncoder`` s in a ``DecaModule`` whose ``deca`` attribute holds them, so the checkpoint's
``state_dict`` names them ``deca.E_flame.*`` (coarse encoder E_c) and ``deca.E_expression.*`` (expression
encoder E_e). Each is ``encoder`` (ResNet-50, 2048 features) followed by
``layers = Sequential(Linear(2048, 1024), ReLU, Linear(1024, outsize))``.

E_c's 236 outputs follow DECA's order ``shape 100, tex 50, exp 50, pose 6 (global 3, jaw 3), cam 3,
light 27``. E_e predicts the 50 expression coefficients, optionally followed by a pose: EMOCA's
``exp_deca_global_pose`` / ``exp_deca_jaw_pose`` flags add 3 (one of them) or 6 (both, global first).
The variant is inferred from the checkpoint's last layer (50, 53 or 56 outputs); 53 is ambiguous and
defaults to the jaw, which is the EMOCA-v2 configuration.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from hdtf3d.encoders.code_layout import (  # the torch-free layout of the codes
    COARSE_SPLITS,
    N_COARSE,
    ExpressionPose,
    expression_splits,
)
from hdtf3d.encoders.resnet import ResNet50


class ResnetRegressor(nn.Module):
    """EMOCA's ``ResnetEncoder``: ``(B, 3, 224, 224)`` in [0, 1] -> ``(B, outsize)`` raw code."""

    def __init__(self, outsize: int, width: int = 64, hidden: int = 1024) -> None:
        super().__init__()
        self.outsize = outsize
        self.encoder = ResNet50(width)
        self.layers = nn.Sequential(
            nn.Linear(self.encoder.feature_size, hidden), nn.ReLU(), nn.Linear(hidden, outsize)
        )

    @property
    def head(self) -> nn.Linear:
        """The last Linear layer (``layers.2``)."""
        last = self.layers[2]
        assert isinstance(last, nn.Linear)
        return last

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """image: (B, 3, 224, 224) float32 RGB in [0, 1] (no mean/std normalisation, as in DECA)."""
        return self.layers(self.encoder(image))


class NamedOutputs(nn.Module):
    """Export wrapper: splits a regressor's code into the named outputs of ``splits``."""

    def __init__(self, regressor: ResnetRegressor, splits: tuple[tuple[str, int], ...]) -> None:
        super().__init__()
        self.regressor = regressor
        self.sizes = [size for _, size in splits]
        self.names = [name for name, _ in splits]

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """image: (B, 3, 224, 224) -> one (B, size) tensor per split, in order."""
        return tuple(torch.split(self.regressor(image), self.sizes, dim=1))


@dataclass
class EmocaModules:
    """Both EMOCA-v2 encoders, in eval mode.

    coarse: E_c, 236 outputs laid out as COARSE_SPLITS.
    expression: E_e, 50 (+3 / +6) outputs laid out as expression_splits(expression_pose).
    expression_pose: which pose E_e predicts besides the expression.
    """

    coarse: ResnetRegressor
    expression: ResnetRegressor
    expression_pose: ExpressionPose

    def named(self) -> tuple[NamedOutputs, NamedOutputs]:
        """The (coarse, expression) export wrappers with named outputs."""
        return (
            NamedOutputs(self.coarse, COARSE_SPLITS),
            NamedOutputs(self.expression, expression_splits(self.expression_pose)),
        )


def build_emoca(
    expression_pose: ExpressionPose = "jaw", width: int = 64, hidden: int = 1024
) -> EmocaModules:
    """Fresh (randomly initialised) EMOCA-v2 encoders; ``width``/``hidden`` < default only in tests."""
    n_expression = sum(size for _, size in expression_splits(expression_pose))
    coarse = ResnetRegressor(N_COARSE, width, hidden).eval()
    expression = ResnetRegressor(n_expression, width, hidden).eval()
    return EmocaModules(coarse, expression, expression_pose)
