"""FaceTracker on synthetic negatives and real faces (demo clip always; ../shared/media when present)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from hdtf3d.perception import FaceTracker, PerceptionConfig, PerceptionModels
from hdtf3d.perception.config import DetectorConfig
from hdtf3d.perception.iris import EYES, IRIS_START
from hdtf3d.perception.plausibility import EYE_RING_A, EYE_RING_B, _point_in_polygon
from hdtf3d.types import FaceTrack, FrameBatch
from tests.conftest import shared_media

ReadFrames = Callable[[Path, int], FrameBatch]
REF = Path(__file__).parent / "fixtures" / "mediapipe_ref_demo.npz"


def _batch(images: np.ndarray) -> FrameBatch:
    n = images.shape[0]
    return FrameBatch(images, np.arange(n) / 25.0, np.arange(n, dtype=np.int64))


def assert_human_face(track: FaceTrack, frames: FrameBatch, tracker: FaceTracker) -> None:
    """Every frame found; landmark layout in MediaPipe's convention; landmarks inside the detection."""
    assert track.found.all()
    assert np.isfinite(track.landmarks).all() and np.isfinite(track.landmarks_z).all()
    assert (track.confidence > 0.5).all()
    assert track.num_faces[0] >= 1
    for i in range(len(frames)):
        p = track.landmarks[i].astype(np.float64)
        eye_a, eye_b = p[list(EYES[0][:2])].mean(0), p[list(EYES[1][:2])].mean(0)
        ux = (eye_b - eye_a) / np.linalg.norm(eye_b - eye_a)
        uy = np.array([-ux[1], ux[0]])
        down = (p - 0.5 * (eye_a + eye_b)) @ uy  # (478,) distance below the eye line
        assert 0 < down[1] < down[13] < down[152]  # eyes above nose tip above mouth above chin
        assert down[10] < 0  # forehead above the eyes
        # 33/133 is the subject's right eye, on the image left of a face looking at the camera
        assert eye_a[0] < eye_b[0]
        for start, ring in zip(IRIS_START, (EYE_RING_A, EYE_RING_B), strict=True):
            assert _point_in_polygon(p[start], p[list(ring)])
        # iris contour order: centre, +x, -y, -x, +y in the image
        for start in IRIS_START:
            iris = p[start:start + 5]
            assert iris[1, 0] > iris[0, 0] > iris[3, 0] and iris[2, 1] < iris[0, 1] < iris[4, 1]
    dets = tracker.detect(frames.images[0])
    box = dets.boxes[0]
    margin = 0.1 * (box[2] - box[0])
    p = track.landmarks[0]
    inside = ((p[:, 0] >= box[0] - margin) & (p[:, 0] <= box[2] + margin)
              & (p[:, 1] >= box[1] - margin) & (p[:, 1] <= box[3] + margin))
    assert inside.mean() > 0.9


def test_negatives_give_no_face(models: PerceptionModels) -> None:
    rng = np.random.default_rng(0)
    images = np.stack([
        np.zeros((360, 480, 3), np.uint8),
        np.full((360, 480, 3), 200, np.uint8),
        rng.integers(0, 256, (360, 480, 3), dtype=np.uint8),
        cv2.GaussianBlur(rng.integers(0, 256, (360, 480, 3), dtype=np.uint8), (0, 0), 4),
    ])
    track = FaceTracker(models).run(_batch(images))
    assert not track.found.any()
    assert (track.num_faces == 0).all()
    for arr in (track.boxes_xyxy, track.det_scores, track.landmarks, track.landmarks_z, track.confidence):
        assert np.isnan(arr).all()


def test_demo_clip_tracks_and_matches_mediapipe(
    models: PerceptionModels, demo_clip: Path, read_frames: ReadFrames
) -> None:
    frames = read_frames(demo_clip, 20)
    tracker = FaceTracker(models)
    # two batches: the tracker state carries over
    first = tracker.run(FrameBatch(frames.images[:8], frames.timestamps_s[:8], frames.frame_indices[:8]))
    second = tracker.run(FrameBatch(frames.images[8:], frames.timestamps_s[8:], frames.frame_indices[8:]))
    pairs = zip(first.__dict__.values(), second.__dict__.values(), strict=True)
    track = FaceTrack(*(np.concatenate([a, b]) for a, b in pairs))
    assert (track.num_faces[1:] == -1).all()  # only the first frame ran the detector
    assert_human_face(track, frames, tracker)
    # MediaPipe 0.10.21's own FaceMesh (same model) once both trackers have settled: sub-pixel agreement
    ref = np.load(REF)
    err = np.linalg.norm(track.landmarks[ref["frame_indices"], :468] - ref["mesh_points"], axis=-1)
    assert err.mean() < 0.3 and err.max() < 1.5, (err.mean(), err.max())


def test_detect_every_counts_faces(
    models: PerceptionModels, demo_clip: Path, read_frames: ReadFrames
) -> None:
    frames = read_frames(demo_clip, 7)
    track = FaceTracker(models, PerceptionConfig(detect_every=3)).run(frames)
    np.testing.assert_array_equal(track.num_faces, [1, -1, -1, 1, -1, -1, 1])


@pytest.mark.parametrize("name,count", [("vrt_face4.mp4", 4), ("lp_s18_1280x720.mp4", 4),
                                        ("hdtf_RD_Radio34_000.mp4", 3)])
def test_shared_media_clips(models: PerceptionModels, name: str, count: int, read_frames: ReadFrames) -> None:
    frames = read_frames(shared_media(name), count)
    tracker = FaceTracker(models)
    assert_human_face(tracker.run(frames), frames, tracker)


def test_shared_media_still_image(models: PerceptionModels) -> None:
    path = shared_media("lp_s12_einstein_bw.jpg")
    bgr = cv2.imread(str(path))
    assert bgr is not None, path
    image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    frames = _batch(image[None])
    tracker = FaceTracker(models)
    assert_human_face(tracker.run(frames), frames, tracker)


def test_upside_down_face_is_tracked_the_right_way_round(
    models: PerceptionModels, read_frames: ReadFrames
) -> None:
    """BlazeFace returns upright keypoints on a face turned 180 deg; the tracker must not lay an upright
    mesh over it: its landmarks are the upright frames' landmarks turned 180 deg (within 2 px at 128 px,
    the size at which the detector gets the roll wrong)."""
    full = read_frames(Path(__file__).parents[2] / "demo" / "hdtf_RD_Radio34_000.mp4", 4)
    small = np.stack([cv2.resize(im, (128, 128), interpolation=cv2.INTER_AREA) for im in full.images])
    frames = FrameBatch(small, full.timestamps_s, full.frame_indices)
    h, w = frames.images.shape[1:3]
    upright = FaceTracker(models).run(frames)
    turned = FrameBatch(np.ascontiguousarray(frames.images[:, ::-1, ::-1]), frames.timestamps_s,
                        frames.frame_indices)
    tracker = FaceTracker(models)
    track = tracker.run(turned)
    assert track.found.all()
    expected = np.array([w, h], np.float32) - upright.landmarks[:, :468]
    err = np.linalg.norm(track.landmarks[:, :468] - expected, axis=-1)
    assert np.median(err) < 2.0, np.median(err)
    no_turn = FaceTracker(models, PerceptionConfig(detector=DetectorConfig(upside_down=False))).run(turned)
    mouth_up = no_turn.landmarks[0, 13, 1] > no_turn.landmarks[0, 1, 1]  # mouth below the nose in the image
    assert mouth_up  # without the 180 deg search the mesh is upright: the failure this guards against
