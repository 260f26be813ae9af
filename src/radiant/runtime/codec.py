"""A pickle-free byte format for messages: a JSON header and raw little-endian array blobs.

Layout (equivalent in spirit to safetensors, with a free-form JSON header)::

    b"RADIANT\\x01" | u64 header length | header (UTF-8 JSON) | blob 0 | blob 1 | ...

The header holds ``kind`` (the message type), ``fields`` (JSON values) and ``arrays`` (name ->
dtype, shape, offset, length into the blob area). Only plain numeric dtypes are accepted, so
decoding never constructs an object of a type the header names: it cannot run code.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

MAGIC = b"RADIANT\x01"
DTYPES = frozenset({"float32", "float64", "int64", "int32", "uint8", "bool"})
_LEN = struct.Struct("<Q")


class CodecError(ValueError):
    """Bytes that are not a well-formed message (truncated, foreign, or of another kind)."""


@dataclass
class Packet:
    """A decoded message before it becomes a typed value: its kind, JSON fields and arrays."""

    kind: str
    fields: dict[str, Any]
    arrays: dict[str, np.ndarray]


def _json_clean(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _json_clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        return _json_clean(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return {"__float__": repr(obj)}  # inf / nan survive the round trip
    return obj


def _json_restore(obj: Any) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {"__float__"}:
            return float(obj["__float__"])
        return {k: _json_restore(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_restore(v) for v in obj]
    return obj


def encode(kind: str, fields: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> bytes:
    """``kind``, JSON-able ``fields`` and numeric ``arrays`` as one byte string."""
    table: dict[str, dict[str, Any]] = {}
    blobs: list[bytes] = []
    offset = 0
    for name, arr in arrays.items():
        a = np.asarray(arr)
        dtype = a.dtype.name
        if dtype not in DTYPES:
            raise TypeError(f"codec: array {name!r} has dtype {dtype}; allowed: {sorted(DTYPES)}")
        blob = np.ascontiguousarray(a).astype(a.dtype.newbyteorder("<"), copy=False).tobytes()
        table[name] = {"dtype": dtype, "shape": list(a.shape), "offset": offset, "length": len(blob)}
        blobs.append(blob)
        offset += len(blob)
    header = json.dumps({"kind": kind, "fields": _json_clean(dict(fields)), "arrays": table},
                        allow_nan=False, separators=(",", ":")).encode("utf-8")
    return b"".join([MAGIC, _LEN.pack(len(header)), header, *blobs])


def decode(data: bytes | bytearray | memoryview, expect_kind: str | None = None) -> Packet:
    """The packet in ``data`` (CodecError if it is not one, or not of ``expect_kind``)."""
    view = memoryview(data).cast("B")
    if len(view) < len(MAGIC) + _LEN.size or bytes(view[: len(MAGIC)]) != MAGIC:
        raise CodecError("not a Radiant message (bad magic bytes; a pickle or a foreign file?)")
    (hlen,) = _LEN.unpack_from(view, len(MAGIC))
    start = len(MAGIC) + _LEN.size
    if start + hlen > len(view):
        raise CodecError(f"truncated message: header of {hlen} bytes, {len(view) - start} present")
    try:
        header = json.loads(bytes(view[start:start + hlen]).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CodecError(f"message header is not JSON ({exc})") from None
    if not isinstance(header, dict) or not {"kind", "fields", "arrays"} <= set(header):
        raise CodecError("message header lacks kind/fields/arrays")
    kind = str(header["kind"])
    if expect_kind is not None and kind != expect_kind:
        raise CodecError(f"expected a {expect_kind!r} message, got {kind!r}")
    body = start + hlen
    arrays: dict[str, np.ndarray] = {}
    for name, spec in header["arrays"].items():
        dtype, shape = spec.get("dtype"), tuple(int(x) for x in spec.get("shape", ()))
        if dtype not in DTYPES:
            raise CodecError(f"array {name!r}: dtype {dtype!r} is not allowed")
        lo, n = body + int(spec["offset"]), int(spec["length"])
        want = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
        if n != want or lo + n > len(view) or lo < body:
            raise CodecError(f"array {name!r}: truncated or inconsistent ({n} bytes for shape {shape} {dtype})")
        arrays[name] = np.frombuffer(view[lo:lo + n], dtype=np.dtype(dtype).newbyteorder("<")).reshape(shape)
    return Packet(kind, _json_restore(header["fields"]), arrays)
