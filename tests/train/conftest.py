"""Fixtures for the trainer tests: face-model assets and a tiny synthetic shard set built with ShardWriter.

The synthetic clips pair audio with targets that are a function of it: each clip is a sequence of
6-frame segments, each segment a pure tone of one of four frequencies, and the targets (psi, jaw) of a
frame are fixed per tone. Landmarks are the exact projections of the ground-truth mesh, so the mouth
closure loss is zero at the ground truth.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from hdtf3d.face_model.flame import FaceModelData, save_face_model_npz
from hdtf3d.face_model.landmarks import LandmarkEmbedding, save_mediapipe_embedding
from hdtf3d.media.audio import wav_bytes
from hdtf3d.shards.columns import empty_columns
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.manifest import manifest_entry, update_manifest
from hdtf3d.shards.writer import ShardWriter, atomic_write_bytes
from hdtf3d.train.config import DataConfig, ModelConfig, TrainConfig
from hdtf3d.train.geometry import FaceGeometry, load_geometry, project
from hdtf3d.train.trainer import train

try:  # the clip fit's home moves (issue 26); the encoder column list is the same in either
    from hdtf3d.fitting.clip_tail import ENCODER_COLUMNS
except ImportError:  # pragma: no cover - before the move
    from pipelines.clip_fit import ENCODER_COLUMNS  # type: ignore[no-redef]

REPO = Path(__file__).resolve().parents[2]
DEMO_DIR = REPO / "hdtf3d" / "assets" / "demo" / "face_model"
FPS = 25.0
SR = 16000
TONES_HZ = (300.0, 700.0, 1500.0, 3200.0)
SEGMENT = 6  # frames per tone
IMAGE = (256, 256)
CAMERA: dict[str, Any] = {"cam_rotation": [0.05, -0.1, 0.0], "cam_translation": [0.0, 0.0, 0.6],
                          "focal_px": 600.0, "principal_point_px": [128.0, 128.0]}
TINY = ModelConfig(conv_channels=(8, 16), res_blocks=1, first_stride=2, audio_dim=32, model_dim=32, heads=2,
                   layers=1, ff_dim=64, style_dim=8, head_hidden=64)  # a network that trains in seconds
DATA = DataConfig(window=6, stride=2)
LANDMARK_BETA = np.linspace(1.0, -1.0, 100).astype(np.float32) * (np.arange(100) < 10)  #: a clip beta
CLIPS = {"spkA_000": "train", "spkA_001": "train", "spkB_000": None, "spkA_002": "test"}


def _synthetic_face_model(directory: Path) -> tuple[Path, Path]:
    """A 478-vertex FLAME-format model with an identity embedding (used only when the demo is absent)."""
    rng = np.random.default_rng(7)
    v = 478
    verts = rng.uniform(-0.07, 0.07, (v, 3))
    faces = np.stack([np.arange(v), (np.arange(v) + 1) % v, (np.arange(v) + 2) % v], 1)
    weights = np.zeros((v, 5))
    lower = verts[:, 1] < 0
    weights[lower, 2], weights[~lower, 0] = 1.0, 1.0
    data = FaceModelData(
        v_template=verts, faces=faces, shapedirs=rng.normal(0, 1e-3, (v, 3, 300)),
        exprdirs=rng.normal(0, 2e-3, (v, 3, 100)), posedirs=np.zeros((36, v * 3)),
        j_regressor=np.full((5, v), 1.0 / v), parents=np.array([-1, 0, 1, 1, 1]), lbs_weights=weights,
        name="synthetic-test", is_demo=True)
    model_path, emb_path = directory / "face.npz", directory / "emb.npz"
    save_face_model_npz(data, model_path)
    bary = np.tile([1.0, 0.0, 0.0], (v, 1))
    save_mediapipe_embedding(LandmarkEmbedding(np.arange(v), bary, np.arange(v)), emb_path)
    return model_path, emb_path


@pytest.fixture(scope="session")
def face_assets(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(face model, embedding): the committed demo model when present, else a synthetic stand-in."""
    demo = DEMO_DIR / "demo_face_model.npz", DEMO_DIR / "demo_mediapipe_embedding.npz"
    if demo[0].exists() and demo[1].exists():
        return demo
    return _synthetic_face_model(tmp_path_factory.mktemp("face"))


@pytest.fixture(scope="session")
def geometry(face_assets: tuple[Path, Path]) -> FaceGeometry:
    return load_geometry(*face_assets)


def _targets(num_tones: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    return (rng.normal(0, 0.6, (num_tones, 50)).astype(np.float32),
            np.stack([np.linspace(0.0, 0.25, num_tones), np.zeros(num_tones), np.zeros(num_tones)], 1))


def write_clip(directory: Path, clip_id: str, split: str | None, n: int, seed: int,
               geometry: FaceGeometry, nan_tail: int = 0, coarse: bool = True,
               moving_camera: bool = False, encoders: bool = True, fps: float = FPS,
               still_mouth: bool = False) -> None:
    """One synthetic clip: audio/<clip_id>.wav + frames/<clip_id>.parquet + its manifest entry.

    still_mouth: the face does not articulate while the audio still speaks (a voice-over): psi and jaw
    are one tone's plus jitter of 1 % of their spread.
    encoders False: a landmarks-only (``--encoders off``) shard: the encoder columns null, the clip beta
    (non-zero, ``LANDMARK_BETA``) only in the metadata ``identity.shape``, the landmarks made with it."""
    rng = np.random.default_rng(seed)
    tones = rng.integers(0, len(TONES_HZ), size=(n + SEGMENT - 1) // SEGMENT).repeat(SEGMENT)[:n]
    t_audio = np.arange(int(round(n / fps * SR))) / SR  # fps: the clip's rate (tones last SEGMENT frames)
    frame_of_sample = np.minimum((t_audio * fps).astype(int), n - 1)
    samples = 0.5 * np.sin(2 * np.pi * np.asarray(TONES_HZ)[tones[frame_of_sample]] * t_audio)
    psi_table, jaw_table = _targets(len(TONES_HZ))
    cols = empty_columns(n)
    cols["clip_id"][:] = clip_id
    cols["timestamp_s"] = np.arange(n) / fps
    cols["face_found"][:] = True
    cols["fit_ok"][:] = True
    cols["num_faces"][:] = 1
    cols["expression"], cols["pose_jaw"] = psi_table[tones], jaw_table[tones].astype(np.float32)
    if still_mouth:
        cols["expression"] = (psi_table[0] + rng.normal(0, 0.006, (n, 50))).astype(np.float32)
        cols["pose_jaw"] = (jaw_table[0] + rng.normal(0, 0.0025, (n, 3)) * [1, 0, 0]).astype(np.float32)
    if coarse:  # E_c's psi (differs from the target on purpose)
        cols["expression_coarse"] = (0.5 * psi_table[tones] + 0.25).astype(np.float32)
    for name in ("shape", "pose_global", "pose_neck", "pose_eye_left", "pose_eye_right", "albedo",
                 "light_sh"):
        cols[name][:] = 0.0
    cols["light_sh"][:, 0] = 1.0
    for name, value in CAMERA.items():
        cols[name][:] = value
    if moving_camera:  # the head turns and slides: yaw 0.15 sin(2 pi t / 1.2 s), x = 0.02 cos(...)
        phase = 2 * np.pi * np.arange(n) / fps / 1.2
        cols["cam_rotation"][:, 1] = 0.15 * np.sin(phase)
        cols["cam_translation"][:, 0] = 0.02 * np.cos(phase)
    cols["cam_weak"][:] = [8.0, 0.0, 0.0]
    cols["cam_weak_full"][:] = [600.0 / 0.6, 128.0, 128.0]
    cols["image_size"][:] = IMAGE
    cols["det_score"][:], cols["landmark_confidence"][:], cols["reprojection_px"][:] = 1.0, 1.0, 0.0
    beta = np.zeros(100, np.float32) if encoders else LANDMARK_BETA
    if not encoders:
        for name in ENCODER_COLUMNS:
            if name in cols:
                cols[name][:] = np.nan
    z = torch.zeros(n, 3)

    def rep(x: Any) -> torch.Tensor:
        t = torch.tensor(x, dtype=torch.float32)
        return t.expand(n, *t.shape)

    with torch.no_grad():
        verts = geometry.vertices(rep(beta), torch.from_numpy(cols["expression"]),
                                  torch.from_numpy(cols["pose_jaw"]), z, z, z)
        px = project(geometry.landmarks(verts), torch.from_numpy(cols["cam_rotation"]),
                     torch.from_numpy(cols["cam_translation"]), rep(CAMERA["focal_px"]),
                     rep(CAMERA["principal_point_px"])).numpy()
    lm = np.full((n, 478, 2), 128.0, np.float32)
    lm[:, geometry.embedding.landmark_ids] = px
    cols["landmarks_px"] = lm
    cols["det_box_xyxy"] = np.concatenate([lm.min(1), lm.max(1)], 1)
    if nan_tail:
        cols["face_found"][-nan_tail:], cols["fit_ok"][-nan_tail:] = False, False
        for name, value in cols.items():
            if value.dtype.kind == "f" and name != "timestamp_s":
                value[-nan_tail:] = np.nan
    layout = ShardLayout.for_writing(directory)
    wav = layout.wav(clip_id)
    atomic_write_bytes(wav, wav_bytes(samples, SR))
    meta = {"clip_id": clip_id, "hdtf3d_version": "test", "source": {"kind": "synthetic"}, "fps": fps,
            "width": IMAGE[0], "height": IMAGE[1], "num_frames": n, "assets": {}, "demo_assets": True,
            "config_hash": "test", "encoders": "on" if encoders else "off",
            "identity": {"shape": [float(b) for b in beta], **({} if encoders else {"albedo": None})},
            "audio": {"present": True, "file": wav.name, "sample_rate": SR, "num_samples": len(samples)}}
    shard = layout.shard(clip_id)
    with ShardWriter(shard, meta) as writer:
        writer.write_batch(cols)
    update_manifest(directory, {clip_id: manifest_entry(shard, wav, split)})


@pytest.fixture(scope="session")
def shard_dir(tmp_path_factory: pytest.TempPathFactory, geometry: FaceGeometry) -> Path:
    """Four clips: three training clips of speakers spkA/spkB (one with a null split), one test clip."""
    d = tmp_path_factory.mktemp("shards")
    for seed, (clip_id, split) in enumerate(CLIPS.items()):
        write_clip(d, clip_id, split, n=40, seed=seed, geometry=geometry, nan_tail=4 if seed == 1 else 0)
    return d


@pytest.fixture(scope="session")
def trained_run(shard_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run directory after 250 stage-1 steps of the tiny network on ``shard_dir``."""
    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("run")
    config = TrainConfig(steps=250, batch_size=8, lr=2e-3, data=DATA, checkpoint_every=1000)
    train(shard_dir, run, config, TINY)
    return run
