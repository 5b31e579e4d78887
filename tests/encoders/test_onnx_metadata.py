"""An ONNX file's metadata_props read without the onnx package (hdtf3d.encoders.onnx_metadata): the same
map onnx gives, for the demo encoders and for a model written with other fields around it, and one
clear error for a malformed file."""

from __future__ import annotations

from pathlib import Path

import pytest

from hdtf3d.encoders.onnx_metadata import MAX_FIELDS, read_metadata_props

onnx = pytest.importorskip("onnx")
DEMO = Path(__file__).resolve().parents[2] / "hdtf3d" / "assets" / "demo" / "encoders"


def _onnx_map(path: Path) -> dict[str, str]:
    return {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}


def test_the_demo_encoders_read_as_onnx_reads_them() -> None:
    files = sorted(DEMO.glob("*.onnx"))
    if not files:
        pytest.skip("demo encoders not built (make setup)")
    for path in files:
        got = read_metadata_props(path)
        assert got == _onnx_map(path) and got["hdtf3d.demo"] == "true"


def _model(tmp_path: Path, props: dict[str, str]) -> Path:
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 2])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2])
    graph = helper.make_graph([helper.make_node("Relu", ["x"], ["y"])], "g", [x], [y])
    model = helper.make_model(graph, producer_name="test", doc_string="d" * 5000)  # fields around it
    model.model_version = 7  # a varint field
    for k, v in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    path = tmp_path / "m.onnx"
    path.write_bytes(model.SerializeToString())
    return path


def test_a_written_model_with_unicode_and_a_repeated_key(tmp_path: Path) -> None:
    path = _model(tmp_path, {"hdtf3d.note": "DEMO — ψ", "empty": ""})
    with_repeat = path.read_bytes()
    model = onnx.load(str(path))
    entry = model.metadata_props.add()
    entry.key, entry.value = "hdtf3d.note", "later"  # a later duplicate wins, as in onnx's dict
    path.write_bytes(model.SerializeToString())
    assert read_metadata_props(path) == _onnx_map(path) == {"hdtf3d.note": "later", "empty": ""}
    path.write_bytes(with_repeat)
    assert read_metadata_props(path) == {"hdtf3d.note": "DEMO — ψ", "empty": ""}
    no_props = _model(tmp_path, {})
    assert read_metadata_props(no_props) == {}


def test_malformed_files_fail_with_a_reason(tmp_path: Path) -> None:
    good = _model(tmp_path, {"k": "v"}).read_bytes()
    bad = tmp_path / "bad.onnx"
    for data, reason in (
        (good[:-3], "past the end|ends inside"),
        (b"\x0b\x00", "wire type 3"),  # field 1 as a group: not a ModelProto
        (b"\x72\x7f", "past the end"),  # field 14, 127 bytes promised, none there
        (b"\x72\x04\x0a\x02\xff\xfe", "not UTF-8"),  # a key that is not UTF-8
        (b"\x08" + b"\xff" * 11, "64 bits"),
        (b"\x72\x0b\x0a" + b"\xff" * 9 + b"\x01", "ends early"),  # a 2**63-byte key promised in an entry
        (b"\x00\x00", "field number 0"),
        (b"\x08\x00" * (MAX_FIELDS + 1), "top-level fields"),  # valid protobuf, but not a model
    ):
        bad.write_bytes(data)
        with pytest.raises(ValueError, match=reason):
            read_metadata_props(bad)
