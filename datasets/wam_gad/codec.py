"""Lossless byte encoding of environment actions and observations, and of the
metadata arrays (calibration), for BLOB / BYTEA / parquet binary columns.

Gymnasium actions and observations can be arrays, scalars, dicts or tuples
(spaces.Box, Discrete, Dict, Tuple). One value is stored as

* a plain ``.npy`` byte string (``np.save``, no pickle) when it is an
  array or a NumPy scalar — readable by any NumPy without this package;
* otherwise ``b"GADV1"`` + 4-byte little-endian header length + a JSON
  header ``{"tree": ..., "sizes": [...]}`` + the ``.npy`` blobs of the
  tree's array leaves in order. Python ``int``/``float``/``bool``/``str``/
  ``None`` leaves live in the JSON itself (Python's float repr round-trips
  exactly; NaN and ±inf are written as JSON's NaN/Infinity extension).

Pickle is refused in both directions: a database shared across a lab must
not execute code when read.
"""

from __future__ import annotations

import io
import json
import re
import struct
from collections.abc import Mapping
from typing import Any

import numpy as np

from .errors import RecordError

_MAGIC = b"GADV1"
_NPY = b"\x93NUMPY"


def _npy(a: np.ndarray) -> bytes:
    """``np.save`` bytes (format 1.0). Simple dtypes get the header written
    here — np.save's own header formatting is ~20 us, which at 100 steps/s
    times two values per step was a tenth of the recorder's budget."""
    a = np.asarray(a)
    if a.dtype.hasobject or a.dtype.names is not None or a.dtype.subdtype is not None:
        buf = io.BytesIO()
        np.save(buf, a, allow_pickle=False)
        return buf.getvalue()
    fortran = bool(a.flags.f_contiguous and not a.flags.c_contiguous)
    header = "{'descr': %r, 'fortran_order': %r, 'shape': %r, }" % (a.dtype.str, fortran, a.shape)
    pad = 64 - (10 + len(header) + 1) % 64
    header = (header + " " * (pad % 64) + "\n").encode("latin1")
    if len(header) > 65535:  # pragma: no cover - only absurd shapes
        buf = io.BytesIO()
        np.save(buf, a, allow_pickle=False)
        return buf.getvalue()
    data = a.tobytes(order="F" if fortran else "C")
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + data


_HEADER = re.compile(r"\{'descr': '([^']+)', 'fortran_order': (True|False), 'shape': \(([0-9, ]*)\), \}")


def _from_npy(b: bytes) -> np.ndarray:
    if b[6:8] == b"\x01\x00":  # format 1.0 with a simple dtype: parse the header here (numpy: ~25 us)
        (hlen,) = struct.unpack_from("<H", b, 8)
        m = _HEADER.match(b[10:10 + hlen].decode("latin1"))
        if m is not None:
            dtype = np.dtype(m.group(1))
            shape = tuple(int(x) for x in m.group(3).replace(" ", "").split(",") if x)
            if not dtype.hasobject:
                a = np.frombuffer(b, dtype=dtype, offset=10 + hlen, count=int(np.prod(shape)) if shape else 1)
                return a.reshape(shape, order="F" if m.group(2) == "True" else "C").copy()
    f = io.BytesIO(b)
    version = np.lib.format.read_magic(f)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
    else:
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
    if dtype.hasobject:
        raise RecordError("stored array has an object dtype (pickle), refused")
    a = np.frombuffer(b, dtype=dtype, offset=f.tell(), count=int(np.prod(shape)) if shape else 1)
    return (a.reshape(shape, order="F" if fortran else "C")).copy()


def encode(value: Any) -> bytes:
    """Encode one action/observation value; see the module docstring."""
    if isinstance(value, (np.ndarray, np.generic)):
        if value.dtype == object:
            raise RecordError("cannot store an object-dtype array (it would need pickle)")
        return _npy(np.asarray(value))
    blobs: list[bytes] = []

    def tree(v: Any, where: str) -> Any:
        if isinstance(v, (np.ndarray, np.generic)):
            if v.dtype == object:
                raise RecordError(f"{where}: object-dtype array cannot be stored")
            blobs.append(_npy(np.asarray(v)))
            return {"nd": len(blobs) - 1, "scalar": isinstance(v, np.generic)}
        if v is None or isinstance(v, (bool, int, float, str)):
            return {"py": v}
        if isinstance(v, Mapping):
            keys = list(v)
            if not all(isinstance(k, str) for k in keys):
                raise RecordError(f"{where}: dict keys must be strings, got {keys!r}")
            return {"dict": [[k, tree(v[k], f"{where}[{k!r}]")] for k in keys]}
        if isinstance(v, tuple):
            return {"tuple": [tree(x, f"{where}[{i}]") for i, x in enumerate(v)]}
        if isinstance(v, list):
            return {"list": [tree(x, f"{where}[{i}]") for i, x in enumerate(v)]}
        raise RecordError(f"{where}: cannot store a value of type {type(v).__name__}")

    header = json.dumps({"tree": tree(value, "value"), "sizes": [len(b) for b in blobs]},
                        separators=(",", ":")).encode()
    return b"".join([_MAGIC, struct.pack("<I", len(header)), header, *blobs])


def decode(data: bytes | memoryview | None) -> Any:
    """Inverse of :func:`encode`; ``None`` stays ``None`` (no value stored)."""
    if data is None:
        return None
    data = bytes(data)
    if data.startswith(_NPY):
        a = _from_npy(data)
        return a
    if not data.startswith(_MAGIC):
        raise RecordError("stored value is neither .npy nor GADV1 encoded")
    (n,) = struct.unpack_from("<I", data, len(_MAGIC))
    start = len(_MAGIC) + 4
    header = json.loads(data[start:start + n])
    arrays: list[np.ndarray] = []
    pos = start + n
    for size in header["sizes"]:
        arrays.append(_from_npy(data[pos:pos + size]))
        pos += size

    def build(node: dict) -> Any:
        if "nd" in node:
            a = arrays[node["nd"]]
            return a[()] if node.get("scalar") else a
        if "py" in node:
            return node["py"]
        if "dict" in node:
            return {k: build(v) for k, v in node["dict"]}
        if "tuple" in node:
            return tuple(build(v) for v in node["tuple"])
        return [build(v) for v in node["list"]]

    return build(header["tree"])


def encode_array(a: np.ndarray | None) -> bytes | None:
    """A metadata array as ``.npy`` bytes (dtype and shape kept)."""
    return None if a is None else _npy(np.asarray(a))


def decode_array(b: bytes | memoryview | None) -> np.ndarray | None:
    return None if b is None else _from_npy(bytes(b))


def json_safe(value: Any, where: str) -> Any:
    """``value`` converted to plain JSON types: NumPy arrays become lists and
    NumPy scalars Python numbers. Anything else that JSON cannot hold raises
    :class:`RecordError` naming ``where``."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise RecordError(f"{where}: key {k!r} is not a string")
            out[k] = json_safe(v, f"{where}.{k}")
        return out
    if isinstance(value, (list, tuple)):
        return [json_safe(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise RecordError(f"{where}: {type(value).__name__} cannot be stored as JSON")


def values_equal(a: Any, b: Any) -> bool:
    """Structural equality with NaN == NaN, used to check round trips."""
    if isinstance(a, (np.ndarray, np.generic)) or isinstance(b, (np.ndarray, np.generic)):
        a_, b_ = np.asarray(a), np.asarray(b)
        if a_.shape != b_.shape or a_.dtype != b_.dtype:
            return False
        if a_.dtype.kind in "fc":
            return bool(np.array_equal(a_, b_, equal_nan=True))
        return bool(np.array_equal(a_, b_))
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return list(a) == list(b) and all(values_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(values_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    return type(a) is type(b) and a == b
