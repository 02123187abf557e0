"""Which files an ONNX graph makes onnxruntime read: its external data, found in the graph's bytes without onnx.

An ONNX file may keep its weights outside itself ("external data": a tensor whose `data_location` is EXTERNAL and
whose `external_data` entry `location` names a file relative to the graph). onnxruntime then reads that file too, so
a checksum of the graph alone lets anyone swap the weights. `external_files(data)` walks the protobuf of a ModelProto
(only the messages that can hold a tensor: graphs, their nodes' attributes and subgraphs, initializers, sparse
initializers, functions) and returns every `location` it names, so the loader can check them all before onnxruntime
opens any. Written against onnx.proto's field numbers (a test compares them with the onnx package's descriptors):
the robot's runtime has onnxruntime but not the onnx package.
"""

from __future__ import annotations

#: (message, field number) pairs that lead to a tensor, from onnx.proto. Each maps to the message type it holds.
_MODEL = {7: "graph", 25: "function"}
_GRAPH = {1: "node", 5: "tensor", 15: "sparse"}
_NODE = {5: "attribute"}
_ATTRIBUTE = {5: "tensor", 6: "graph", 10: "tensor", 11: "graph", 22: "sparse", 23: "sparse"}
_SPARSE = {1: "tensor", 2: "tensor"}
_FUNCTION = {7: "node"}
_FIELDS = {
    "model": _MODEL,
    "graph": _GRAPH,
    "node": _NODE,
    "attribute": _ATTRIBUTE,
    "sparse": _SPARSE,
    "function": _FUNCTION,
}
TENSOR_EXTERNAL_DATA = 13  # TensorProto.external_data: repeated StringStringEntryProto (key 1, value 2)
TENSOR_DATA_LOCATION = 14  # TensorProto.data_location: 1 = EXTERNAL
#: Subgraphs nest (If, Loop, Scan); deeper than this is no graph an exporter writes.
MAX_DEPTH = 64


class OnnxFormatError(ValueError):
    """The bytes are not a ModelProto this reader can walk (truncated, or nested beyond MAX_DEPTH)."""


def _varint(data: memoryview, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if i >= len(data) or shift > 63:
            raise OnnxFormatError("a truncated varint")
        byte = data[i]
        i += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, i
        shift += 7


def _fields(data: memoryview):
    """(field number, wire type, value) of one message: an int for varints, a memoryview for length-delimited."""
    i = 0
    while i < len(data):
        key, i = _varint(data, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(data, i)
        elif wire == 1:
            value, i = None, i + 8
        elif wire == 5:
            value, i = None, i + 4
        elif wire == 2:
            size, i = _varint(data, i)
            if i + size > len(data):
                raise OnnxFormatError("a field runs past the end of the file")
            value, i = data[i : i + size], i + size
        else:
            raise OnnxFormatError(f"wire type {wire} is not used by ONNX")
        if i > len(data):
            raise OnnxFormatError("a field runs past the end of the file")
        yield number, wire, value


def _tensor_locations(data: memoryview) -> list[str]:
    locations, external = [], False
    for number, wire, value in _fields(data):
        if number == TENSOR_DATA_LOCATION and wire == 0:
            external = value == 1
        elif number == TENSOR_EXTERNAL_DATA and wire == 2:
            entry = {k: bytes(v) for k, w, v in _fields(value) if w == 2}
            if entry.get(1) == b"location":
                locations.append(entry.get(2, b"").decode("utf-8", "replace"))
    if external and not locations:
        locations.append("")  # EXTERNAL with no location: refused by the caller, never guessed
    return locations


def _walk(data: memoryview, kind: str, depth: int, found: list[str]) -> None:
    if depth > MAX_DEPTH:
        raise OnnxFormatError(f"graphs nested deeper than {MAX_DEPTH}")
    if kind == "tensor":
        found.extend(_tensor_locations(data))
        return
    fields = _FIELDS[kind]
    for number, wire, value in _fields(data):
        if wire == 2 and number in fields:
            _walk(value, fields[number], depth + 1, found)


def external_files(data: bytes) -> list[str]:
    """Every external-data `location` the ModelProto in `data` names, in order, each once."""
    found: list[str] = []
    _walk(memoryview(data), "model", 0, found)
    return list(dict.fromkeys(found))
