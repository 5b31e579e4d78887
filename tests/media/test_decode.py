"""Streaming decode: timestamps (CFR/VFR), rotation, trimming, errors, real clips."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import av
import numpy as np
import pytest

from hdtf3d.errors import MediaError
from hdtf3d.media.decode import (
    DecodeConfig,
    DecodeStats,
    TruncatedMediaError,
    iter_frame_batches,
    probe_video,
)
from hdtf3d.media.orientation import Orientation, orient_images, orient_into, orientation_from_display_matrix
from tests.conftest import shared_media


def decode_all(path: Path, **kwargs: object) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """(N,H,W,3) images, (N,) timestamps, (N,) indices, batch lengths."""
    batches = list(iter_frame_batches(path, **kwargs))  # type: ignore[arg-type]
    return (np.concatenate([b.images for b in batches]), np.concatenate([b.timestamps_s for b in batches]),
            np.concatenate([b.frame_indices for b in batches]), [len(b) for b in batches])


def grey_index(images: np.ndarray) -> np.ndarray:
    """Frame index decoded from the grey level written by synth.level_frame (6·i)."""
    return np.rint(images.reshape(len(images), -1).mean(axis=1) / 6).astype(int)


def test_cfr_timestamps_batches_and_probe(cfr_clip: Path, synth) -> None:
    images, ts, idx, sizes = decode_all(cfr_clip, batch_size=16)
    n = synth.cfr_frames
    assert images.shape == (n, synth.height, synth.width, 3) and images.dtype == np.uint8
    assert sizes == [16, 16, 8]
    np.testing.assert_allclose(ts, np.arange(n) / 25, atol=1e-9)
    np.testing.assert_array_equal(idx, np.arange(n))
    np.testing.assert_array_equal(grey_index(images), np.arange(n))
    info = probe_video(cfr_clip)
    assert (info.width, info.height, info.rotation_deg) == (synth.width, synth.height, 0)
    assert info.fps == pytest.approx(25.0) and info.num_frames == n and info.has_audio
    assert info.duration_s == pytest.approx(n / 25, abs=0.05)


def test_vfr_keeps_exact_timestamps(vfr_clip: Path, synth) -> None:
    images, ts, _, _ = decode_all(vfr_clip, batch_size=5, config=DecodeConfig(thread_type="NONE"))
    np.testing.assert_allclose(ts, np.asarray(synth.vfr_pts_ms) / 1000, atol=1e-9)
    np.testing.assert_array_equal(grey_index(images), np.arange(len(synth.vfr_pts_ms)))


def test_trim_half_open_interval(cfr_clip: Path) -> None:
    # frames at 0.40 .. 0.96 s: [0.4, 1.0) keeps indices 10..24; timestamps count from start_s
    images, ts, idx, _ = decode_all(cfr_clip, batch_size=4, start_s=0.4, end_s=1.0)
    np.testing.assert_array_equal(grey_index(images), np.arange(10, 25))
    np.testing.assert_allclose(ts, np.arange(15) / 25, atol=1e-9)
    np.testing.assert_array_equal(idx, np.arange(15))
    images, ts, _, _ = decode_all(cfr_clip, start_s=0.5)  # 0.5 s lies between frames 12 and 13
    assert grey_index(images)[0] == 13 and ts[0] == pytest.approx(0.02, abs=1e-9)


def test_seek_overshoot_falls_back_to_decoding_from_the_top(make_video, synth, monkeypatch) -> None:
    import hdtf3d.media.decode as decode

    clip = make_video("gop5.mp4", [synth.level_frame(i) for i in range(40)], gop=5)
    real_open = decode.open_media
    seeks: list[int] = []

    class SeekTooFar:
        """Container proxy whose seek lands 0.5 s after the target (a broken index)."""

        def __init__(self, inner) -> None:  # type: ignore[no-untyped-def]
            self.inner = inner

        def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
            return getattr(self.inner, name)

        def seek(self, offset: int, **kwargs):  # type: ignore[no-untyped-def]
            seeks.append(offset)
            tb = self.inner.streams.video[0].time_base
            return self.inner.seek(offset + int(0.5 / tb), **kwargs)

    opened: list[Path] = []

    def open_media(path: Path) -> SeekTooFar:
        opened.append(path)
        return SeekTooFar(real_open(path))

    monkeypatch.setattr(decode, "open_media", open_media)
    images, ts, _, _ = decode_all(clip, start_s=0.4, end_s=0.6)
    assert len(seeks) == 1 and len(opened) == 2  # one (bad) seek, then a plain decode from the top
    np.testing.assert_array_equal(grey_index(images), np.arange(10, 15))
    np.testing.assert_allclose(ts, np.arange(5) / 25, atol=1e-9)


def test_vfr_trim(vfr_clip: Path, synth) -> None:
    _, ts, _, _ = decode_all(vfr_clip, start_s=0.16, end_s=0.52)
    kept = [p for p in synth.vfr_pts_ms if 160 <= p < 520]
    np.testing.assert_allclose(ts, (np.asarray(kept) - 160) / 1000, atol=1e-9)


@pytest.mark.parametrize("rotation", [90, 180, 270, -90])
def test_rotation_metadata_applied(make_video, synth, rotation: int) -> None:
    path = make_video(f"rot{rotation}.mp4", [synth.pattern_frame()] * 3, rotation=rotation)
    expected = np.rot90(synth.pattern_frame(), k=rotation // 90)  # display = stored turned CCW
    info = probe_video(path)
    assert info.rotation_deg == rotation % 360
    assert (info.height, info.width) == expected.shape[:2]
    images, _, _, _ = decode_all(path)
    assert images.shape[1:] == expected.shape
    assert np.abs(images.astype(int) - expected).mean() < 4.0


def test_mirror_metadata_applied(make_video, synth) -> None:
    path = make_video("hflip.mp4", [synth.pattern_frame()] * 2, hflip=True)
    images, _, _, _ = decode_all(path)
    assert np.abs(images[0].astype(int) - synth.pattern_frame()[:, ::-1]).mean() < 4.0


@pytest.mark.parametrize("transpose", [False, True])
@pytest.mark.parametrize("flip_rows", [False, True])
@pytest.mark.parametrize("flip_cols", [False, True])
def test_orient_into_matches_numpy(transpose: bool, flip_rows: bool, flip_cols: bool) -> None:
    o = Orientation(transpose=transpose, flip_rows=flip_rows, flip_cols=flip_cols)
    padded = np.random.default_rng(0).integers(0, 256, (5, 9, 3), dtype=np.uint8)
    image = padded[:, :7]  # non-contiguous rows, like a decoder plane with line padding
    expected = orient_images(image[None], o)[0]
    out = np.empty_like(expected)
    orient_into(image, o, out)
    np.testing.assert_array_equal(out, expected)


def test_display_matrix_parsing() -> None:
    q = 65536
    assert orientation_from_display_matrix(None) == Orientation()
    ccw90 = np.array([0, -q, 0, q, 0, 0, 0, 0, 1 << 30])
    assert orientation_from_display_matrix(ccw90) == Orientation(transpose=True, flip_rows=True)
    c, s = int(q * np.cos(0.5)), int(q * np.sin(0.5))
    assert orientation_from_display_matrix(np.array([c, -s, 0, s, c, 0, 0, 0, 1 << 30])) is None


@pytest.mark.parametrize(
    ("name", "content", "reason"),
    [("empty.mp4", b"", "empty"), ("text.mp4", b"not a video\n" * 50, "cannot open")],
)
def test_unreadable_inputs(tmp_path: Path, name: str, content: bytes, reason: str) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    for call in (lambda: probe_video(path), lambda: list(iter_frame_batches(path))):
        with pytest.raises(MediaError, match=reason) as err:
            call()
        assert str(path) in str(err.value) and "\n" not in str(err.value)
        assert not isinstance(err.value, TruncatedMediaError)


def test_missing_file_and_no_video_stream(tmp_path: Path, make_audio, synth) -> None:
    with pytest.raises(MediaError, match="does not exist"):
        probe_video(tmp_path / "nope.mp4")
    wav = make_audio("only_audio.wav", synth.sine(16000, 0.2)[None], 16000, "pcm_s16le", "s16")
    with pytest.raises(MediaError, match="no video stream"):
        list(iter_frame_batches(wav))


def test_header_cut_off_is_media_error(tmp_path: Path, cfr_clip: Path) -> None:
    data = cfr_clip.read_bytes()  # moov atom at the end: the first half has no header
    cut = tmp_path / "no_header.mp4"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(MediaError, match="cannot open"):
        list(iter_frame_batches(cut))


def test_truncated_file_yields_then_raises(tmp_path: Path, make_video, synth) -> None:
    rng = np.random.default_rng(0)
    noise = [rng.integers(0, 256, (synth.height, synth.width, 3), dtype=np.uint8) for _ in range(50)]
    data = make_video("noise_faststart.mp4", noise, faststart=True).read_bytes()
    cut = tmp_path / "truncated.mp4"
    cut.write_bytes(data[: len(data) // 2])
    got = 0
    with pytest.raises(TruncatedMediaError) as err:
        for batch in iter_frame_batches(cut, batch_size=8):
            got += len(batch)
    assert 0 < got < 50 and err.value.frames_decoded == got
    assert str(cut) in str(err.value)


def test_empty_interval_and_bad_batch(cfr_clip: Path) -> None:
    with pytest.raises(MediaError, match="no video frames"):
        list(iter_frame_batches(cfr_clip, start_s=5.0))
    with pytest.raises(MediaError, match="empty interval"):
        list(iter_frame_batches(cfr_clip, start_s=1.0, end_s=0.5))
    with pytest.raises(ValueError):
        list(iter_frame_batches(cfr_clip, batch_size=0))


def test_demo_clip() -> None:
    path = shared_media("hdtf_RD_Radio34_000.mp4")
    info = probe_video(path)
    assert (info.width, info.height, info.num_frames, info.fps) == (512, 512, 200, 25.0)
    count, last_ts = 0, []
    for batch in iter_frame_batches(path, batch_size=32):
        assert batch.images.shape[1:] == (512, 512, 3)
        np.testing.assert_allclose(batch.timestamps_s, batch.frame_indices / 25, atol=1e-9)
        count += len(batch)
        last_ts.append(batch.timestamps_s[-1])
    assert count == 200 and last_ts[-1] == pytest.approx(7.96)


def test_720p_clip_probe_and_trim() -> None:
    path = shared_media("lp_s18_1280x720.mp4")
    info = probe_video(path)
    assert (info.width, info.height, info.num_frames) == (1280, 720, 282)
    images, ts, _, _ = decode_all(path, start_s=4.0, end_s=4.5)  # seeks past the start
    assert images.shape == (15, 720, 1280, 3)
    np.testing.assert_allclose(ts, np.arange(15) / 30, atol=1e-6)


@pytest.mark.parametrize(("color_range", "expected"), [(1, 28.0), (2, 40.0)])
def test_colour_range_respected(tmp_path: Path, color_range: int, expected: float) -> None:
    """Luma 40 means RGB 40 in full (JPEG) range but (40 - 16) * 255 / 219 = 28 in limited range."""
    import av

    if "libx264" not in av.codecs_available:
        pytest.skip("libx264 encoder not in this PyAV build")
    path = tmp_path / f"range{color_range}.mp4"
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=25)
        assert isinstance(stream, av.video.stream.VideoStream)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        stream.codec_context.color_range = color_range
        planes = np.full((72, 64), 40, np.uint8)
        planes[48:] = 128  # neutral chroma
        for _ in range(2):
            frame = av.VideoFrame.from_ndarray(planes, format="yuv420p")
            frame.color_range = color_range
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    images, _, _, _ = decode_all(path)
    assert images.mean() == pytest.approx(expected, abs=1.5)


def _corrupt_packet(path: Path, index: int) -> Path:
    """Copy of ``path`` whose video packet ``index`` has its payload (after 8 bytes) overwritten with 0xff."""
    with av.open(str(path)) as c:
        where = [(p.pos, p.size) for p in c.demux(video=0) if p.size]
    data = bytearray(path.read_bytes())
    pos, size = where[index]
    data[pos + 8 : pos + size] = b"\xff" * (size - 8)
    bad = path.with_name(f"bad_{index}_{path.name}")
    bad.write_bytes(bytes(data))
    return bad


def test_corrupt_packet_mid_file_is_skipped(make_video) -> None:
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(30)]
    bad = _corrupt_packet(make_video("noisy.mp4", frames), 15)
    stats = DecodeStats()
    n = sum(len(b) for b in iter_frame_batches(bad, batch_size=8, stats=stats))
    assert stats.skipped_packets == 1 and stats.first_error
    assert 27 <= n <= 29  # the bad packet's frame (and at most one that references it) is missing


def test_png_with_icc_profile_named_mp4_does_not_crash(tmp_path: Path) -> None:
    """PyAV 18 double-frees the ICC profile's side-data metadata when frame.side_data is read (SIGSEGV)."""
    from PIL import Image, ImageCms

    icc = ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes()
    path = tmp_path / "still.mp4"
    Image.fromarray(np.zeros((16, 24, 3), np.uint8)).save(path, format="PNG", icc_profile=icc)
    code = (
        "import sys; from hdtf3d.media.decode import iter_frame_batches, probe_video; "
        "i = probe_video(sys.argv[1]); n = sum(len(b) for b in iter_frame_batches(sys.argv[1])); "
        "print(i.width, i.height, n)"
    )
    run = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["24", "16", "1"]
