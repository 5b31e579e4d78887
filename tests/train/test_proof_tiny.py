"""``make proof`` end to end, tiny: real clips tracked, split by speaker, stage 1 + 2, evaluate, results.

Runs scripts/train_proof.sh on two short real clips of ../shared/media (two speakers, one held out),
with 20 + 3 training steps, and scores the committed demo clip (a third speaker) with final.pt through
OTHER (``--split all`` on a folder without a train split). It checks the plumbing and the files, not
the figures (those are the README's `make proof` table). Skips when ../shared/media is absent.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_make_proof_tiny_on_real_clips(tmp_path: Path) -> None:
    from tests.conftest import DEMO_CLIP, shared_media

    videos = tmp_path / "videos"
    videos.mkdir()
    for name in ("vrt_face4.mp4", "lp_s18_1280x720.mp4"):
        (videos / name).symlink_to(shared_media(name))
    out = tmp_path / "out"
    env = {**os.environ, "BIN": str(Path(sys.executable).parent), "STEPS1": "20", "STEPS2": "3",
           "TEST_SPEAKERS": "1", "THREADS": "1", "OTHER": str(DEMO_CLIP),
           "VAL_SPEAKERS": "0"}  # one training speaker: none to hold out (calibration: make proof)
    env.pop("SPEAKERS", None)
    r = subprocess.run(["bash", str(REPO / "scripts" / "train_proof.sh"), str(videos), str(out)], cwd=REPO,
                       env=env, capture_output=True, text=True, timeout=1500)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads((out / "results.json").read_text())
    assert set(doc["runs"]) == {"test", "other", "test_ref", "other_ref"}
    assert (out / "final.pt").stat().st_size > 0
    test, other = doc["runs"]["test"], doc["runs"]["other"]
    assert test["reference_s"] == 0 and "ref_mean" not in test  # the first scoring: no reference
    assert doc["runs"]["test_ref"]["reference_s"] == "auto" and "ref_mean" in doc["runs"]["other_ref"]
    assert doc["runs"]["other_ref"]["per_clip"][0]["reference_s"] == 2.0  # the 8 s demo clip: 2 s taken
    assert "LDE_mm below the reference mean's" in doc["checks"]["other_ref"]
    assert test["clips"] == 1 and test["split"] == "test" and other["clips"] == 1
    assert other["mean_baseline_source"] == "checkpoint" and other["per_clip"][0]["style"] == "neutral"
    for run in (test, other):
        for name in ("model", "mean"):
            assert run[name]["LDE_mm"] > 0 and run[name]["LVE_mm"] > 0
        # lp_s18 (a closed mouth over a voice-over) has no lip sync to score, wherever the split puts it;
        # the other real clips (vrt_face4, the demo clip) talk
        for clip in run["per_clip"]:
            assert clip["lip_sync_scored"] == (clip["clip"] != "lp_s18_1280x720"), clip["clip"]
            assert clip["model"]["lip_sync"]["best_lag"] in range(-5, 6)  # per clip: always reported
        assert run["still_mouth_clips"] == [c["clip"] for c in run["per_clip"] if not c["lip_sync_scored"]]
        overall = run["model"]["lip_sync"]["best_lag"]  # one clip per run: none when it is the still one
        assert (overall is None) == bool(run["still_mouth_clips"])
        assert overall is None or overall in range(-5, 6)
        assert len(run["per_clip"]) == run["clips"]
    assert set(doc["checks"]["test"]) >= {"LDE_mm below both baselines", "best lag within +-1 frame"}
    assert {"dataset", "stage1", "stage2", "evaluate_test", "evaluate_other_ref"} <= set(doc["timings_s"])
    md = (out / "results.md").read_text()
    assert "| model |" in md and "| mean |" in md and "| shifted |" in md and "Checks:" in md
    still = any(run["still_mouth_clips"] for run in doc["runs"].values())
    assert still == ("Not in the overall mouth r and sync: lp_s18" in md)


@pytest.mark.slow
def test_make_proof_tiny_refit_runs_its_jobs_in_parallel_and_averages_the_seeds(tmp_path: Path) -> None:
    """The default path: a held-out run + calibration, two refit seeds and two release seeds (every
    clip, test ones too) as parallel jobs; the refit's mean with the held-out calibration scores the test
    split (proof.pt), the release's (final.pt) the other folders; a failing job stops the proof with its
    log named."""
    from tests.conftest import shared_media

    videos = tmp_path / "videos"
    videos.mkdir()
    for name in ("pcavs_00015.mp4", "pcavs_00373.mp4", "real3d_may_5s.mp4"):  # 3 speakers, ~5 s each
        (videos / name).symlink_to(shared_media(f"corpus/{name}"))
    env = {**os.environ, "BIN": str(Path(sys.executable).parent), "STEPS1": "10", "STEPS2": "2",
           "TEST_SPEAKERS": "1", "THREADS": "1", "VAL_SPEAKERS": "1", "SEEDS": "2", "JOBS": "2",
           "REFERENCE_S": "0", "SPEAKERS": str(REPO / "scripts" / "corpus_speakers.csv")}  # one per clip
    out = tmp_path / "out"
    r = subprocess.run(["bash", str(REPO / "scripts" / "train_proof.sh"), str(videos), str(out)], cwd=REPO,
                       env=env, capture_output=True, text=True, timeout=1500)
    assert r.returncode == 0, r.stderr[-3000:]
    import torch

    final = torch.load(out / "final.pt", weights_only=True)
    proof = torch.load(out / "proof.pt", weights_only=True)
    calibrated = torch.load(out / "calibrated.pt", weights_only=True)["postprocess"]
    for model, seeds in ((proof, "all_seed"), (final, "release_seed")):  # each the mean of its two seeds
        assert len(model["members"]) == 1 and len(model["ensemble_of"]) == 2
        assert all(f"/{seeds}" in str(m) for m in model["ensemble_of"]), model["ensemble_of"]
        assert model["postprocess"] == calibrated
    manifest = json.loads((out / "shards" / "_manifest.json").read_text())
    test_speakers = {c["speaker"] for c in manifest["clips"].values() if c["split"] == "test"}
    assert test_speakers and test_speakers <= set(final["speakers"])  # final.pt saw them...
    assert not test_speakers & set(proof["speakers"])  # ...the model that scores them did not
    doc = json.loads((out / "results.json").read_text())
    assert {"stage1", "calibrate", "refit0_stage1", "refit1_stage2", "ensemble", "release0_stage1",
            "ensemble_release", "training_wall"} <= set(doc["timings_s"])
    assert any(f"evaluate {out}/proof.pt {out}/shards --split test" in c for c in doc["commands"])
    assert "proof.pt (scores the test split)" in (out / "results.md").read_text()
    spans = {n: [float(v) for v in (out / ".span" / n).read_text().split()] for n in ("heldout", "refit0")}
    assert spans["refit0"][0] < spans["heldout"][1] and spans["heldout"][0] < spans["refit0"][1]  # at once
    for name in ("heldout", "refit0", "refit1"):
        assert (out / "logs" / f"{name}.log").exists()
    script = str(REPO / "scripts" / "train_proof.sh")
    bad = subprocess.run(["bash", script, str(videos), str(tmp_path / "bad")], cwd=REPO,
                         env={**env, "VAL_SPEAKERS": "5"}, capture_output=True, text=True, timeout=600)
    assert bad.returncode == 1 and "proof: heldout failed" in bad.stderr and "heldout.log" in bad.stderr
    assert _gone(str(tmp_path / "bad"))  # the refits it had started are stopped
    # SIGTERM to the proof while its jobs train: it exits 143 and leaves no training process behind
    stopped = tmp_path / "stopped"
    long_env = {**env, "STEPS1": "400"}
    proc = subprocess.Popen(["bash", script, str(videos), str(stopped)], cwd=REPO, env=long_env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not _processes_mentioning(str(stopped / "all_seed")) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert _processes_mentioning(str(stopped / "all_seed")), "the refit jobs never started"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=120) == 143
    finally:
        proc.kill()
    assert _gone(str(stopped))


def _gone(text: str, timeout_s: float = 30.0) -> bool:
    """True once no process mentions ``text`` (a stopped process may take a moment to exit)."""
    deadline = time.monotonic() + timeout_s
    while _processes_mentioning(text) and time.monotonic() < deadline:
        time.sleep(0.5)
    return not _processes_mentioning(text)


def _processes_mentioning(text: str) -> list[int]:
    """Pids of this user's processes whose command line contains ``text`` (Linux /proc)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if text in (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids
