"""End to end: `hdtf3d track` never publishes an animal face as a confident human face, a real photo of a
person stays tracked, and doubtful or rejected faces carry their reason into the shard (issue 23).

The animal photos are not committed (their licences do not allow it): put them in the folder named by
``HDTF3D_ANIMAL_MEDIA`` or ``../shared/media/animals/`` (``scripts/animal_faces.py`` copies the ones
docs/in-the-wild.md was measured on out of two public repositories); without them those tests skip.
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from hdtf3d.assets.registry import resolve_assets
from hdtf3d.cli import main
from hdtf3d.errors import NoFaceError
from hdtf3d.perception import PerceptionConfig, PlausibilityConfig
from hdtf3d.perception.plausibility import REASON_DOUBTFUL, REASON_PRESENCE, REASONS
from hdtf3d.shards.layout import ShardLayout
from hdtf3d.shards.reader import read_shard
from hdtf3d.shards.validate import validate_dir
from pipelines.track import ClipSpec, TrackConfig, TrackResult, track_clip, used_assets
from tests.conftest import DEMO_CLIP, SHARED_MEDIA, shared_media

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


def _animal_dir() -> Path:
    return Path(os.environ.get("HDTF3D_ANIMAL_MEDIA", SHARED_MEDIA / "animals"))


def _animal_images() -> list[Path]:
    folder = _animal_dir()
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.glob("*") if p.suffix.lower() in IMAGE_SUFFIXES)


def _track(media: Path, out: Path) -> tuple[int, str]:
    res = CliRunner().invoke(main, ["track", str(media), "-o", str(out)])
    return res.exit_code, res.output


def _assert_no_confident_face(out: Path, code: int, output: str) -> int:
    """Exit 4 (no face: none detected, or every face rejected, then with the reason) or published shards in
    which no frame is a confident human face; returns the number of rows published."""
    if code == 4:
        assert "no face tracked" in output, output
        assert not (out / "frames").exists() or not list((out / "frames").glob("*.parquet"))
        return 0
    assert code == 0, output
    assert validate_dir(out).ok
    rows = 0
    for path in sorted((out / "frames").glob("*.parquet")):
        shard = read_shard(path)
        found, low = shard.array("face_found"), shard.array("low_confidence")
        reasons = np.asarray(shard.array("implausible_reason"), object)
        assert not (found & ~low).any(), (path.name, shard.array("presence_logit"))
        assert all(r in REASONS for r in reasons[found]), reasons
        counts = shard.metadata["stats"]["plausibility"]["low_confidence"]
        assert sum(counts.values()) == int((found & (reasons != "")).sum())
        rows += len(found)
    return rows


@pytest.mark.parametrize("image", _animal_images(), ids=lambda p: p.name)
def test_animal_photo_is_never_a_confident_human_face(image: Path, tmp_path: Path) -> None:
    code, output = _track(image, tmp_path / "out")
    _assert_no_confident_face(tmp_path / "out", code, output)


def _pan_video(image: Path, path: Path, frames: int = 12) -> None:
    """A short 25 fps video from one photo: a slow zoom and pan (each frame a similarity warp)."""
    with av.open(str(image)) as src:
        rgb = next(src.decode(video=0)).to_ndarray(format="rgb24")
    h, w = rgb.shape[:2]
    size = (w // 2 * 2, h // 2 * 2)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=25)
        stream.width, stream.height, stream.pix_fmt = size[0], size[1], "yuv420p"
        stream.time_base = Fraction(1, 25)
        for k in range(frames):
            m = cv2.getRotationMatrix2D((w / 2, h / 2), 1.5 * np.sin(k / 3), 1.0 + 0.01 * k)
            m[0, 2] += 2.0 * k
            frame = cv2.warpAffine(rgb, m, (w, h), borderMode=cv2.BORDER_REFLECT)[: size[1], : size[0]]
            pixels = np.ascontiguousarray(frame, dtype=np.uint8)
            container.mux(stream.encode(av.VideoFrame.from_ndarray(pixels, "rgb24")))
        container.mux(stream.encode())


def test_animal_video_is_never_a_confident_human_face(tmp_path: Path) -> None:
    images = _animal_images()
    if not images:
        pytest.skip(f"no animal photos in {_animal_dir()} (optional test media)")
    video = tmp_path / "animal_pan.mp4"
    _pan_video(images[0], video)
    code, output = _track(video, tmp_path / "out")
    _assert_no_confident_face(tmp_path / "out", code, output)


def test_photo_of_a_person_stays_tracked(tmp_path: Path) -> None:
    code, output = _track(shared_media("lp_s12_einstein_bw.jpg"), tmp_path / "out")
    assert code == 0, output
    shard = read_shard(tmp_path / "out" / "frames" / "lp_s12_einstein_bw.parquet")
    assert shard.array("face_found").all() and not shard.array("low_confidence").any()
    assert list(shard.array("implausible_reason")) == [""]
    assert float(shard.array("presence_logit")[0]) > 16.0
    assert shard.metadata["stats"]["plausibility"] == {"rejected": {}, "low_confidence": {}}


def _track_demo(out: Path, plausibility: PlausibilityConfig) -> TrackResult:
    """The committed demo clip's first second (25 frames), landmarks only, under ``plausibility``."""
    config = TrackConfig(encoders=False, perception=PerceptionConfig(plausibility=plausibility))
    ShardLayout.for_writing(out)
    spec = ClipSpec(DEMO_CLIP.stem, DEMO_CLIP, 0.0, 1.0)
    return track_clip(spec, out, config, used_assets(config, resolve_assets(None)))


def test_doubtful_and_rejected_faces_end_to_end(tmp_path: Path) -> None:
    """Known answers on the committed real clip (its face's logit is about 20-25): a confidence bar above
    it keeps every face but flags every row with the reason, counted in the footer; a rejection bar above
    it loses every face and the error says why; the defaults leave it confident."""
    plain = read_shard(_track_demo(tmp_path / "plain", PlausibilityConfig()).shard_path)
    assert plain.array("face_found").all() and not plain.array("low_confidence").any()
    assert (plain.array("presence_logit") > PlausibilityConfig().confident_presence_logit).all()
    assert plain.metadata["stats"]["plausibility"] == {"rejected": {}, "low_confidence": {}}
    wary_config = PlausibilityConfig(confident_presence_logit=1e3)
    wary = read_shard(_track_demo(tmp_path / "wary", wary_config).shard_path)
    n = wary.num_frames
    assert n == 25 and wary.array("face_found").all() and wary.array("low_confidence").all()
    assert list(wary.array("implausible_reason")) == [REASON_DOUBTFUL] * n
    assert wary.metadata["stats"]["plausibility"] == {"rejected": {}, "low_confidence": {REASON_DOUBTFUL: n}}
    np.testing.assert_array_equal(wary.array("landmarks_px"), plain.array("landmarks_px"))
    with pytest.raises(NoFaceError, match=f"25 frame\\(s\\) rejected .*{REASON_PRESENCE}: 25"):
        _track_demo(tmp_path / "strict", PlausibilityConfig(min_presence_logit=1e3))
