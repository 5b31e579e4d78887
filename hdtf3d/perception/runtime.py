"""Inference runtime for MediaPipe's tflite models (LiteRT), behind a tiny interface.

``TfliteModel`` is the only place that touches the runtime: swapping in another one (onnxruntime on
converted models, say) means writing a class with the same ``input_shape`` / ``output_shapes`` /
``run``.  LiteRT was chosen because it runs the original files (sparse full-range detector included)
about 3x faster than onnxruntime on the converted ones for these small models.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from hdtf3d import threads
from hdtf3d.errors import AssetError

#: native log lines LiteRT prints on every interpreter it creates: kept out of the output
NATIVE_NOISE = ("Created TensorFlow Lite XNNPACK delegate",)


@contextlib.contextmanager
def filtered_native_stderr(drop: tuple[str, ...] = NATIVE_NOISE) -> Iterator[None]:
    """Capture what native code writes to fd 2 inside the block and re-emit it minus lines containing
    ``drop`` (nothing else is lost: a real error message still reaches stderr)."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            for line in tmp.read().decode(errors="replace").splitlines():
                if line.strip() and not any(d in line for d in drop):
                    print(line, file=sys.stderr)


class TfliteModel:
    """One tflite model with a single float32 NHWC input, run with batch 1.

    path: the ``.tflite`` file.
    num_threads: intra-op threads (default: ``hdtf3d.threads.current().intra_op``).
    """

    def __init__(self, path: Path, num_threads: int | None = None) -> None:
        from ai_edge_litert.interpreter import Interpreter

        self.path = Path(path)
        if not self.path.is_file():
            raise AssetError(self.path, "model file not found")
        threads_n = num_threads if num_threads is not None else threads.current().intra_op
        try:
            with filtered_native_stderr():
                self._interp = Interpreter(model_path=str(self.path), num_threads=threads_n)
                self._interp.allocate_tensors()
        except (ValueError, RuntimeError) as exc:
            raise AssetError(self.path, f"not a loadable tflite model ({exc})") from exc
        inputs = self._interp.get_input_details()
        if len(inputs) != 1 or inputs[0]["dtype"] != np.float32:
            raise AssetError(self.path, "expected exactly one float32 input tensor")
        self._input_index = int(inputs[0]["index"])
        self.input_shape: tuple[int, ...] = tuple(int(s) for s in inputs[0]["shape"])
        outputs = self._interp.get_output_details()
        self._output_indices = [int(o["index"]) for o in outputs]
        self.output_shapes: list[tuple[int, ...]] = [tuple(int(s) for s in o["shape"]) for o in outputs]

    @property
    def input_hw(self) -> tuple[int, int]:
        """(height, width) of the input image tensor."""
        return int(self.input_shape[1]), int(self.input_shape[2])

    def run(self, tensor: np.ndarray) -> list[np.ndarray]:
        """Run on one input ``(1, H, W, 3)`` float32; returns the outputs flattened to ``(size,)``.

        Outputs come in the model's declared order (see ``output_shapes``).
        """
        if tuple(tensor.shape) != self.input_shape:
            raise ValueError(f"{self.path.name}: input shape {tensor.shape} != {self.input_shape}")
        self._interp.set_tensor(self._input_index, np.ascontiguousarray(tensor, dtype=np.float32))
        self._interp.invoke()
        return [self._interp.get_tensor(i).reshape(-1).copy() for i in self._output_indices]

    def output_by_size(self, outputs: list[np.ndarray], size: int) -> np.ndarray:
        """The output with ``size`` elements (models name their outputs inconsistently)."""
        matches = [o for o in outputs if o.size == size]
        if len(matches) != 1:
            raise AssetError(self.path, f"expected one output with {size} values, got shapes "
                             f"{self.output_shapes}")
        return matches[0]
