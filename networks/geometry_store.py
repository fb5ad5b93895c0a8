"""A :class:`~networks.geometry.MapGeometry` on disk as data that cannot run code.

One ``.npz`` (read with ``allow_pickle=False``) holds a JSON description of the nested
frozen dataclasses and, per dtype, one flat buffer with every array's values; the JSON
names each array by (buffer, offset, shape). Reading builds only the geometry's own
dataclasses and enums from a fixed table, so a planted file can at worst fail to load
(GeometryStoreError), never execute anything. The values come back bit for bit: floats
go through JSON's repr round trip, arrays through their raw bytes.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from networks import geometry as g
from networks.errors import NetworkError
from networks.files import atomic_write_bytes

FORMAT = "sumodrive-geometry/1"
_CLASSES: dict[str, Any] = {cls.__name__: cls for cls in (
    g.MapGeometry, g.Lane, g.Junction, g.Marking, g.Building, g.Prop, g.SignalLink,
    g.StopZone)}
_ENUMS: dict[str, type[enum.IntEnum]] = {cls.__name__: cls for cls in (
    g.MarkingKind, g.JunctionKind, g.PropKind)}


class GeometryStoreError(NetworkError):
    """A stored geometry that is truncated, corrupt or of another format."""


class _Writer:
    def __init__(self) -> None:
        self.buffers: dict[str, list[np.ndarray]] = {}
        self.sizes: dict[str, int] = {}

    def encode(self, value: Any) -> Any:
        if isinstance(value, np.ndarray):
            if value.dtype.hasobject:
                raise TypeError("object arrays cannot be stored")
            dtype = value.dtype.str
            offset = self.sizes.get(dtype, 0)
            self.buffers.setdefault(dtype, []).append(np.ascontiguousarray(value).reshape(-1))
            self.sizes[dtype] = offset + value.size
            return {"a": [dtype, offset, list(value.shape)]}
        if isinstance(value, enum.IntEnum):
            return {"e": [type(value).__name__, int(value)]}
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            name = type(value).__name__
            if name not in _CLASSES:
                raise TypeError(f"{name} is not a geometry type")
            return {"d": name, "f": {f.name: self.encode(getattr(value, f.name))
                                     for f in dataclasses.fields(value)}}
        if isinstance(value, tuple | list):
            return {"t": [self.encode(v) for v in value]}
        if value is None or isinstance(value, bool | int | float | str):
            return value
        raise TypeError(f"cannot store a {type(value).__name__}")


def save_geometry(geometry: g.MapGeometry, path: Path) -> None:
    """Write ``geometry`` to ``path`` (an .npz) atomically."""
    writer = _Writer()
    tree = writer.encode(geometry)
    dtypes = sorted(writer.buffers)
    arrays = {f"b{i}": np.concatenate(writer.buffers[d]) for i, d in enumerate(dtypes)}
    header = json.dumps({"format": FORMAT, "dtypes": dtypes, "tree": tree})
    arrays["header"] = np.frombuffer(header.encode(), dtype=np.uint8)
    atomic_write_bytes(path, lambda handle: np.savez(handle, **arrays))  # type: ignore[arg-type]


def load_geometry_file(path: Path) -> g.MapGeometry:
    """Read a geometry :func:`save_geometry` wrote. GeometryStoreError on anything else."""
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(bytes(data["header"]).decode())
            if not isinstance(header, dict) or header.get("format") != FORMAT:
                raise GeometryStoreError(f"{path}: not a {FORMAT} file")
            buffers = {d: data[f"b{i}"] for i, d in enumerate(header["dtypes"])}
            geometry = _decode(header["tree"], buffers)
    except GeometryStoreError:
        raise
    except (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError, EOFError,
            zipfile.BadZipFile) as exc:
        # the type only: numpy's message on pickled data advises loading it unsafely
        raise GeometryStoreError(f"{path}: not a readable stored geometry "
                                 f"({type(exc).__name__})") from None
    if not isinstance(geometry, g.MapGeometry):
        raise GeometryStoreError(f"{path}: holds no MapGeometry")
    return geometry


def _decode(node: Any, buffers: dict[str, np.ndarray]) -> Any:
    if not isinstance(node, dict):
        if node is None or isinstance(node, bool | int | float | str):
            return node
        raise ValueError(f"unexpected {type(node).__name__} in the description")
    if "a" in node:
        dtype, offset, shape = node["a"]
        size = int(np.prod(shape, dtype=np.int64))
        flat = buffers[dtype]
        if not 0 <= offset <= offset + size <= len(flat):
            raise ValueError("array outside its buffer")
        return flat[offset:offset + size].reshape(shape).copy()
    if "e" in node:
        name, value = node["e"]
        return _ENUMS[name](value)
    if "d" in node:
        cls = _CLASSES[node["d"]]
        return cls(**{k: _decode(v, buffers) for k, v in node["f"].items()})
    if "t" in node:
        return tuple(_decode(v, buffers) for v in node["t"])
    raise ValueError("unknown node in the description")
