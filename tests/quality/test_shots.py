"""Shot boundaries (hdtf3d.quality.shots): cuts found on synthetic and real concatenations, none inside a
continuous shot (camera shake, lighting drift, a moving face)."""

from __future__ import annotations

import numpy as np
import pytest

from hdtf3d.quality.shots import SIGNATURE_SIZE, CutWatch, ShotConfig, find_cuts, frame_signature


def _scene(seed: int, n: int, size: int = 96, drift: float = 0.0) -> np.ndarray:
    """n frames of one 'scene': a random blocky picture, shaken by a pixel or two and slowly brightened
    by ``drift`` per frame, with sensor noise. Returns (n, size, size, 3) uint8."""
    rng = np.random.default_rng(seed)
    base = np.kron(rng.integers(0, 256, (12, 12, 3)), np.ones((size // 12, size // 12, 1)))
    frames = []
    for i in range(n):
        dy, dx = rng.integers(-2, 3, 2)
        img = np.roll(base, (int(dy), int(dx)), axis=(0, 1)) * (1.0 + drift * i)
        frames.append(np.clip(img + rng.normal(0, 4, img.shape), 0, 255))
    return np.stack(frames).astype(np.uint8)


def _faces(n: int, centre: tuple[float, float] = (48.0, 48.0), width: float = 30.0
           ) -> tuple[np.ndarray, np.ndarray]:
    """n frames of a still face (478 points) at ``centre``, ``width`` px wide."""
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 0.5, (478, 2)) * width
    lm = np.tile(pts + np.asarray(centre), (n, 1, 1)) + rng.normal(0, 0.2, (n, 478, 2))
    return lm, np.ones(n, bool)


def test_signature_shape_and_ranges() -> None:
    sig = frame_signature(_scene(0, 3))
    assert sig.shape == (3, SIGNATURE_SIZE) and sig.dtype == np.float32
    np.testing.assert_allclose(sig[:, :64].sum(axis=1), 1.0, rtol=1e-6)
    assert (sig[:, 64:] >= 0).all() and (sig[:, 64:] <= 1).all()


@pytest.mark.parametrize("cut_at", [1, 17, 40])
def test_a_hard_cut_is_found_at_its_frame(cut_at: int) -> None:
    frames = np.concatenate([_scene(1, cut_at), _scene(2, 60 - cut_at)])
    lm, ff = _faces(60)
    shots = find_cuts(frame_signature(frames), lm, ff)
    assert shots.cuts == (cut_at,)
    assert shots.shot_index.tolist() == [0] * cut_at + [1] * (60 - cut_at)
    assert shots.bounds() == [(0, cut_at), (cut_at, 60)]


def test_no_cut_inside_one_shaky_drifting_shot() -> None:
    frames = _scene(3, 80, drift=0.004)
    lm, ff = _faces(80)
    lm += np.linspace(0, 20, 80)[:, None, None]  # the face walks across the frame
    assert find_cuts(frame_signature(frames), lm, ff).cuts == ()


def test_same_scene_but_the_face_jumps_is_a_cut() -> None:
    """Same studio, another camera: colours alike, the face elsewhere and larger."""
    rng = np.random.default_rng(4)
    frames = _scene(5, 50)
    frames[25:] = np.clip(frames[25:].astype(int) + rng.integers(-20, 21, frames[25:].shape), 0, 255)
    lm1, _ = _faces(25, (30.0, 40.0), 20.0)
    lm2, _ = _faces(25, (60.0, 50.0), 34.0)
    shots = find_cuts(frame_signature(frames), np.concatenate([lm1, lm2]), np.ones(50, bool))
    assert shots.cuts == (25,)


def test_missing_faces_do_not_make_cuts() -> None:
    frames = _scene(6, 40)
    lm, ff = _faces(40)
    lm[10:20], ff[10:20] = np.nan, False
    assert find_cuts(frame_signature(frames), lm, ff, ShotConfig()).cuts == ()


@pytest.mark.slow
def test_two_real_clips_concatenated_cut_within_one_frame() -> None:
    """The committed HDTF demo clip followed by another real speaker: the cut is found at its frame."""
    import av

    from tests.conftest import DEMO_CLIP, shared_media

    other = shared_media("vrt_face4.mp4")

    def first(path: object, n: int) -> np.ndarray:
        with av.open(str(path)) as cont:
            out = []
            for frame in cont.decode(video=0):
                out.append(frame.to_ndarray(format="rgb24"))
                if len(out) == n:
                    break
        return np.stack(out)

    a, b = first(DEMO_CLIP, 40), first(other, 40)
    sig = np.concatenate([frame_signature(a), frame_signature(b)])
    lm, ff = _faces(80, (256.0, 256.0), 200.0)  # faces held still: only the image decides
    assert find_cuts(sig, lm, ff).cuts == (40,)
    assert find_cuts(frame_signature(a), lm[:40], ff[:40]).cuts == ()


def test_cut_watch_guesses_the_cut_frame_across_batches_and_nothing_in_one_shot() -> None:
    """The frame loop's causal guess: batches of 16, the cut at frame 30 (inside the second batch)."""
    sig = frame_signature(np.concatenate([_scene(1, 30), _scene(2, 30)]))
    watch = CutWatch()
    assert [s + i for s in range(0, 60, 16) for i in watch.update(sig[s : s + 16])] == [30]
    calm = CutWatch()
    steady = frame_signature(_scene(3, 80, drift=0.004))
    assert [i for s in range(0, 80, 16) for i in calm.update(steady[s : s + 16])] == []
