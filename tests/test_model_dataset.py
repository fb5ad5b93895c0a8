"""The training dataset over the collector's on-disk format: exact values, and one clear
DatasetError for a missing manifest, a corrupt shard or a resolution mismatch."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from model.config import SensorResolution
from model.dataset import DrivingDataset, map_npz
from model.synthetic import write_synthetic_dataset
from sensors.errors import DatasetError
from sensors.shards import load_shard

RES = SensorResolution(camera_px=64, bev_px=48)


@pytest.fixture()
def root(tmp_path: Path) -> Path:
    return write_synthetic_dataset(tmp_path / "data", shards=2, frames=5, camera_px=64,
                                   bev_px=48, seed=3)


def test_items_match_the_files(root: Path) -> None:
    ds = DrivingDataset(root, RES)
    assert len(ds) == 10
    assert ds.locate(7) == (1, 2)
    raw = load_shard(root, "00001_Synthetic_1.npz")
    item = ds[7]
    assert item["image"].shape == (3, 64, 64) and item["lidar"].shape == (2, 48, 48)
    # pixel (0, 0) red channel: (v / 255 - 0.485) / 0.229
    v = raw["camera"][2, 0, 0, 0]
    assert float(item["image"][0, 0, 0]) == pytest.approx((v / 255 - 0.485) / 0.229, abs=1e-5)
    assert np.allclose(item["lidar"].numpy(), raw["lidar_bev"][2] / 5.0, atol=1e-7)
    assert np.array_equal(item["waypoints"].numpy(), raw["waypoints"][2])
    assert np.array_equal(item["target_point"].numpy(), raw["target_point"][2])
    assert float(item["speed"]) == pytest.approx(float(raw["speed"][2]))
    assert int(item["command"]) == int(raw["command"][2])


def test_standing_frames_are_thinned_to_every_kth(tmp_path: Path) -> None:
    root = write_synthetic_dataset(tmp_path / "d", shards=2, frames=20, camera_px=64,
                                   bev_px=48, seed=5, standing_share=0.4)
    raw = [load_shard(root, f"0000{i}_Synthetic_{i}.npz") for i in range(2)]
    speed = np.concatenate([r["speed"] for r in raw])
    standing = np.flatnonzero(speed == 0.0)
    assert 8 <= len(standing) <= 24
    full = DrivingDataset(root, RES)
    assert len(full) == 40 and full.standing_frames == len(standing)
    none = DrivingDataset(root, RES, standing_keep=0.0)
    assert len(none) == 40 - len(standing)
    assert all(float(none[i]["speed"]) > 0.0 for i in range(len(none)))
    half = DrivingDataset(root, RES, standing_keep=0.5)
    assert len(half) == 40 - len(standing) + len(standing[::2])
    kept = [half.locate(i) for i in range(len(half))]
    kept_global = [shard * 20 + frame for shard, frame in kept]
    assert set(standing[::2]) <= set(kept_global) and not set(standing[1::2]) & set(kept_global)
    with pytest.raises(ValueError, match="standing_keep"):
        DrivingDataset(root, RES, standing_keep=1.5)


def _rewrite(root: Path, shard: Path, sha256: str) -> None:
    """The manifest's hash of a shard a test wrote again (training checks it)."""
    manifest = json.loads((root / "manifest.json").read_text())
    for entry in manifest["shards"]:
        if entry["file"] == shard.name:
            entry["sha256"] = sha256
    (root / "manifest.json").write_text(json.dumps(manifest))


def test_start_ups_are_counted_and_never_thinned(tmp_path: Path) -> None:
    from sensors.shards import write_shard

    root = write_synthetic_dataset(tmp_path / "d", shards=1, frames=30, camera_px=64,
                                   bev_px=48, seed=5, standing_share=0.5)
    path = root / "shards" / "00000_Synthetic_0.npz"
    arrays = load_shard(root, path.name)
    reach = np.linalg.norm(arrays["waypoints"][:, -1], axis=-1)
    moving = np.flatnonzero(reach > 2.0)[:4]
    arrays["speed"][moving] = 0.0  # still now, but their waypoints still move off
    _rewrite(root, path, write_shard(path, arrays))
    standing = int(((arrays["speed"] < 0.1) & (reach < 0.5)).sum())
    none = DrivingDataset(root, RES, standing_keep=0.0)
    assert (none.frames, none.standing_frames, none.startup_frames) == (30, standing, 4)
    assert none.standing_kept == 0 and len(none) == 30 - standing
    kept = {frame for _, frame in (none.locate(i) for i in range(len(none)))}
    assert set(moving) <= kept
    line = DrivingDataset(root, RES, standing_keep=1.0).describe()
    assert line.startswith(f"30 samples from 30 frames: {standing} of {standing} standing")
    assert "4 start-ups" in line


def test_a_standing_frame_seen_from_a_shifted_view_still_stands(tmp_path: Path) -> None:
    from pipeline.data.collect import future_waypoints
    from sensors.shards import write_shard

    root = write_synthetic_dataset(tmp_path / "d", shards=1, frames=6, camera_px=64,
                                   bev_px=48, seed=5, standing_share=1.0)
    path = root / "shards" / "00000_Synthetic_0.npz"
    arrays = load_shard(root, path.name)
    # The ego stands all along; every frame is seen from 2.5 m to its right, turned 15 deg.
    offset = np.tile(np.float32([-2.5, np.radians(15.0)]), (6, 1))
    position, yaw = np.zeros((6, 2)), np.zeros(6)
    view_xy = position + [0.0, -2.5]
    arrays["waypoints"] = future_waypoints(position, yaw, view_xy, yaw + offset[:, 1])
    arrays["view_offset"] = offset
    _rewrite(root, path, write_shard(path, arrays))
    assert np.linalg.norm(arrays["waypoints"][0, -1]) > 2.0  # the labels sit off the origin
    assert DrivingDataset(root, RES).standing_frames == 6
    assert len(DrivingDataset(root, RES, standing_keep=0.0)) == 0


def test_shards_are_memory_mapped(root: Path) -> None:
    arrays = map_npz(root / "shards" / "00000_Synthetic_0.npz")
    assert isinstance(arrays["camera"], np.memmap)
    raw = load_shard(root, "00000_Synthetic_0.npz")
    assert all(np.array_equal(arrays[k], raw[k]) for k in arrays)


def test_missing_manifest(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no manifest.json"):
        DrivingDataset(tmp_path, RES)


def test_corrupt_shard(root: Path) -> None:
    shard = root / "shards" / "00001_Synthetic_1.npz"
    shard.write_bytes(shard.read_bytes()[:5000])  # truncated, as by a full disk
    with pytest.raises(DatasetError, match="00001_Synthetic_1.npz is corrupt"):
        DrivingDataset(root, RES)


def test_missing_shard(root: Path) -> None:
    (root / "shards" / "00000_Synthetic_0.npz").unlink()
    with pytest.raises(DatasetError, match="missing"):
        DrivingDataset(root, RES)


def test_resolution_mismatch(root: Path) -> None:
    with pytest.raises(DatasetError, match="camera is 64x64 px, the model preset expects 128x128"):
        DrivingDataset(root, SensorResolution(camera_px=128, bev_px=48))
    with pytest.raises(DatasetError, match="lidar_bev"):
        DrivingDataset(root, SensorResolution(camera_px=64, bev_px=64))


def test_frame_count_mismatch(root: Path) -> None:
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["shards"][0]["frames"] = 6
    (root / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="has 5 frames, the manifest says 6"):
        DrivingDataset(root, RES)
