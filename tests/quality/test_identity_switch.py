"""Identity switches (hdtf3d.quality.identity_switch): a synthetic person handing over to another under a
moving head is found at its frame; one person turning the head fast, or nodding, is not a switch."""

from __future__ import annotations

import numpy as np
import pytest

from hdtf3d.quality.identity_switch import (
    CANONICAL,
    RIGID,
    IdentitySwitchConfig,
    find_identity_switches,
    geometry_descriptor,
)


def _rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return rz @ rx @ ry


def _person(seed: int) -> np.ndarray:
    """A face: the canonical rigid points with its own proportions (0.35 cm per coordinate)."""
    return CANONICAL + np.random.default_rng(seed).normal(0.0, 0.35, CANONICAL.shape)


def _frames(faces: list[np.ndarray], yaw_deg: np.ndarray, pitch_deg: np.ndarray, seed: int = 0) -> np.ndarray:
    """Perspective projections (focal 1000 px, 60 cm away) of ``faces[i]`` under the given poses, with
    0.4 px landmark noise; -> (N, 478, 2) (points outside RIGID are a fixed finite filler)."""
    rng = np.random.default_rng(seed)
    n = len(faces)
    out = np.zeros((n, 478, 2))
    for i in range(n):
        rot = _rotation(np.radians(yaw_deg[i]), np.radians(pitch_deg[i]), np.radians(3 * np.sin(i / 9)))
        cam = faces[i] @ rot.T * np.array([1, -1, -1]) + np.array([2.0 * np.sin(i / 20), 0.0, 60.0])
        uv = 1000.0 * cam[:, :2] / cam[:, 2:] + np.array([640.0, 360.0])
        out[i, list(RIGID)] = uv + rng.normal(0.0, 0.4, uv.shape)
    return out


@pytest.mark.parametrize("at", [40, 80, 115])
def test_a_switch_between_two_people_is_found_at_its_frame(at: int) -> None:
    n = 160
    t = np.arange(n)
    yaw, pitch = 15 * np.sin(t / 14), 6 * np.sin(t / 23)  # the head keeps moving across the switch
    a, b = _person(1), _person(2)
    lm = _frames([a if i < at else b for i in range(n)], yaw, pitch)
    found = find_identity_switches(lm, np.ones(n, bool))
    assert [s.frame for s in found] == [at]
    assert found[0].score >= IdentitySwitchConfig().min_score


def test_one_person_turning_fast_or_nodding_is_no_switch() -> None:
    n = 200
    t = np.arange(n)
    yaw = np.clip((t - 100) * 5.0, -30, 30)  # -30 deg to +30 deg in 12 frames
    pitch = 12 * np.sin(t / 6)  # nodding
    lm = _frames([_person(3)] * n, yaw, pitch, seed=1)
    assert find_identity_switches(lm, np.ones(n, bool)) == []


def test_frames_without_a_face_are_skipped_and_indices_stay_the_callers() -> None:
    n = 120
    t = np.arange(n)
    lm = _frames([_person(4) if i < 70 else _person(5) for i in range(n)], 10 * np.sin(t / 11), 0 * t)
    face = np.ones(n, bool)
    face[50:70] = False  # the hand-over happens while no face is seen
    lm[~face] = np.nan
    assert [s.frame for s in find_identity_switches(lm, face)] == [70]
    assert find_identity_switches(lm, face, IdentitySwitchConfig(enabled=False)) == []


def test_descriptor_ignores_scale_and_position() -> None:
    lm = _frames([_person(6)] * 3, np.zeros(3), np.zeros(3))
    moved = lm * 0.5 + 100.0
    d1, p1 = geometry_descriptor(lm)
    d2, p2 = geometry_descriptor(moved)
    np.testing.assert_allclose(d1, d2, atol=1e-9)
    np.testing.assert_allclose(p1, p2, atol=1e-9)
