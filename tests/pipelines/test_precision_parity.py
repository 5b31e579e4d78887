"""Fast encoder precision vs fp32 on the stored values of the bundled demo clip (first 2 s), for both
pipelines, and determinism: the same precision twice gives byte-identical shards.

The issue's bars (ψ and jaw within 2 % of their per-clip std, camera rotation within 0.1°, translation
within 0.1 % of depth; ``STORED_TOLERANCES``) are asserted for

- the default pipeline (landmark fit on): with demo weights ψ / jaw / camera come from the landmarks
  (zero-mean prior), so the encoders' precision barely reaches the stored values;
- the paper pipeline (``expression_fit.enabled=False``: ψ and jaw straight from E_e, smoothed), where
  the bars are known to fail with the random demo weights (bf16's error is ~55 % of the demo encoders'
  tiny crop-to-crop spread, and the camera is fitted with that ψ and jaw): a strict xfail, so it turns
  into a failure the day it passes. The measured figures are in the README.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from hdtf3d.assets.registry import resolve_assets
from hdtf3d.encoders.parity import STORED_TOLERANCES, stored_value_parity
from hdtf3d.shards.reader import read_shard
from pipelines.track import ClipSpec, TrackConfig, encoder_plan, track_clip
from tests.conftest import DEMO_CLIP

COLUMNS = ["expression", "pose_jaw", "cam_rotation", "cam_translation"]


def _config(precision: str, landmark_fit: bool) -> TrackConfig:
    config = TrackConfig()
    return replace(config, encoder_session=replace(config.encoder_session, precision=precision),
                   expression_fit=replace(config.expression_fit, enabled=landmark_fit))  # fmt: skip


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    assets = resolve_assets()
    plan = encoder_plan(_config("auto", True), assets)
    if plan.precision == "fp32":
        pytest.skip(f"no fast precision on this machine ({plan.reason})")
    spec = ClipSpec(video=DEMO_CLIP, clip_id="parity_demo", end_s=2.0)
    out: dict[str, Any] = {"plan": plan}
    for name, precision, fit in (("fp32", "fp32", True), ("fast", "auto", True), ("fast_again", "auto", True),
                                 ("fp32_paper", "fp32", False), ("fast_paper", "auto", False)):  # fmt: skip
        result = track_clip(spec, tmp_path_factory.mktemp(name), _config(precision, fit), assets)
        out[name] = result.shard_path
    return out


def _parity(runs: dict[str, Any], suffix: str) -> dict[str, float]:
    ref = read_shard(runs[f"fp32{suffix}"]).arrays(COLUMNS)
    fast = read_shard(runs[f"fast{suffix}"]).arrays(COLUMNS)
    figures = stored_value_parity(ref, fast)
    print(f"stored-value parity {runs['plan'].label} vs fp32 ({suffix or 'landmark fit'}): {figures}")
    return figures


def test_fast_precision_is_recorded_and_deterministic(runs: dict[str, Any]) -> None:
    meta = read_shard(runs["fast"]).metadata
    assert meta["encoder_runtime"]["precision"] == runs["plan"].precision
    assert meta["encoder_runtime"]["requested"] == "auto"
    assert meta["config"]["encoder_session"]["precision"] == runs["plan"].precision  # hashed as resolved
    assert meta["encoder_runtime"]["parity"]["within_tolerance"] is True
    assert read_shard(runs["fp32"]).metadata["encoder_runtime"]["parity"] is None
    assert Path(runs["fast"]).read_bytes() == Path(runs["fast_again"]).read_bytes()
    hashes = {read_shard(runs[k]).metadata["config_hash"] for k in ("fp32", "fast", "fast_again")}
    assert len(hashes) == 2  # the precision is part of the config hash


def test_stored_values_with_the_landmark_fit_meet_every_bar(runs: dict[str, Any]) -> None:
    figures = _parity(runs, "")
    assert all(figures[k] <= tol for k, tol in STORED_TOLERANCES.items()), figures


@pytest.mark.xfail(strict=True, reason="paper pipeline with demo encoder weights: see the module docstring")
def test_stored_values_of_the_paper_pipeline_meet_every_bar(runs: dict[str, Any]) -> None:
    figures = _parity(runs, "_paper")
    assert all(figures[k] <= tol for k, tol in STORED_TOLERANCES.items()), figures
