"""Fetch MediaPipe's face models from the ``mediapipe==0.10.21`` wheel (Apache-2.0), reproducibly.

``pip download`` the wheel (no dependencies) into a temporary folder and extract the four tflite
models plus the licence. ``canonical_face_model.obj`` is not in the wheel: it is committed from
MediaPipe's source repository (``mediapipe/modules/face_geometry/data/canonical_face_model.obj``).
Runs only from ``hdtf3d assets build-demo``; nothing downloads at pipeline run time.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from hdtf3d.errors import AssetError

MEDIAPIPE_VERSION = "0.10.21"
MAX_MEMBER_BYTES = 64 << 20  #: the models are 0.2-3 MB; a member declaring more is refused unread
#: wheel member -> file name in the assets folder
WHEEL_MEMBERS = {
    "mediapipe/modules/face_detection/face_detection_short_range.tflite": "face_detection_short_range.tflite",
    "mediapipe/modules/face_detection/face_detection_full_range_sparse.tflite": (
        "face_detection_full_range_sparse.tflite"
    ),
    "mediapipe/modules/face_landmark/face_landmark.tflite": "face_landmark.tflite",
    "mediapipe/modules/iris_landmark/iris_landmark.tflite": "iris_landmark.tflite",
    f"mediapipe-{MEDIAPIPE_VERSION}.dist-info/LICENSE": "LICENSE",
}


def download_wheel(dest: Path, version: str = MEDIAPIPE_VERSION) -> Path:
    """``pip download mediapipe==<version> --no-deps`` into ``dest``; returns the wheel path."""
    cmd = [sys.executable, "-m", "pip", "download", f"mediapipe=={version}", "--no-deps",
           "--only-binary=:all:", "-d", str(dest), "-q"]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True)
    wheels = sorted(Path(dest).glob(f"mediapipe-{version}-*.whl"))
    if result.returncode != 0 or not wheels:
        tail = (result.stderr or result.stdout).strip().splitlines()[-1:] or ["no wheel"]
        raise AssetError(None, f"pip download mediapipe=={version} failed: {tail[0]}")
    return wheels[0]


def extract_models(wheel: Path, out_dir: Path) -> list[Path]:
    """Copy WHEEL_MEMBERS out of ``wheel`` into ``out_dir``; returns the written paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    try:
        with zipfile.ZipFile(wheel) as archive:
            names = set(archive.namelist())
            for member, name in WHEEL_MEMBERS.items():
                if member not in names:
                    raise AssetError(wheel, f"wheel has no {member}")
                size = archive.getinfo(member).file_size  # zipfile inflates no more than this
                if size > MAX_MEMBER_BYTES:
                    raise AssetError(wheel, f"{member} declares {size} bytes (at most {MAX_MEMBER_BYTES})")
                target = out_dir / name
                target.write_bytes(archive.read(member))
                written.append(target)
    except zipfile.BadZipFile as exc:
        raise AssetError(wheel, f"not a wheel ({exc})") from exc
    return written


def fetch_mediapipe_models(out_dir: Path, wheel: Path | None = None) -> list[Path]:
    """Extract the models from ``wheel``, or from a freshly downloaded one when None."""
    if wheel is not None:
        return extract_models(wheel, out_dir)
    with tempfile.TemporaryDirectory(prefix="hdtf3d-mediapipe-") as tmp:
        return extract_models(download_wheel(Path(tmp)), out_dir)
