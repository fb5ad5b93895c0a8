"""Top-down view, measurements, the rig / sensor-source adapters and the render CLI."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from networks.routing.plan import DenseRoute, RoadOption, RouteSpec
from sensors.bev import lidar_bev_counts
from sensors.config import TopDownConfig
from sensors.measurements import METRES_PER_DEG_LAT, carla_compass, measure
from sensors.rig import RouteSensorSource, SensorRig
from sensors.synthetic import ego_state
from sensors.topdown import TopDownClass, topdown_classes
from sumo_bridge.snapshot import ActorKind, Actors, Snapshot
from tests.test_sensors import _road

REPO_ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def _snap(ego_xy, yaw, actors: list[tuple[float, float, int]] = (), tick: int = 0,
          speed: float = 0.0) -> Snapshot:
    """Actors as (world x, world y, ActorKind): cars 4 x 2 x 1.5 m, walkers 0.5 x 0.5 x 1.8 m."""
    n = len(actors)
    a = np.array(actors, dtype=np.float64).reshape(n, 3)
    kind = a[:, 2].astype(np.int64)
    size = np.where((kind == ActorKind.PEDESTRIAN)[:, None], [0.5, 0.5, 1.8], [4.0, 2.0, 1.5])
    return Snapshot(tick=tick, time_s=tick * 0.05, ego=ego_state(np.array(ego_xy), yaw, speed),
                    actors=Actors(tuple(f"a{i}" for i in range(n)), kind, a[:, :2], np.zeros(n),
                                  np.zeros(n), size, ("",) * n, np.zeros(n, np.int64)),
                    signal_state=np.zeros(0, np.int64))


def test_topdown_puts_things_where_the_convention_says() -> None:
    # Ego at (100, 0) facing north across the east-west road. Ego-frame (x fwd, y left)
    # (8, 2) is world (98, 8); (0, -5) is world (105, 0). 4 px/m, ego at pixel (128, 128):
    # row = 128 - 4 x, column = 128 - 4 y.
    snap = _snap((100.0, 0.0), math.pi / 2, [(98.0, 8.0, ActorKind.VEHICLE),
                                               (105.0, 0.0, ActorKind.PEDESTRIAN)])
    cls = topdown_classes(snap, _road(), TopDownConfig())
    assert cls[128, 128] == TopDownClass.EGO
    assert cls[96, 120] == TopDownClass.VEHICLE
    assert cls[128, 148] == TopDownClass.PEDESTRIAN
    assert cls[128, 30] == TopDownClass.ROAD  # 24.5 m left = world x 75.5 on the road
    assert cls[60, 128] == TopDownClass.TERRAIN  # 17 m ahead = world y 17, off the road


def test_measurements_speed_compass_gnss() -> None:
    north = measure(_snap((10.0, 2000.0), math.pi / 2, speed=3.5))
    assert north.speed_mps == 3.5 and north.compass_rad == pytest.approx(math.pi / 2)
    assert carla_compass(math.pi / 2) == pytest.approx(0.0)  # CARLA: 0 facing north
    assert carla_compass(0.0) == pytest.approx(math.pi / 2)  # east: clockwise quarter turn
    assert north.latitude_deg == pytest.approx(2000.0 / METRES_PER_DEG_LAT)
    a = measure(_snap((0.0, 0.0), 0.0), np.random.default_rng(1), gnss_noise_std_m=2.0)
    b = measure(_snap((0.0, 0.0), 0.0), np.random.default_rng(1), gnss_noise_std_m=2.0)
    np.testing.assert_array_equal(a.gnss_xy, b.gnss_xy)
    assert np.linalg.norm(a.gnss_xy) > 0.0


def test_rig_combines_both_halves_of_the_revolution() -> None:
    rig, road = SensorRig(image_px=128, bev_px=128), _road()
    prev, cur = _snap((0.0, 0.0), 0.0, tick=0), _snap((0.0, 0.0), 0.0, tick=1)
    counts = rig.lidar_counts(prev, cur, road, np.random.default_rng(0))
    assert counts.shape == (2, 128, 128) and counts.dtype == np.uint8
    assert counts[1].sum() == 0
    assert counts[0][:, :64].sum() > 100 and counts[0][:, 64:].sum() > 100  # left and right
    assert rig.camera(cur, road).shape == (128, 128, 3)


def _straight_route() -> DenseRoute:
    x = np.arange(0.0, 200.0)
    commands = np.where(x >= 120, RoadOption.LEFT, RoadOption.LANEFOLLOW).astype(np.int64)
    spec = RouteSpec("r", "road", np.array([[0.0, -1.75], [199.0, -1.75]]), np.zeros(2))
    return DenseRoute(spec, np.stack([x, np.full_like(x, -1.75)], 1), np.zeros_like(x),
                      ("e_0",) * len(x), commands, x.copy(), ("e",))


def test_sensor_source_gives_the_next_plan_node_as_target() -> None:
    source = RouteSensorSource(_straight_route(), _road(), SensorRig(),
                               np.random.default_rng(0))
    frame = source(_snap((0.0, -1.75), 0.0, tick=0, speed=2.0), 0)
    # Plan (the Leaderboard's downsample_route, 1 m spacing): 0, 52 (the first point past
    # 50 m travelled), 104, 120 (the command change), 172, 199; from x = 0 the
    # RoutePlanner(4, 50) aims at the node after the first: 52 m ahead.
    np.testing.assert_allclose(frame.target_point, [52.0, 0.0], atol=1e-9)
    assert frame.command == RoadOption.LANEFOLLOW and frame.speed_mps == 2.0
    assert frame.camera.shape == (256, 256, 3) and frame.lidar_bev.shape == (2, 256, 256)
    assert frame.lidar_bev.dtype == np.float32 and frame.lidar_bev.max() <= 1.0
    for tick, x in enumerate(np.arange(4.0, 119.0, 4.0), start=1):  # drive along
        late = source(_snap((x, -1.75), 0.0, tick=tick), tick)
    # At x = 116 the node at 120 m is within 4 m: the target moves to the 172 m node.
    np.testing.assert_allclose(late.target_point, [172.0 - 116.0, 0.0], atol=1e-9)
    assert late.command == RoadOption.LEFT


def test_sensor_source_renders_the_camera_only_on_the_ticks_the_agent_reads_it() -> None:
    from sensors.camera import render_camera

    rig = SensorRig()
    source = RouteSensorSource(_straight_route(), _road(), rig, np.random.default_rng(0),
                               reads_camera=lambda tick: tick % 2 == 0)
    snaps = [_snap((x, -1.75), 0.0, tick=t) for t, x in enumerate((0.0, 3.0, 6.0))]
    frames = [source(snap, t) for t, snap in enumerate(snaps)]
    assert frames[1].camera is frames[0].camera  # tick 1: the network does not look
    for frame, snap in ((frames[0], snaps[0]), (frames[2], snaps[2])):
        np.testing.assert_array_equal(frame.camera,
                                      render_camera(snap, _road(), rig.camera_config))
    assert not np.array_equal(frames[2].camera, frames[0].camera)  # the car moved 6 m
    assert frames[1].lidar_bev is not frames[0].lidar_bev  # the LiDAR still runs each tick


def test_bev_counts_of_a_single_half_leave_the_right_side_empty() -> None:
    from sensors.config import BevConfig, LidarConfig
    from sensors.lidar import lidar_sweep

    pts = lidar_sweep(_snap((0.0, 0.0), 0.0), _road(), LidarConfig(),
                      np.random.default_rng(0), phase=0)
    counts = lidar_bev_counts(pts, BevConfig())
    assert counts[0][:, :128].sum() > 100 and counts[0][:, 129:].sum() == 0


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=300)


def test_render_cli_errors_are_one_line(tmp_path) -> None:
    bad = _cli("render", "--town", "NoSuchTown", "--out", str(tmp_path))
    assert bad.returncode == 2 and "NoSuchTown" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and "Traceback" not in bad.stderr
    neg = _cli("render", "--seconds", "-1", "--out", str(tmp_path))
    assert neg.returncode == 2 and "--seconds" in neg.stderr


@pytest.mark.sumo
@pytest.mark.slow
def test_render_cli_writes_pictures(tmp_path) -> None:
    done = _cli("render", "--town", "Town03", "--seed", "1", "--seconds", "2",
                "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    for kind in ("camera", "lidar", "topdown"):
        assert len(list((tmp_path / kind).glob("*.png"))) == 4  # 2 Hz for 2 s
    assert (tmp_path / "contact_sheet.png").stat().st_size > 10_000
