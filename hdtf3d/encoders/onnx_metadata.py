"""An ONNX file's ``metadata_props`` read straight from its protobuf bytes, without the ``onnx`` package.

Importing ``onnx`` costs 0.75–0.9 s (it pulls in protobuf's json_format and its checker), more than
compiling an encoder from OpenVINO's cache: every ``--encoders on`` process that ran OpenVINO paid it
for two key/value pairs. This module walks the top-level fields of the ``ModelProto`` by their wire
types and seeks past the ones it does not need (the graph is nearly the whole file), so a 100 MB model
costs a few reads.

- ``ModelProto.metadata_props`` is field 14, a repeated ``StringStringEntryProto`` (key = 1,
  value = 2), as in ``onnx/onnx.proto``.
- A malformed file (a truncated field, a length past the end, a wire type protobuf does not use at the
  top level, a non-UTF-8 string) raises ValueError naming what was wrong; the caller turns it into
  an AssetError for the file.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import BinaryIO

METADATA_PROPS = 14  #: ModelProto field number of metadata_props
MAX_ENTRY_BYTES = 1 << 20  #: one key/value entry longer than this is refused (a metadata entry is short)
MAX_FIELDS = 100_000  #: top-level fields read at most (an exported model has tens; a hostile file is cut off)
_VARINT, _FIXED64, _LENGTH, _FIXED32 = 0, 1, 2, 5


def read_metadata_props(path: Path) -> dict[str, str]:
    """``{key: value}`` of ``path``'s ``metadata_props`` (a later duplicate key wins, as in onnx's
    ``{p.key: p.value for p in model.metadata_props}``)."""
    size = os.path.getsize(path)
    out: dict[str, str] = {}
    with open(path, "rb") as fh:
        fields = 0
        while fh.tell() < size:
            fields += 1
            if fields > MAX_FIELDS:
                raise ValueError(f"more than {MAX_FIELDS} top-level fields: not an exported model")
            field, wire = _tag(fh)
            if wire == _LENGTH:
                length = _varint(fh)
                if fh.tell() + length > size:
                    raise ValueError(f"field {field} runs {length} bytes past the end of the file")
                if field == METADATA_PROPS:
                    if length > MAX_ENTRY_BYTES:
                        raise ValueError(f"a metadata entry of {length} bytes (at most {MAX_ENTRY_BYTES})")
                    key, value = _entry(fh.read(length))
                    out[key] = value
                else:
                    fh.seek(length, os.SEEK_CUR)
            elif wire == _VARINT:
                _varint(fh)
            elif wire in (_FIXED64, _FIXED32):
                width = 8 if wire == _FIXED64 else 4
                if fh.tell() + width > size:
                    raise ValueError(f"field {field} runs past the end of the file")
                fh.seek(width, os.SEEK_CUR)
            else:
                raise ValueError(f"field {field} has wire type {wire}, which a ModelProto does not use")
    return out


def _tag(fh: BinaryIO) -> tuple[int, int]:
    tag = _varint(fh)
    if tag >> 3 == 0:
        raise ValueError("a field number 0, which protobuf does not allow")
    return tag >> 3, tag & 7


def _varint(fh: BinaryIO) -> int:
    value = shift = 0
    while True:
        byte = fh.read(1)
        if not byte:
            raise ValueError("the file ends inside a field")
        if shift == 63 and byte[0] > 1:  # the 10th byte holds bit 63 only
            raise ValueError("a varint of more than 64 bits")
        value |= (byte[0] & 0x7F) << shift
        if not byte[0] & 0x80:
            return value
        shift += 7


def _entry(data: bytes) -> tuple[str, str]:
    """(key, value) of one serialised StringStringEntryProto."""
    fh = io.BytesIO(data)
    texts = {1: "", 2: ""}
    while fh.tell() < len(data):
        field, wire = _tag(fh)
        if wire != _LENGTH:
            if wire == _VARINT:
                _varint(fh)
                continue
            raise ValueError(f"metadata entry field {field} has wire type {wire}")
        length = _varint(fh)
        if length > len(data) - fh.tell():
            raise ValueError("a metadata entry ends early")
        raw = fh.read(length)
        if field in texts:
            try:
                texts[field] = raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise ValueError(f"a metadata {'key' if field == 1 else 'value'} is not UTF-8") from exc
    return texts[1], texts[2]
