"""A small synthetic dataset in the collector's exact on-disk format, for tests and the
training benchmark. The label is a learnable function of the inputs: the ego drives at its
current speed towards the target point's side, and the camera/BEV carry a bright band
whose column tracks that side, so a network can fit it from either sensor.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from networks.files import atomic_write_json
from networks.routing.plan import RoadOption
from sensors.shards import FORMAT, command_counts, write_shard

WAYPOINT_DT_S = 0.5  # recorded frames are 0.5 s apart (2 Hz)


def synthetic_shard(
    frames: int, camera_px: int, bev_px: int, rng: np.random.Generator,
    standing_share: float = 0.0,
) -> dict[str, np.ndarray]:
    """Arrays for one shard of ``frames`` samples, shapes as in :mod:`sensors.shards`;
    about ``standing_share`` of them stand still (speed 0, all waypoints at the ego)."""
    speed = rng.uniform(0.0, 8.0, frames).astype(np.float32)
    speed[rng.random(frames) < standing_share] = 0.0
    side = rng.uniform(-1.0, 1.0, frames)  # -1 right .. +1 left
    target = np.stack([np.full(frames, 20.0), 10.0 * side], axis=1).astype(np.float32)
    steps = np.arange(1, 5) * WAYPOINT_DT_S
    waypoints = np.stack(
        [speed[:, None] * steps, 0.3 * side[:, None] * steps**2 * speed[:, None]], axis=2
    ).astype(np.float32)
    camera = rng.integers(0, 60, (frames, camera_px, camera_px, 3), dtype=np.uint8)
    lidar = rng.integers(0, 2, (frames, 2, bev_px, bev_px), dtype=np.uint8)
    for i in range(frames):
        col = int((0.5 - side[i] / 2.5) * (camera_px - 8))
        camera[i, :, col : col + 8] = 230
        bev_col = int((0.5 - side[i] / 2.5) * (bev_px - 4))
        lidar[i, 1, : bev_px // 2, bev_col : bev_col + 4] = 5
    commands = np.where(np.abs(side) > 0.7, np.where(side > 0, RoadOption.LEFT, RoadOption.RIGHT),
                        RoadOption.LANEFOLLOW).astype(np.int8)
    yaw = np.zeros(frames)
    return {
        "camera": camera, "lidar_bev": lidar, "waypoints": waypoints, "target_point": target,
        "command": commands, "speed": speed, "steer": (0.2 * side).astype(np.float32),
        "throttle": np.full(frames, 0.5, np.float32), "brake": np.zeros(frames, np.float32),
        "position": np.cumsum(speed[:, None] * [WAYPOINT_DT_S, 0.0], axis=0), "yaw": yaw,
    }


def write_synthetic_dataset(
    root: Path, *, shards: int, frames: int, camera_px: int, bev_px: int, seed: int = 0,
    standing_share: float = 0.0,
) -> Path:
    """Write DIR/manifest.json and DIR/shards/*.npz; returns ``root``."""
    rng = np.random.default_rng(seed)
    entries = []
    for index in range(shards):
        arrays = synthetic_shard(frames, camera_px, bev_px, rng, standing_share)
        name = f"{index:05d}_Synthetic_{index}.npz"
        digest = write_shard(root / "shards" / name, arrays)
        entries.append({"route_id": str(index), "town": "Synthetic", "file": name,
                        "frames": frames, "commands": command_counts(arrays["command"]),
                        "sha256": digest})
    manifest = {"format": FORMAT, "config": {"image_px": camera_px, "bev_px": bev_px},
                "seed": seed, "versions": {}, "shards": entries}
    atomic_write_json(root / "manifest.json", manifest)
    return root
