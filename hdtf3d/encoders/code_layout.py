"""The layout of EMOCA's output codes (names, sizes, order), torch-free so that code which only reads or
splits the codes (the ONNX runtime, the clip stage) does not import torch.

E_c's 236 outputs follow DECA's order ``shape 100, tex 50, exp 50, pose 6 (global 3, jaw 3), cam 3,
light 27``. E_e predicts the 50 expression coefficients, optionally followed by a pose (3: global or jaw,
6: both, global first); see :mod:`hdtf3d.encoders.emoca` for the modules.
"""

from __future__ import annotations

from typing import Literal

#: EMOCA's coarse code layout in output order: (our name, EMOCA name, size)
COARSE_SPLITS: tuple[tuple[str, int], ...] = (
    ("shape", 100),  # EMOCA 'shape'
    ("albedo", 50),  # EMOCA 'tex'
    ("expression", 50),  # EMOCA 'exp'
    ("pose_global", 3),  # EMOCA 'pose'[:, :3]
    ("pose_jaw", 3),  # EMOCA 'pose'[:, 3:]
    ("cam_weak", 3),  # EMOCA 'cam' = (scale, tx, ty), orthographic in the crop's [-1, 1] square
    ("light_sh", 27),  # EMOCA 'light' = 9 SH bands x RGB
)
N_COARSE = sum(size for _, size in COARSE_SPLITS)  # 236
N_EXPRESSION = 50

ExpressionPose = Literal["none", "jaw", "global", "global_jaw"]


def expression_splits(pose: ExpressionPose) -> tuple[tuple[str, int], ...]:
    """Named output layout of E_e for a pose variant (expression first, as in EMOCA's decompose_code)."""
    extra: dict[str, tuple[tuple[str, int], ...]] = {
        "none": (),
        "jaw": (("pose_jaw", 3),),
        "global": (("pose_global", 3),),
        "global_jaw": (("pose_global", 3), ("pose_jaw", 3)),
    }
    return (("expression", N_EXPRESSION), *extra[pose])


def infer_expression_pose(outsize: int, prefer: ExpressionPose | None = None) -> ExpressionPose:
    """E_e's pose variant from its output size (50 / 53 / 56); ``prefer`` resolves the 53 ambiguity."""
    if outsize == N_EXPRESSION:
        return "none"
    if outsize == N_EXPRESSION + 6:
        return "global_jaw"
    if outsize == N_EXPRESSION + 3:
        return prefer if prefer in ("jaw", "global") else "jaw"
    raise ValueError(f"expression encoder has {outsize} outputs; EMOCA uses 50, 53 or 56")
