"""Post-processing (smoothing, shrinkage) of predictions for unseen speakers, and its calibration guard."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from hdtf3d.errors import ShardError
from hdtf3d.train.checkpoints import Checkpoint
from hdtf3d.train.config import ModelConfig
from hdtf3d.train.inference import predict_at
from hdtf3d.train.model import AnimationNet
from hdtf3d.train.postprocess import STATE_KEY, PostProcess, advance, apply, gaussian_smooth


def test_smoothing_keeps_constants_and_ramps_and_damps_noise_by_the_kernel_energy() -> None:
    const = np.full((50, 3), 2.5)
    np.testing.assert_allclose(gaussian_smooth(const, 2.0), const, atol=1e-12)
    ramp = np.arange(60, dtype=np.float64)[:, None]
    # a symmetric kernel keeps a line exactly away from the edges (radius ceil(3 sigma) = 6)
    np.testing.assert_allclose(gaussian_smooth(ramp, 2.0)[6:-6], ramp[6:-6], atol=1e-9)
    noise = np.random.default_rng(0).normal(size=(40000, 1))
    k = np.exp(-0.5 * (np.arange(-3, 4) / 1.0) ** 2)
    k /= k.sum()
    expected_var = float((k ** 2).sum())  # white noise through the filter: variance * sum(k^2)
    assert abs(gaussian_smooth(noise, 1.0).var() / expected_var - 1) < 0.05
    np.testing.assert_array_equal(gaussian_smooth(noise[:10], 0.0), noise[:10])


def test_shrink_scales_the_deviation_and_identity_changes_nothing() -> None:
    dev = np.random.default_rng(1).normal(size=(30, 53)).astype(np.float32)
    np.testing.assert_array_equal(apply(dev, PostProcess()), dev)
    np.testing.assert_allclose(apply(dev, PostProcess(0.0, 0.4)), 0.4 * dev, rtol=1e-6)
    assert not apply(dev, PostProcess(0.0, 0.0)).any()
    with pytest.raises(ValueError):
        PostProcess(-1.0, 1.0)
    with pytest.raises(ValueError):
        PostProcess(0.0, 1.5)


def test_advance_moves_rows_earlier_and_repeats_the_edge() -> None:
    x = np.arange(6, dtype=np.float64)[:, None]
    np.testing.assert_array_equal(advance(x, 2)[:, 0], [2, 3, 4, 5, 5, 5])
    np.testing.assert_array_equal(advance(x, -1)[:, 0], [0, 0, 1, 2, 3, 4])
    np.testing.assert_array_equal(apply(x, PostProcess(advance_frames=1))[:, 0], [1, 2, 3, 4, 5, 5])


def test_state_round_trip_and_default() -> None:
    assert PostProcess.from_state({}).identity
    p = PostProcess(1.5, 0.25, -2)
    assert PostProcess.from_state({STATE_KEY: p.to_dict()}) == p
    assert PostProcess.from_state({STATE_KEY: {"smooth_frames": 1.0, "shrink": 0.5}}).advance_frames == 0


def _ckpt(post: PostProcess | None) -> Checkpoint:
    torch.manual_seed(0)
    model = AnimationNet(ModelConfig(num_styles=2))
    offsets = torch.from_numpy(np.random.default_rng(2).normal(size=(2, 53)).astype(np.float32))
    state = {"style_offsets": offsets, **({STATE_KEY: post.to_dict()} if post else {})}
    return Checkpoint(model=model, speakers=["a"], state=state, path=Path("x.pt"))


def test_predict_at_applies_the_stored_postprocess_to_the_deviation_only() -> None:
    sr, times = 16000, np.arange(60) / 25.0
    audio = np.random.default_rng(3).normal(scale=0.1, size=int(sr * 2.6)).astype(np.float32)
    plain_e, plain_j = predict_at(_ckpt(None), audio, sr, times, 1)
    post = PostProcess(2.0, 0.5, 1)
    got_e, got_j = predict_at(_ckpt(post), audio, sr, times, 1)
    off = _ckpt(None).state["style_offsets"][1].numpy()
    dev = np.concatenate([plain_e, plain_j], 1) - off
    want = off + 0.5 * gaussian_smooth(advance(dev, 1), 2.0)
    np.testing.assert_allclose(np.concatenate([got_e, got_j], 1), want, atol=1e-4)


def test_calibration_needs_held_out_speakers(tmp_path: Path) -> None:
    from hdtf3d.train.calibrate import fit_postprocess

    with pytest.raises(ShardError, match="--val-speakers"):
        fit_postprocess(_ckpt(None), tmp_path, None)  # type: ignore[arg-type]


def test_calibrate_cli_refuses_a_checkpoint_without_held_out_speakers(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from hdtf3d.cli import main
    from hdtf3d.train.checkpoints import save_checkpoint
    from hdtf3d.train.config import TrainConfig
    from hdtf3d.train.offsets import Offsets

    ck = _ckpt(None)
    stats = Offsets(ck.state["style_offsets"].numpy(), np.zeros(53, np.float32), 10)
    path = tmp_path / "last.pt"
    save_checkpoint(path, ck.model, torch.optim.Adam(ck.model.parameters()), 1, TrainConfig(), ["a"], stats)
    (tmp_path / "shards").mkdir()
    out = CliRunner().invoke(main, ["calibrate", str(path), str(tmp_path / "shards"), "--out",
                                    str(tmp_path / "cal.pt")])
    assert out.exit_code != 0 and "--val-speakers" in out.output, out.output
    assert not (tmp_path / "cal.pt").exists()


def _talking_clips(folder: Path, geometry: object) -> None:
    """Two synthetic clips of the held-out speaker spkV (60 and 72 frames)."""
    from tests.train.conftest import write_clip

    for seed, clip_id in enumerate(("spkV_000", "spkV_001")):
        write_clip(folder, clip_id, "train", n=60 + 12 * seed, seed=seed + 10, geometry=geometry)  # type: ignore[arg-type]


def _late_stand_in(folder: Path, monkeypatch: pytest.MonkeyPatch, noise: float, tmp_path: Path) -> Checkpoint:
    """A checkpoint (held-out speaker spkV) whose network outputs each clip of ``folder`` its true psi/jaw
    two frames late, plus seeded iid noise of ``noise`` x each column's std (clips told apart by length)."""
    import hdtf3d.train.inference as inference
    from hdtf3d.shards.reader import read_shard
    from hdtf3d.train.dataset import manifest_clips
    from tests.train.conftest import TINY

    truth = {}
    for _clip, shard, _wav, _split, _spk in manifest_clips(folder)[0]:
        s = read_shard(shard)
        truth[s.num_frames] = np.concatenate([s.array("expression"), s.array("pose_jaw")], 1)
    rng = np.random.default_rng(0)

    def late(model: object, mel: np.ndarray, style: int) -> tuple[np.ndarray, np.ndarray]:
        x = truth[len(mel)]
        out = x[np.clip(np.arange(len(x)) - 2, 0, len(x) - 1)] + noise * x.std(0) * rng.normal(size=x.shape)
        return out[:, :50].astype(np.float32), out[:, 50:].astype(np.float32)

    monkeypatch.setattr(inference, "predict_sequence", late)
    model = AnimationNet(ModelConfig.from_dict({**TINY.to_dict(), "window": 12, "num_styles": 2}))
    zeros = torch.zeros(2, 53)
    return Checkpoint(model=model, speakers=["spkA"], path=tmp_path / "x.pt",
                      state={"style_offsets": zeros, "train_mean": zeros[0], "train_frames": 1,
                             "val_speakers": ["spkV"]})


@pytest.mark.parametrize("noise", [0.0, 0.5])
def test_calibration_recovers_a_known_lag_on_synthetic_held_out_clips(
        tmp_path: Path, geometry: object, noise: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """A stand-in network whose output is the clip's true psi/jaw two frames late (+ seeded iid noise of
    0.5 x each column's std): the fit
    must choose advance 2; without noise nothing else (sigma 0, shrink 1), with noise a shrink < 1."""
    from hdtf3d.train.calibrate import fit_postprocess

    _talking_clips(tmp_path, geometry)
    ckpt = _late_stand_in(tmp_path, monkeypatch, noise, tmp_path)
    post, record = fit_postprocess(ckpt, tmp_path, geometry)  # type: ignore[arg-type]
    assert record["clips"] == 2 and post.advance_frames == 2
    if noise == 0:
        assert (post.smooth_frames, post.shrink) == (0.0, 1.0)
        assert record["chosen"]["LDE_mm"] < 1e-3 and record["chosen"]["mouth_open_r"] > 0.999
    else:
        assert post.shrink < 1


def test_calibration_leaves_a_still_mouth_out_of_its_mouth_r(
        tmp_path: Path, geometry: object, monkeypatch: pytest.MonkeyPatch) -> None:
    """A held-out clip whose face does not articulate (jitter over speech) is listed and left out of the
    r that picks the advance: the chosen r equals the one of the talking clips alone. With only such
    clips, calibration and --val-speakers validation fail with one line naming the fix."""
    import shutil

    from hdtf3d.train.calibrate import fit_postprocess
    from hdtf3d.train.validation import Validator
    from tests.train.conftest import write_clip

    talking, both, only_still = tmp_path / "talking", tmp_path / "both", tmp_path / "only_still"
    _talking_clips(talking, geometry)
    shutil.copytree(talking, both)
    for folder in (both, only_still):
        write_clip(folder, "spkV_002", "train", n=96, seed=3, geometry=geometry, still_mouth=True)  # type: ignore[arg-type]
    ckpt = _late_stand_in(both, monkeypatch, 0.0, tmp_path)
    _, alone = fit_postprocess(ckpt, talking, geometry)  # type: ignore[arg-type]
    post, record = fit_postprocess(ckpt, both, geometry)  # type: ignore[arg-type]
    assert record["clips"] == 3 and record["still_mouth_clips"] == ["spkV_002"] and post.advance_frames == 2
    assert alone["still_mouth_clips"] == [] and record["r_by_advance"] == alone["r_by_advance"]
    assert record["chosen"]["LDE_mm"] != alone["chosen"]["LDE_mm"]  # its distance errors count
    with pytest.raises(ShardError, match="no held-out clip of spkV articulates.*hold out other speakers"):
        fit_postprocess(ckpt, only_still, geometry)  # type: ignore[arg-type]
    with pytest.raises(ShardError, match="no clip of the held-out speakers spkV articulates"):
        Validator(only_still, ["spkA"], ["spkV"], geometry, window=12)  # type: ignore[arg-type]
    Validator(both, ["spkA"], ["spkV"], geometry, window=12)  # type: ignore[arg-type]  # two talk: fine


def test_calibrate_from_copies_the_held_out_runs_postprocess_onto_a_refit(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from hdtf3d.cli import main
    from hdtf3d.train.checkpoints import load_checkpoint, save_checkpoint
    from hdtf3d.train.config import TrainConfig
    from hdtf3d.train.offsets import Offsets

    ck = _ckpt(None)
    stats = Offsets(ck.state["style_offsets"].numpy(), np.zeros(53, np.float32), 10)
    refit, held_out = tmp_path / "refit.pt", tmp_path / "held_out.pt"
    for path in (refit, held_out):
        save_checkpoint(path, ck.model, torch.optim.Adam(ck.model.parameters()), 3, TrainConfig(), ["a"],
                        stats)
    runner = CliRunner()
    copy = ["calibrate", str(refit), "--from", str(held_out), "--out", str(tmp_path / "f.pt")]
    out = runner.invoke(main, copy)
    assert out.exit_code != 0 and "calibrate it first" in out.output  # nothing to copy yet
    state = torch.load(held_out, weights_only=True)
    state[STATE_KEY] = PostProcess(1.0, 0.25, 1).to_dict()
    state["postprocess_fit"] = {"val_speakers": ["v"]}
    torch.save(state, held_out)
    out = runner.invoke(main, copy)
    assert out.exit_code == 0, out.output
    final = load_checkpoint(tmp_path / "f.pt")
    assert PostProcess.from_state(final.state) == PostProcess(1.0, 0.25, 1)
    assert final.state["postprocess_fit"]["copied_from"]["checkpoint"] == str(held_out)
    assert final.state["postprocess_fit"]["val_speakers"] == ["v"]
    both = runner.invoke(main, ["calibrate", str(refit), str(tmp_path), "--from", str(held_out), "--out",
                                str(tmp_path / "g.pt")])
    assert both.exit_code == 2 and not (tmp_path / "g.pt").exists()  # SHARDS or --from, not both
