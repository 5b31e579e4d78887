"""``--encoders auto|on|off``: whether a run loads the EMOCA encoders, decided once from the resolved assets,
and the one set of demo-asset notices (stderr warning, closing line, shard metadata) that agree with it.

With the bundled demo weights the encoders are fixed-seed random: they measure nothing, take most of a
CPU run's time and would fill ``shape``, ``albedo``, ``light_sh``, ``cam_weak`` and the ``*_encoder``
columns with numbers. ``auto`` (the CLI default) therefore runs them only when the resolved encoder
weights are real; ``on`` runs them whatever they are (tests, the precision machinery), ``off`` never.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hdtf3d.assets.registry import AssetSet

ENCODER_ASSETS = ("encoder_coarse", "encoder_expression")
ENCODER_MODES = ("auto", "on", "off")


@dataclass(frozen=True)
class EncoderChoice:
    """What ``--encoders`` resolved to for one run."""

    run: bool  #: load and run E_c / E_e
    requested: str  #: auto, on or off, as asked
    reason: str  #: one line saying why (printed once by the CLI for ``auto``)


def choose_encoders(requested: str, assets: AssetSet, expression_fit: bool) -> EncoderChoice:
    """Resolve ``requested`` (auto|on|off) against the resolved ``assets``.

    ``auto`` is on when both encoder assets resolve to real (non-demo) files, off when either is a demo
    file or missing; with ``expression_fit`` False it is on (nothing else gives the expression)."""
    if requested not in ENCODER_MODES:
        raise ValueError(f"--encoders must be one of {ENCODER_MODES}, not {requested!r}")
    if requested != "auto":
        return EncoderChoice(requested == "on", requested, f"--encoders {requested}")
    if not expression_fit:
        return EncoderChoice(True, "auto", "encoders: auto -> on (--expression-fit off: the encoders give "
                             "the expression)")
    entries = [assets.entries.get(k) for k in ENCODER_ASSETS]
    if all(e is not None and not e.demo for e in entries):
        return EncoderChoice(True, "auto", "encoders: auto -> on (real encoder weights)")
    why = ("the resolved encoder weights are the bundled demo ones (fixed-seed random: they measure nothing)"
           if any(e is not None and e.demo for e in entries) else "no encoder weights are installed")
    return EncoderChoice(False, "auto", f"encoders: auto -> off: {why}; expression, jaw, eyes and shape come "
                         "from the landmark fit and the encoder columns are null (--encoders on runs them)")


def demo_warning(encoders_ran: bool) -> str:
    """The stderr warning (and shard ``demo_warning`` metadata) for a run that used demo assets."""
    encoders = ("the encoder weights are fixed-seed random (NOT meaningful): albedo/light and the encoder "
                "columns are not real; " if encoders_ran else
                "the encoders did not run (their demo weights measure nothing; encoder columns null); ")
    return (
        "DEMO ASSETS: the face model is MediaPipe's canonical mesh with synthetic bases, NOT FLAME; "
        + encoders
        + "detection, landmarks, head pose and camera are real, and expression/jaw/eyes/shape, when fitted "
        "to the landmarks (metadata expression_fit), follow the real face but in the demo model's bases, "
        "not FLAME's. Install real assets with `hdtf3d assets`."
    )


def demo_closing_line(encoders_ran: bool, expression_fit: bool) -> str:
    """The summary's last line for a run that used demo assets; says the same as :func:`demo_warning`."""
    if not expression_fit:
        return ("DEMO ASSETS WERE USED: shape/expression/albedo/light are NOT meaningful "
                "(random encoder weights).")
    tail = ("the encoder columns (albedo, light, cam_weak, *_encoder) are NOT meaningful." if encoders_ran
            else "the encoders were off, their columns are null.")
    return ("DEMO ASSETS WERE USED: expression/jaw/eyes/shape follow the face in the demo model's bases "
            "(not FLAME); " + tail)
