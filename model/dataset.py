"""A torch Dataset over the collector's format (``sumodrive-dataset/1``, see
:mod:`sensors.shards`): DIR/manifest.json plus one uncompressed .npz shard per route.

Shards are memory-mapped: ``np.savez`` stores each array uncompressed inside the zip, so
each member's bytes are a plain .npy file at a known offset and can be mapped without
reading the shard. Every shard is opened and checked when the dataset is built (keys,
frame counts, resolution against the model preset), so a bad dataset fails at once with
one :class:`~pipeline.errors.DatasetError` line, not in the middle of an epoch.
"""

from __future__ import annotations

import struct
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch.utils.data import Dataset

from model.config import NUM_WAYPOINTS, SensorResolution
from model.inputs import bev_counts_to_input, camera_to_input
from sensors.errors import DatasetError
from sensors.shards import (
    OPTIONAL_KEYS,
    array_layout_problem,
    read_manifest,
    shard_problem,
    still_frames,
)

TRAIN_KEYS = ("camera", "lidar_bev", "waypoints", "target_point", "speed", "command")
_LOCAL_HEADER = struct.Struct("<4sHHHHHIIIHH")  # zip local file header (PKWARE APPNOTE 4.3.7)
_LOCAL_MAGIC = b"PK\x03\x04"


def map_npz(path: Path, keys: tuple[str, ...] = TRAIN_KEYS,
            optional: tuple[str, ...] = OPTIONAL_KEYS) -> dict[str, np.ndarray]:
    """Arrays of an uncompressed .npz as read-only memory maps (compressed members are read):
    ``keys`` and those of ``optional`` the file holds.

    Raises DatasetError naming the file when it is not a readable npz holding ``keys``.
    """
    try:
        with zipfile.ZipFile(path) as archive, open(path, "rb") as handle:
            names = set(archive.namelist())
            missing = [k for k in keys if f"{k}.npy" not in names]
            if missing:
                raise DatasetError(f"shard {path} lacks arrays {missing}")
            present = [*keys, *(k for k in optional if f"{k}.npy" in names)]
            return {k: _map_member(path, archive, handle, f"{k}.npy") for k in present}
    except (OSError, zipfile.BadZipFile, ValueError, struct.error) as exc:
        raise DatasetError(f"shard {path} is corrupt: {exc}") from None


def _map_member(path: Path, archive: zipfile.ZipFile, handle: Any, name: str) -> np.ndarray:
    info = archive.getinfo(name)
    if info.compress_type != zipfile.ZIP_STORED:
        with archive.open(name) as member:
            return np.lib.format.read_array(member)
    handle.seek(info.header_offset)
    fields = _LOCAL_HEADER.unpack(handle.read(_LOCAL_HEADER.size))
    if fields[0] != _LOCAL_MAGIC:
        raise ValueError(f"bad zip header for {name}")
    handle.seek(info.header_offset + _LOCAL_HEADER.size + fields[9] + fields[10])
    version = np.lib.format.read_magic(handle)
    read_header = (
        np.lib.format.read_array_header_1_0 if version == (1, 0)
        else np.lib.format.read_array_header_2_0
    )
    shape, fortran, dtype = read_header(handle)
    offset = handle.tell()
    size = int(np.prod(shape)) * dtype.itemsize
    if offset + size > path.stat().st_size or dtype.hasobject:
        raise ValueError(f"array {name} is truncated or holds objects")
    if size == 0:
        return np.zeros(shape, dtype)
    return np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=tuple(shape),
                     order="F" if fortran else "C")


@dataclass(frozen=True, slots=True)
class ShardRef:
    """One shard: its file and the number of frames it holds."""

    path: Path
    frames: int


class DrivingDataset(Dataset):
    """Samples of (sensor inputs, measurements, waypoint label) for training.

    Each item is a dict of tensors: image (3, H, W) float32 ImageNet-normalised; lidar
    (2, H, W) float32 counts / 5; target_point (2,) [m] ego frame; speed () [m/s];
    waypoints (4, 2) [m] ego frame; command () int64 RoadOption value.

    ``standing_keep`` in [0, 1] is the share of standing frames (sensors.shards.still_frames)
    kept: every k-th of them in dataset order, k = round(1 / standing_keep), so the subset
    is fixed by the data alone; 0 drops them all, 1 (default) keeps every frame.
    """

    def __init__(self, root: Path | str, sensors: SensorResolution,
                 standing_keep: float = 1.0) -> None:
        if not 0.0 <= standing_keep <= 1.0:
            raise ValueError(f"standing_keep must be in [0, 1], got {standing_keep}")
        self.root = Path(root)
        self.sensors = sensors
        manifest = read_manifest(self.root)
        shards = manifest.get("shards")
        if not isinstance(shards, list) or not shards:
            raise DatasetError(f"{self.root}: the manifest lists no shards")
        self.shards = tuple(self._check_shard(entry) for entry in shards)
        counts = np.array([s.frames for s in self.shards], np.int64)
        self._starts = np.concatenate([[0], np.cumsum(counts)])
        self._maps: dict[int, dict[str, np.ndarray]] = {}
        standing, startup = self.still_masks()
        self.frames = len(standing)
        self.standing_frames = int(standing.sum())
        self.startup_frames = int(startup.sum())
        self._kept = _thin(standing, standing_keep)  # global frame index of each sample
        self.standing_kept = int(standing[self._kept].sum())

    def still_masks(self) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
        """Per frame of the whole dataset, whether it stands and whether it is a start-up
        (:func:`sensors.shards.still_frames`)."""
        standing, startup = [], []
        for shard in range(len(self.shards)):
            a = self._arrays(shard)
            stands, starts = still_frames(a["speed"], a["waypoints"], a.get("view_offset"))
            standing.append(stands)
            startup.append(starts)
        if not standing:
            return np.zeros(0, bool), np.zeros(0, bool)
        return np.concatenate(standing), np.concatenate(startup)

    def describe(self) -> str:
        """One line on what is trained on: samples, frames, standing frames kept, start-ups.
        The balance of the last two decides whether a student restarts from a standstill
        (results/learned-agent)."""
        return (f"{len(self)} samples from {self.frames} frames: {self.standing_kept} of "
                f"{self.standing_frames} standing frames kept, {self.startup_frames} start-ups "
                "(still, then moving off within 2 s)")

    def _check_shard(self, entry: Any) -> ShardRef:
        try:
            path, frames = self.root / "shards" / str(entry["file"]), int(entry["frames"])
        except (TypeError, KeyError, ValueError):
            raise DatasetError(f"{self.root}: bad shard entry {entry!r} in manifest") from None
        problem = shard_problem(self.root, entry)  # SHA-256 (or zip CRCs): no silent rot
        if problem is not None:
            raise DatasetError(f"{self.root}: {problem}")
        arrays = map_npz(path)
        _check_shapes(path, arrays, frames, self.sensors)
        return ShardRef(path, frames)

    def __len__(self) -> int:
        return len(self._kept)

    def locate(self, index: int) -> tuple[int, int]:
        """Sample index -> (shard index, frame index)."""
        if not 0 <= index < len(self):
            raise IndexError(index)
        index = int(self._kept[index])
        shard = int(np.searchsorted(self._starts, index, side="right") - 1)
        return shard, index - int(self._starts[shard])

    def _arrays(self, shard: int) -> dict[str, np.ndarray]:
        if shard not in self._maps:  # opened lazily per process (DataLoader workers)
            self._maps[shard] = map_npz(self.shards[shard].path)
        return self._maps[shard]

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_maps"] = {}
        return state

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        shard, frame = self.locate(index)
        a = self._arrays(shard)
        return {
            "image": torch.from_numpy(camera_to_input(np.asarray(a["camera"][frame]))),
            "lidar": torch.from_numpy(bev_counts_to_input(np.asarray(a["lidar_bev"][frame]))),
            "target_point": torch.from_numpy(_f32(a["target_point"][frame])),
            "speed": torch.tensor(float(a["speed"][frame]), dtype=torch.float32),
            "waypoints": torch.from_numpy(_f32(a["waypoints"][frame])),
            "command": torch.tensor(int(a["command"][frame]), dtype=torch.int64),
        }


def _thin(standing: npt.NDArray[np.bool_], keep: float) -> npt.NDArray[np.int64]:
    """Indices of the frames kept: all moving ones, every k-th standing one."""
    moving = ~standing
    if keep > 0.0:
        every = max(1, round(1.0 / keep))
        rank = np.cumsum(standing) - 1  # running count of standing frames
        moving |= standing & (rank % every == 0)
    return np.flatnonzero(moving).astype(np.int64)


def _f32(array: npt.ArrayLike) -> npt.NDArray[np.float32]:
    return np.array(array, dtype=np.float32)


def _resolution_hint(camera_px: int, bev_px: int) -> str:
    """What fits data recorded at these sizes: the presets that match, or collecting again."""
    from model.config import load_preset, preset_names

    sizes = {name: load_preset(name).sensors for name in preset_names()}
    fits = [name for name, sensors in sizes.items()
            if (sensors.camera_px, sensors.bev_px) == (camera_px, bev_px)]
    if fits:
        return f" (train this data with --config {' or '.join(fits)})"
    return " (collect with --config PRESET to record at the preset's resolution)"


def _check_shapes(
    path: Path, arrays: dict[str, np.ndarray], frames: int, sensors: SensorResolution
) -> None:
    """Arrays laid out as the format says, frame counts agree with the manifest; sensor
    sizes match the model's preset."""
    for key, array in arrays.items():
        problem = array_layout_problem(key, array)
        if problem is not None:
            raise DatasetError(f"shard {path.name} is corrupt: {key} {problem}")
        if len(array) != frames:
            raise DatasetError(
                f"shard {path.name}: {key} has {len(array)} frames, the manifest says {frames}"
            )
    camera, bev = arrays["camera"].shape, arrays["lidar_bev"].shape
    if camera[1:] != (sensors.camera_px, sensors.camera_px, 3):
        raise DatasetError(
            f"shard {path.name}: camera is {camera[2]}x{camera[1]} px, the model preset "
            f"expects {sensors.camera_px}x{sensors.camera_px}{_resolution_hint(camera[1], bev[-1])}"
        )
    if bev[1:] != (2, sensors.bev_px, sensors.bev_px):
        raise DatasetError(
            f"shard {path.name}: lidar_bev is {bev[1:]}, the model preset expects "
            f"(2, {sensors.bev_px}, {sensors.bev_px}){_resolution_hint(camera[1], bev[-1])}"
        )
    if arrays["waypoints"].shape[1:] != (NUM_WAYPOINTS, 2):
        raise DatasetError(f"shard {path.name}: waypoints are {arrays['waypoints'].shape[1:]}")
