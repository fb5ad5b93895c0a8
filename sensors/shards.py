"""The on-disk dataset: one shard (.npz) per driven route plus a manifest.

Layout (``sumodrive-dataset/1``)::

    DIR/manifest.json       config, seed, versions, one entry per shard
    DIR/routes.xml          the routes the dataset was driven on
    DIR/shards/<name>.npz   uncompressed arrays, T recorded frames at 2 Hz:
        camera (T, H, W, 3) uint8 RGB         lidar_bev (T, 2, H, W) uint8 counts 0..5
        waypoints (T, 4, 2) float32 ego frame target_point (T, 2) float32 ego frame
        command (T,) int8 RoadOption          speed, steer, throttle, brake (T,) float32
        position (T, 2) float64 world         yaw (T,) float64 [rad]
        view_offset (T, 2) float32 (optional): the viewpoint's shift from the ego pose,
            sideways [m] and turn [rad]; camera, LiDAR, target point and waypoints are in
            the shifted frame (collect --shift-views); absent or (0, 0) = the real view

Shards and the manifest are written atomically (temporary file + ``os.replace``), so a
killed run leaves only whole shards behind. A shard is assembled frame by frame in one
reusable in-memory image and written past the page cache (:class:`ShardImage`).
"""

from __future__ import annotations

import hashlib
import io
import mmap
import os
import zipfile
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from networks.files import atomic_write_bytes, load_json_object
from networks.routing.plan import RoadOption
from sensors.errors import DatasetError

FORMAT = "sumodrive-dataset/1"
SHARD_KEYS = (
    "camera", "lidar_bev", "waypoints", "target_point", "command", "speed", "steer",
    "throttle", "brake", "position", "yaw",
)
OPTIONAL_KEYS = ("view_offset",)  # older datasets lack them
# A frame "stands" when the expert is still and stays within this of its place for the
# 2 s its waypoints span (waiting at a light, behind a leader). A third of the expert's
# frames do, and imitating them teaches "standing -> keep standing" (the inertia the
# creep controller of TransFuser's 2022 agent works around). Training thins them. A still
# frame whose waypoints move off is a start-up, which training always keeps.
STANDING_SPEED_MPS = 0.1
STANDING_REACH_M = 0.5


def ego_in_view(view_offset: np.ndarray) -> np.ndarray:
    """(T, 2) [m]: where the ego itself is in the frame of each frame's viewpoint, from
    ``view_offset`` (T, 2) (sideways [m], turn [rad]); (0, 0) for real views. A frame's
    waypoints start from here, so this is the place "staying in place" is measured from."""
    offset = np.asarray(view_offset, dtype=np.float64).reshape(-1, 2)
    side, turn = offset[:, 0], offset[:, 1]
    return -side[:, None] * np.stack([np.sin(turn), np.cos(turn)], axis=1)


def still_frames(speed: np.ndarray, waypoints: np.ndarray,
                 view_offset: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(T,) bool masks of one shard's frames: standing (still, and staying within
    STANDING_REACH_M for the 2 s of the waypoints) and start-ups (still, then moving off).
    The reach is measured from the ego, which a shifted view sees off its own origin."""
    last = np.asarray(waypoints[:, -1], np.float64)
    if view_offset is not None:
        last = last - ego_in_view(view_offset)
    stays = np.linalg.norm(last, axis=-1) < STANDING_REACH_M
    still = np.asarray(speed, np.float64) < STANDING_SPEED_MPS
    return still & stays, still & ~stays


Column = np.ndarray | Sequence[np.ndarray]  # a (T, ...) array, or its T frames


def write_shard(path: Path, columns: Mapping[str, Column]) -> str:
    """Write one shard (an uncompressed .npz that ``np.load`` reads) atomically; returns its
    SHA-256 (hex), which the manifest keeps so that reading can check it. A column is an
    array or the list of its frames, which is written frame by frame, never stacked."""
    missing = set(SHARD_KEYS) - set(columns)
    if missing:
        raise ValueError(f"shard is missing {sorted(missing)}")
    image = ShardImage.reusable()
    keys = [key for key in (*SHARD_KEYS, *OPTIONAL_KEYS) if key in columns]
    image.reserve(sum(_column_bytes(columns[key]) + _MEMBER_BYTES for key in keys)
                  + _MEMBER_BYTES)
    with zipfile.ZipFile(image, "w", zipfile.ZIP_STORED, allowZip64=True) as archive:
        for key in keys:
            _write_npy(archive, key, columns[key])
    return image.save(path)


# Room [bytes] per .npy member beside its data: its header (numpy pads it to 64 bytes or
# a few times that) and its zip records (local header, zip64 extra, data descriptor,
# central directory entry); and once for the archive's end records.
_MEMBER_BYTES = 1024


def _column_bytes(column: Column) -> int:
    """Bytes of a column's frames (its .npy data without the header)."""
    if isinstance(column, np.ndarray):
        return column.nbytes
    return sum(np.asarray(frame).nbytes for frame in column)


def _write_npy(archive: zipfile.ZipFile, key: str, column: Column) -> None:
    """``key.npy`` in the archive: the .npy header of the stacked column, then its frames."""
    frames = [column] if isinstance(column, np.ndarray) else list(column)
    if not frames:
        raise ValueError(f"shard column {key!r} has no frames")
    first = np.asarray(frames[0])
    shape = first.shape if isinstance(column, np.ndarray) else (len(frames), *first.shape)
    header = {"descr": np.lib.format.dtype_to_descr(first.dtype), "fortran_order": False,
              "shape": shape}
    with archive.open(f"{key}.npy", "w", force_zip64=True) as handle:
        np.lib.format.write_array_header_1_0(handle, header)
        for frame in frames:
            frame = np.asarray(frame)
            if frame.shape != first.shape or frame.dtype != first.dtype:
                raise ValueError(f"shard column {key!r} mixes frame shapes or dtypes")
            handle.write(np.ascontiguousarray(frame).data.cast("B"))


_BLOCK = 4096  # O_DIRECT wants block-aligned memory, offsets and lengths


class ShardImage(io.RawIOBase):
    """A growable in-memory file on page-aligned memory that outlives the shard it holds.

    On VMs whose host takes back the guest's free memory (this project's Firecracker
    machines), touching memory again after it sat free for a few seconds costs ~4-5 ms
    per MB, and so does every page of page cache a buffered write fills. Stacking a
    route's frames (~0.3 MB each) and writing them cost ~4.5 ms of CPU per frame that
    way; kept memory and a write that bypasses the page cache (O_DIRECT) cost ~0.2 ms.
    """

    _kept: ShardImage | None = None

    def __init__(self) -> None:
        super().__init__()
        self._memory = mmap.mmap(-1, _BLOCK)
        self._pos = self._size = 0

    @classmethod
    def reusable(cls) -> ShardImage:
        """This process's image, emptied (one per process: shards are written in turn)."""
        if cls._kept is None:
            cls._kept = cls()
        cls._kept._pos = cls._kept._size = 0
        return cls._kept

    @classmethod
    def release(cls) -> None:
        """Give this process's image back (when it will write no more shards)."""
        if cls._kept is not None:
            cls._kept._memory.close()
            cls._kept = None

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self._size}[whence]
        self._pos = base + offset
        return self._pos

    def write(self, data: Any) -> int:
        view = memoryview(data).cast("B")
        end = self._pos + view.nbytes
        if end > len(self._memory):
            self._grow(end)
        self._memory[self._pos:end] = view
        self._pos, self._size = end, max(self._size, end)
        return view.nbytes

    def reserve(self, nbytes: int) -> None:
        """Make room for ``nbytes`` in all (a shard's size is known before it is written:
        one allocation instead of doubling and copying ~2x the shard on the first route)."""
        if nbytes > len(self._memory):
            self._grow(nbytes, double=False)

    def _grow(self, needed: int, double: bool = True) -> None:
        wanted = max(needed, 2 * len(self._memory)) if double else needed
        memory = mmap.mmap(-1, -(-wanted // _BLOCK) * _BLOCK)
        memoryview(memory)[:self._size] = memoryview(self._memory)[:self._size]  # no bytes copy
        self._memory.close()
        self._memory = memory

    def save(self, path: Path) -> str:
        """Write the image to ``path`` atomically, past the page cache where the OS and
        the file system allow it, else with a plain write; returns its SHA-256."""
        size = self._size
        padded = -(-size // _BLOCK) * _BLOCK  # within the memory: it grows in whole blocks

        def write(handle: Any) -> None:
            if not _write_direct(handle.fileno(), self._memory, padded, size):
                handle.write(memoryview(self._memory)[:size])

        atomic_write_bytes(path, write)
        return hashlib.sha256(memoryview(self._memory)[:size]).hexdigest()


def _write_direct(fd: int, memory: mmap.mmap, padded: int, size: int) -> bool:
    """Write ``memory[:padded]`` to the empty file ``fd`` with O_DIRECT and cut it to
    ``size``; False, with the file still empty, where the OS or file system refuses."""
    flag = getattr(os, "O_DIRECT", 0)
    if not flag:
        return False
    import fcntl

    flags = fcntl.fcntl(fd, fcntl.F_GETFL)
    try:
        fcntl.fcntl(fd, fcntl.F_SETFL, flags | flag)
        view, done = memoryview(memory), 0
        while done < padded:  # a short write ends on a block boundary
            done += os.write(fd, view[done:padded])
        os.ftruncate(fd, size)
        return True
    except OSError:
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        return False
    finally:
        fcntl.fcntl(fd, fcntl.F_SETFL, flags)


@dataclass(frozen=True, slots=True)
class ShardInfo:
    route_id: str
    town: str
    file: str
    frames: int
    commands: dict[str, int]
    sha256: str | None = None  # of the shard file; None in datasets written before it

    def to_json(self) -> dict[str, Any]:
        entry = {"route_id": self.route_id, "town": self.town, "file": self.file,
                 "frames": self.frames, "commands": self.commands}
        return entry if self.sha256 is None else entry | {"sha256": self.sha256}


_HASH_CHUNK = 1 << 22


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(_HASH_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def shard_problem(root: Path, entry: Mapping[str, Any]) -> str | None:
    """Why a manifest entry's shard is not what was written, or None: missing, a SHA-256
    other than the manifest's, or (older datasets, no hash kept) a zip member whose CRC
    does not match its bytes."""
    path = root / "shards" / str(entry.get("file"))
    if not path.is_file():
        return f"shard {path.name} listed in the manifest is missing"
    try:
        expected = entry.get("sha256")
        if expected is not None:
            if file_sha256(path) != expected:
                return f"shard {path.name} is corrupt: its SHA-256 is not the manifest's"
            return None
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (OSError, zipfile.BadZipFile, ValueError) as exc:
        return f"shard {path.name} is unreadable: {exc}"
    return None if bad is None else f"shard {path.name} is corrupt: {bad} fails its CRC"


def verify_dataset(root: Path) -> list[str]:
    """Problems of every shard the manifest lists (empty when all are intact)."""
    manifest = read_manifest(root)
    return [p for entry in manifest["shards"] if entry.get("frames")
            if (p := shard_problem(root, entry)) is not None]


def command_counts(commands: np.ndarray) -> dict[str, int]:
    counts = Counter(int(c) for c in commands)
    return {RoadOption(k).name: v for k, v in sorted(counts.items())}


def read_manifest(root: Path) -> dict[str, Any]:
    path = root / "manifest.json"
    if not path.is_file():
        raise DatasetError(f"{root} is not a dataset: no manifest.json")
    manifest = load_json_object(path, DatasetError)
    if manifest.get("format") != FORMAT:
        raise DatasetError(f"{path}: format {manifest.get('format')!r}, expected {FORMAT!r}")
    shards = manifest.get("shards")
    if not isinstance(shards, list):
        raise DatasetError(f"{path} is corrupt: its 'shards' is not a list")
    for i, entry in enumerate(shards):
        problem = _entry_problem(entry)
        if problem is not None:
            raise DatasetError(f"{path} is corrupt: shard entry {i} {problem}")
    return manifest


def _entry_problem(entry: Any) -> str | None:
    """Why a manifest's shard entry cannot be read, or None. Its file must be a plain
    .npz name in the dataset's shards/ folder: never a path elsewhere."""
    if not isinstance(entry, dict):
        return "is not a JSON object"
    file = entry.get("file")
    if not isinstance(file, str) or not file.endswith(".npz") or file.startswith(".") \
            or Path(file).name != file or "\\" in file:
        return f"names {file!r}, not a shard file in shards/"
    frames = entry.get("frames")
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 0:
        return f"({file}) has {frames!r} frames, not a count"
    for key in ("route_id", "town"):
        if not isinstance(entry.get(key), str):
            return f"({file}) has no {key} string"
    if not isinstance(entry.get("commands", {}), dict):
        return f"({file}) has commands that are not a mapping"
    sha = entry.get("sha256")
    if sha is not None and not isinstance(sha, str):
        return f"({file}) has a sha256 that is not a string"
    return None


def load_shard(root: Path, file: str, keys: tuple[str, ...] = SHARD_KEYS,
               sha256: str | None = None) -> dict[str, np.ndarray]:
    """``keys`` of one shard (all by default) and the optional arrays it holds; with
    ``sha256`` (the manifest's) the file is checked against it first."""
    path = root / "shards" / file
    if sha256 is not None and path.is_file() and file_sha256(path) != sha256:
        raise DatasetError(f"shard {path} is corrupt: its SHA-256 is not the manifest's")
    # garbage or a lone .npy: numpy would suggest loading it as a pickle, or hand back an
    # array; a shard is always a zip archive
    if path.is_file() and not zipfile.is_zipfile(path):
        raise DatasetError(f"shard {path} is corrupt: not an .npz archive")
    try:
        with np.load(path) as data:
            present = [*keys, *(k for k in OPTIONAL_KEYS if k in data.files)]
            arrays = {k: data[k] for k in present}
    except (OSError, ValueError, KeyError) as exc:
        raise DatasetError(f"shard {path} is unreadable: {exc}") from None
    for key, array in arrays.items():
        problem = array_layout_problem(key, array)
        if problem is not None:
            raise DatasetError(f"shard {path} is corrupt: {key} {problem}")
    return arrays


# per array: its number of dimensions and, past the frame axis, the sizes that are fixed
# (None: any), and the kind of number it holds (numpy's dtype.kind letters)
_LAYOUT: dict[str, tuple[tuple[int | None, ...], str]] = {
    "camera": ((None, None, 3), "u"), "lidar_bev": ((2, None, None), "u"),
    "waypoints": ((None, 2), "f"), "target_point": ((2,), "f"), "command": ((), "iu"),
    "speed": ((), "f"), "steer": ((), "f"), "throttle": ((), "f"), "brake": ((), "f"),
    "position": ((2,), "f"), "yaw": ((), "f"), "view_offset": ((2,), "f"),
}


def array_layout_problem(key: str, array: np.ndarray) -> str | None:
    """Why one shard array is not laid out as the format says (module docstring), or None;
    a float array with NaN or inf in it is no label either."""
    if key not in _LAYOUT:
        return None
    sizes, kinds = _LAYOUT[key]
    if array.ndim != 1 + len(sizes) or any(
            want is not None and got != want for want, got in zip(sizes, array.shape[1:],
                                                                  strict=True)):
        return f"has shape {array.shape}"
    if array.dtype.kind not in kinds:
        return f"holds {array.dtype}"
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        return "holds NaN or inf"
    return None
