"""hdtf3d ensemble: the checkpoint of several seeds predicts the mean of their outputs, is read by evaluate
like any checkpoint, and refuses members of another recipe or other data and use as a training start."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from hdtf3d.cli import main
from hdtf3d.errors import ShardError
from hdtf3d.media.audio import load_audio
from hdtf3d.train.checkpoints import load_checkpoint
from hdtf3d.train.config import TrainConfig
from hdtf3d.train.ensemble import ensemble
from hdtf3d.train.evaluate import evaluate
from hdtf3d.train.geometry import FaceGeometry
from hdtf3d.train.inference import predict_at
from hdtf3d.train.trainer import train

from .conftest import DATA, TINY


@pytest.fixture(scope="module")
def other_seed(shard_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The trained_run recipe with another seed, fewer steps (a different network, same data)."""
    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("seed1")
    train(shard_dir, run, TrainConfig(steps=40, batch_size=8, lr=2e-3, data=DATA, seed=1,
                                      checkpoint_every=1000), TINY)
    return run / "last.pt"


def test_the_ensemble_predicts_the_mean_of_its_members(shard_dir: Path, trained_run: Path, other_seed: Path,
                                                        geometry: FaceGeometry, tmp_path: Path) -> None:
    out = tmp_path / "mean.pt"
    got = CliRunner().invoke(main, ["ensemble", str(trained_run / "last.pt"), str(other_seed), "--out",
                                    str(out), "--json"])
    assert got.exit_code == 0, got.output
    ens, a, b = load_checkpoint(out), load_checkpoint(trained_run / "last.pt"), load_checkpoint(other_seed)
    assert len(ens.networks) == 2 and [m["seed"] for m in ens.state["ensemble_of"]] == [0, 1]
    audio = load_audio(shard_dir / "audio" / "spkA_002.wav")
    assert audio is not None
    times = np.arange(40) / 25.0
    (e, j), (ea, ja), (eb, jb) = (predict_at(c, audio.samples, audio.sample_rate, times, 0)
                                  for c in (ens, a, b))
    assert not np.allclose(ea, eb)  # two different networks...
    np.testing.assert_allclose(e, (ea + eb) / 2, atol=1e-6)  # ...and the ensemble is their mean
    np.testing.assert_allclose(j, (ja + jb) / 2, atol=1e-6)
    scored = evaluate(out, shard_dir, geometry)
    assert scored["windows"] == evaluate(trained_run / "last.pt", shard_dir, geometry)["windows"]


def test_members_of_another_recipe_or_data_and_training_from_an_ensemble_are_refused(
        shard_dir: Path, trained_run: Path, other_seed: Path, tmp_path: Path) -> None:
    with pytest.raises(ShardError, match="at least two"):
        ensemble([trained_run / "last.pt"], tmp_path / "one.pt")
    state = torch.load(other_seed, weights_only=True)
    state["train_mean"] = state["train_mean"] + 1  # as if trained on other clips
    torch.save(state, tmp_path / "other_data.pt")
    with pytest.raises(ShardError, match="other data"):
        ensemble([trained_run / "last.pt", tmp_path / "other_data.pt"], tmp_path / "x.pt")
    state = torch.load(other_seed, weights_only=True)
    state["speakers"] = ["someone", "else"]
    torch.save(state, tmp_path / "other_speakers.pt")
    with pytest.raises(ShardError, match="another recipe"):
        ensemble([trained_run / "last.pt", tmp_path / "other_speakers.pt"], tmp_path / "x.pt")
    assert not (tmp_path / "x.pt").exists()
    ensemble([trained_run / "last.pt", other_seed], tmp_path / "mean.pt")
    with pytest.raises(ShardError, match="ensemble"):
        train(shard_dir, tmp_path / "run", TrainConfig(steps=2, data=DATA), TINY, init=tmp_path / "mean.pt")
