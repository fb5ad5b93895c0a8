"""Dataset format and the collector's pure parts: labels, seeds, manifest bookkeeping."""

from __future__ import annotations

import errno
import io
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from networks.files import atomic_write_json
from networks.routing.plan import RoadOption
from pipeline.data.collect import future_waypoints, recovery_waypoints, route_seed
from pipeline.data.stats import dataset_stats
from sensors import shards
from sensors.errors import DatasetError


def test_future_waypoints_straight_east_at_2mps() -> None:
    # Driving east at 2 m/s recorded at 2 Hz: each frame is 1 m further.
    positions = np.array([[float(i), 5.0] for i in range(8)])
    wp = future_waypoints(positions, np.zeros(8))
    np.testing.assert_allclose(wp[0], [[1, 0], [2, 0], [3, 0], [4, 0]], atol=1e-6)


def test_future_waypoints_are_in_the_current_ego_frame() -> None:
    # Heading north (yaw pi/2), moving north: the future lies straight ahead (+x).
    positions = np.array([[0.0, float(i)] for i in range(6)])
    wp = future_waypoints(positions, np.full(6, math.pi / 2))
    np.testing.assert_allclose(wp[1], [[1, 0], [2, 0], [3, 0], [4, 0]], atol=1e-6)
    # A point to the east of a north-facing car is on its right (negative y).
    wp2 = future_waypoints(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([math.pi / 2, 0.0]))
    np.testing.assert_allclose(wp2[0, 0], [0.0, -1.0], atol=1e-6)


def test_future_waypoints_seen_from_a_shifted_view() -> None:
    # Driving east along y = 0, seen from 2 m to the left and turned 10 deg left: the
    # real path lies 2 m to the view's right and bends further right as it goes.
    positions = np.array([[float(i), 0.0] for i in range(6)])
    yaws = np.zeros(6)
    view_xy = positions + [0.0, 2.0]
    wp = future_waypoints(positions, yaws, view_xy, yaws + math.radians(10.0))
    assert (wp[0, :, 1] < -2.0).all()
    assert (np.diff(wp[0, :, 1]) < 0).all()
    np.testing.assert_allclose(np.linalg.norm(wp[0, 1] - wp[0, 0]), 1.0, atol=1e-6)
    # No shift gives the real view's labels exactly.
    np.testing.assert_array_equal(future_waypoints(positions, yaws, positions + 0.0, yaws + 0.0),
                                  future_waypoints(positions, yaws))


def test_recovery_labels_lead_from_the_view_back_onto_the_path() -> None:
    # Straight east at 2 m/s (1 m per frame), seen from 2 m to the left, not turned.
    positions = np.array([[float(i), 0.0] for i in range(6)])
    yaws = np.zeros(6)
    real = future_waypoints(positions, yaws, positions + [0.0, 2.0], yaws)
    offset = np.tile([2.0, 0.0], (6, 1))
    wp = recovery_waypoints(real, offset)
    # Sideways: a quarter of the way back per waypoint, on the path at the last one.
    np.testing.assert_allclose(wp[0, :, 1], [-0.5, -1.0, -1.5, -2.0], atol=1e-6)
    np.testing.assert_allclose(wp[0, :, 0], [1.0, 2.0, 3.0, 4.0], atol=1e-6)
    # Real views keep the real path bit for bit.
    np.testing.assert_array_equal(recovery_waypoints(real, np.zeros((6, 2))), real)


def test_route_seeds_depend_on_seed_and_index_only() -> None:
    assert route_seed(0, 3) == route_seed(0, 3)
    assert len({route_seed(0, i) for i in range(100)}) == 100
    assert route_seed(0, 1) != route_seed(1, 1)
    assert all(0 <= route_seed(s, i) < 2**31 for s in range(3) for i in range(10))


def _fake_shard(t: int) -> dict[str, np.ndarray]:
    return {
        "camera": np.zeros((t, 8, 8, 3), np.uint8), "lidar_bev": np.zeros((t, 2, 8, 8), np.uint8),
        "waypoints": np.zeros((t, 4, 2), np.float32), "target_point": np.zeros((t, 2), np.float32),
        "command": np.array([RoadOption.LANEFOLLOW] * (t - 1) + [RoadOption.LEFT], np.int8),
        "speed": np.zeros(t, np.float32), "steer": np.zeros(t, np.float32),
        "throttle": np.zeros(t, np.float32), "brake": np.zeros(t, np.float32),
        "position": np.zeros((t, 2)), "yaw": np.zeros(t),
    }


def _frames_shard(t: int, px: int, rng: np.random.Generator) -> dict[str, object]:
    """A shard as the recorder hands it over: big columns as lists of frames."""
    arrays = _fake_shard(t)
    arrays["speed"] = rng.random(t).astype(np.float32)
    columns: dict[str, object] = dict(arrays)
    columns["camera"] = [rng.integers(0, 256, (px, px, 3), dtype=np.uint8) for _ in range(t)]
    columns["lidar_bev"] = [rng.integers(0, 6, (2, px, px), dtype=np.uint8) for _ in range(t)]
    columns["command"] = [np.int8(c) for c in arrays["command"]]
    return columns


@pytest.mark.parametrize("writer", ["direct", "no O_DIRECT", "O_DIRECT refused"])
def test_shards_written_frame_by_frame_read_back_as_stacked_arrays(tmp_path, monkeypatch,
                                                                   writer) -> None:
    # The second, larger shard grows the reused in-memory image, the third is written
    # over what the second left there; all must read back exactly, written past the page
    # cache, on an OS without O_DIRECT, and on a file system that refuses it.
    if writer == "no O_DIRECT":
        monkeypatch.delattr(os, "O_DIRECT", raising=False)
    elif writer == "O_DIRECT refused":
        def refuse(fd: int, data: object) -> int:
            raise OSError(errno.EINVAL, "Invalid argument")
        monkeypatch.setattr(os, "write", refuse)
    rng = np.random.default_rng(0)
    for name, t, px in (("a.npz", 3, 16), ("b.npz", 40, 64), ("c.npz", 5, 8)):
        columns = _frames_shard(t, px, rng)
        shards.write_shard(tmp_path / "shards" / name, columns)
        loaded = shards.load_shard(tmp_path, name)
        assert set(loaded) == set(shards.SHARD_KEYS)
        for key, column in columns.items():
            np.testing.assert_array_equal(loaded[key], np.stack(column), err_msg=key)
            assert loaded[key].dtype == np.asarray(column[0]).dtype
        # Byte for byte the file np.savez writes from the stacked arrays (no padding left).
        stacked = io.BytesIO()
        np.savez(stacked, **{k: np.stack(columns[k]) for k in shards.SHARD_KEYS})
        assert (tmp_path / "shards" / name).read_bytes() == stacked.getvalue()
    assert not list(tmp_path.rglob("*.tmp"))
    shards.ShardImage.release()  # what a finished collection does; the next one starts anew
    shards.write_shard(tmp_path / "shards" / "d.npz", _frames_shard(2, 8, rng))
    assert len(shards.load_shard(tmp_path, "d.npz")["camera"]) == 2


def test_a_column_with_mixed_frames_is_refused(tmp_path) -> None:
    columns = _frames_shard(3, 8, np.random.default_rng(0))
    columns["camera"][2] = np.zeros((8, 9, 3), np.uint8)  # type: ignore[index]
    with pytest.raises(ValueError, match="camera"):
        shards.write_shard(tmp_path / "shards" / "x.npz", columns)  # type: ignore[arg-type]
    assert not (tmp_path / "shards" / "x.npz").exists()
    assert not list(tmp_path.rglob("*.tmp"))


def test_shard_round_trip_and_stats(tmp_path) -> None:
    arrays = _fake_shard(4)
    arrays["waypoints"][1] = [[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]]  # moves off
    arrays["speed"][3] = 5.0  # driving, its waypoints at the ego all the same
    shards.write_shard(tmp_path / "shards" / "00000_T_r.npz", arrays)
    counts = shards.command_counts(arrays["command"])
    info = shards.ShardInfo("r", "T", "00000_T_r.npz", 4, counts)
    atomic_write_json(tmp_path / "manifest.json",
                              {"format": shards.FORMAT, "shards": [info.to_json()]})
    loaded = shards.load_shard(tmp_path, "00000_T_r.npz")
    np.testing.assert_array_equal(loaded["command"], arrays["command"])
    stats = dataset_stats(tmp_path)
    assert stats["images"] == 4 and stats["routes"] == 1
    assert stats["shares_pct"]["follow lane"] == pytest.approx(75.0)
    assert stats["shares_pct"]["left"] == pytest.approx(25.0)
    assert (stats["standing"], stats["startups"]) == (2, 1)
    assert not list(tmp_path.rglob("*.tmp"))


def test_missing_or_corrupt_manifest_is_a_dataset_error(tmp_path) -> None:
    with pytest.raises(DatasetError, match="no manifest"):
        shards.read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(DatasetError, match="corrupt"):
        shards.read_manifest(tmp_path)


def test_a_shard_that_is_no_npz_is_named_corrupt(tmp_path) -> None:
    (tmp_path / "shards").mkdir()
    (tmp_path / "shards" / "garbage.npz").write_bytes(os.urandom(100))
    np.save(tmp_path / "shards" / "array.npy", np.zeros(3))
    (tmp_path / "shards" / "array.npy").rename(tmp_path / "shards" / "array.npz")
    for name in ("garbage.npz", "array.npz"):
        with pytest.raises(DatasetError, match="corrupt: not an .npz archive") as caught:
            shards.load_shard(tmp_path, name)
        assert "pickle" not in str(caught.value)  # numpy's hint to load it unsafely


def test_dataset_stats_cli_on_a_non_dataset_is_one_line(tmp_path) -> None:
    proc = subprocess.run([sys.executable, "-m", "pipeline", "dataset", "stats", str(tmp_path)],
                          capture_output=True, text=True)
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "no manifest" in proc.stderr


def test_collect_rejects_a_shift_share_outside_0_1_in_one_line(tmp_path) -> None:
    out = tmp_path / "data"
    proc = subprocess.run([sys.executable, "-m", "pipeline", "collect", "--shift-views", "1.5",
                           "--out", str(out)], capture_output=True, text=True)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "shift_views" in proc.stderr
    assert not out.exists()


def test_interleave_keeps_every_prefix_mixed() -> None:
    from pipeline.data.collect import interleave

    assert interleave([["a1", "a2", "a3"], ["b1"], ["c1", "c2"]]) == [
        "a1", "b1", "c1", "a2", "c2", "a3"]
