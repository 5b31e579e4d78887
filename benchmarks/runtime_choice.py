"""Perception runtime choice: LiteRT on the original tflite files vs onnxruntime on converted ONNX.

Not part of ``make bench``: the ONNX files need a one-off conversion environment with TensorFlow
(``pip install tensorflow-cpu tf2onnx``; ``python -m tf2onnx.convert --tflite M.tflite --output
M.onnx --opset 17`` for ``face_landmark`` and ``iris_landmark``). Then::

    python -m benchmarks.runtime_choice ONNX_DIR

prints ms per call for both runtimes at 1 and 2 threads on real inputs (a face-mesh ROI and an eye
crop from the demo clip) and the largest output difference between them.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from hdtf3d.perception.runtime import TfliteModel

MODELS = ("face_landmark", "iris_landmark")
BUNDLED = Path(__file__).resolve().parents[1] / "hdtf3d" / "assets" / "demo" / "mediapipe"
REPEATS = 200


def _inputs(shape: tuple[int, ...]) -> np.ndarray:
    """A real image patch from the demo clip, resized to the model input, in [0, 1]."""
    import av
    import cv2

    clip = Path(__file__).resolve().parents[1] / "demo" / "hdtf_RD_Radio34_000.mp4"
    with av.open(str(clip)) as c:
        frame = next(c.decode(video=0)).to_ndarray(format="rgb24")
    h, w = shape[1], shape[2]
    patch = frame[100:400, 110:410] if h > 100 else frame[200:260, 170:230]  # face / an eye region
    return cv2.resize(patch, (w, h)).astype(np.float32)[None] / 255.0


def _time(fn: object, x: np.ndarray) -> float:
    call = fn  # type: ignore[assignment]
    for _ in range(10):
        call(x)  # type: ignore[operator]
    t0 = time.perf_counter()
    for _ in range(REPEATS):
        call(x)  # type: ignore[operator]
    return (time.perf_counter() - t0) / REPEATS * 1000.0


def main(onnx_dir: Path) -> None:
    import onnxruntime as ort

    print("| model | threads | LiteRT ms | onnxruntime ms | ORT / LiteRT | max abs diff |")
    print("|---|---|---|---|---|---|")
    for name in MODELS:
        for threads in (1, 2):
            lite = TfliteModel(BUNDLED / f"{name}.tflite", num_threads=threads)
            x = _inputs(lite.input_shape)
            opts = ort.SessionOptions()
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
            sess = ort.InferenceSession(
                str(onnx_dir / f"{name}.onnx"), opts, providers=["CPUExecutionProvider"]
            )
            inp = sess.get_inputs()[0].name
            t_lite = _time(lite.run, x)
            t_ort = _time(lambda a, s=sess, i=inp: s.run(None, {i: a}), x)
            ref = [o.ravel() for o in lite.run(x)]
            got = sorted((o.ravel() for o in sess.run(None, {inp: x})), key=lambda o: o.size)
            diff = max(
                float(np.abs(r - g).max())
                for r, g in zip(sorted(ref, key=lambda o: o.size), got, strict=True)
            )
            print(f"| {name} | {threads} | {t_lite:.2f} | {t_ort:.2f} | {t_ort / t_lite:.2f} | {diff:.2e} |")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(Path(sys.argv[1]))
