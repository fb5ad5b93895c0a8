"""CARLA Leaderboard 1.0 agents run unchanged: their own ``import carla`` and base class,
the sensors they ask for in CARLA's layout and frame, the GPS plan, and bad agents that
fail one route with their exception instead of the batch."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from networks.frames import carla_to_gps, yaw_to_compass
from networks.routing.planner import plan_route
from pipeline.evaluation.batch import evaluate_routes
from pipeline.leaderboard.sensors import Mount, SensorSpecError, SensorSuite, _to_sensor_frame
from pipeline.rollout import Rollout
from pipeline.routes.generate import generate_routes
from pipeline.routes.leaderboard import load_specs, write_routes
from sensors.camera import render_camera
from sensors.config import CameraConfig
from tests.conftest import CARLA_MAPS, CARLA_ROUTES, REPO, needs_shared

EXAMPLES = REPO / "examples" / "leaderboard"
QUIET = {"vehicles": 0, "pedestrians": 0, "scenario_rate_per_km": 0.0}


def test_gps_and_compass_are_the_leaderboards_numbers():
    lat, lon, z = carla_to_gps(0.0, 0.0, 100.0, 50.0, 1.5)
    # one degree is 111 319.49 m at the equator; CARLA's y points south
    assert lon == pytest.approx(100.0 / 111319.49, rel=1e-6)
    assert lat == pytest.approx(-50.0 / 111319.49, rel=1e-4)
    assert z == 1.5
    assert carla_to_gps(49.0, 8.0, 0.0, 0.0)[:2] == pytest.approx((49.0, 8.0), abs=1e-9)
    for yaw_deg, compass_deg in ((90, 0), (0, 90), (-90, 180), (180, 270)):
        assert math.degrees(yaw_to_compass(math.radians(yaw_deg))) == pytest.approx(compass_deg)


def test_lidar_points_are_in_carlas_left_handed_sensor_frame():
    point = np.array([[10.0, 2.0, 0.0, 0.9]], np.float32)  # ego frame: 10 m ahead, 2 m left
    ahead = Mount(1.3, 0.0, 2.5, 0.0, 0.0, 0.0)
    assert _to_sensor_frame(point, ahead)[0] == pytest.approx([8.7, -2.0, -2.5, 0.9], abs=1e-5)
    # TransFuser's LiDAR is turned yaw -90 in CARLA (to the left): the ego's left is its
    # x, the ego's front its right (+y)
    left = Mount(1.3, 0.0, 2.5, 90.0, 0.0, 0.0)
    assert _to_sensor_frame(point, left)[0] == pytest.approx([2.0, 8.7, -2.5, 0.9], abs=1e-5)


@pytest.fixture(scope="module")
def driven():
    """A Town05 rollout 150 ticks in (the expert drives), for sensor readings."""
    from pipeline.expert.agent import ExpertAgent

    route = plan_route(generate_routes("Town05", "short", 1, 3)[0])
    agent = ExpertAgent()
    with Rollout(route, seed=0, agent=agent) as rollout:
        for _ in range(150):
            rollout.step(agent.act(rollout.observation))
        yield rollout


@pytest.mark.sumo
def test_a_leaderboard_front_camera_holds_transfusers_crop(driven):
    """TransFuser's 400 x 300, 100 deg camera as a Leaderboard spec: its pixels at the
    crop window are our 256 px crop's (BGRA for RGB); the sky's shading may differ."""
    spec = {"type": "sensor.camera.rgb", "id": "rgb", "x": 1.3, "y": 0.0, "z": 2.3,
            "roll": 0.0, "pitch": 0.0, "yaw": 0.0, "width": 400, "height": 300, "fov": 100}
    suite = SensorSuite([spec], (0.0, 0.0), (0.0, 0.0), np.random.default_rng(0))
    frame, image = suite.read(driven.snapshot, driven.geometry)["rgb"]
    assert frame == driven.snapshot.tick
    assert image.shape == (300, 400, 4) and image.dtype == np.uint8
    assert np.all(image[..., 3] == 255)
    crop = render_camera(driven.snapshot, driven.geometry, CameraConfig())
    ground = slice(140, 256)  # below the horizon (row 128 of the crop)
    ours = crop[ground].astype(int)
    theirs = image[22:278, 72:328][ground][..., 2::-1].astype(int)  # BGR -> RGB
    diff = np.abs(ours - theirs).max(axis=2)
    assert np.mean(diff) < 2.0 and np.mean(diff > 40) < 0.01


@pytest.mark.sumo
def test_a_camera_turned_right_sees_what_lies_right(driven):
    """CARLA's yaw is clockwise: yaw +90 looks right. Its image is the view of our
    camera turned -90 deg (counter-clockwise positive)."""
    spec = {"type": "sensor.camera.rgb", "id": "right", "x": 0.0, "y": 0.0, "z": 2.0,
            "roll": 0.0, "pitch": 0.0, "yaw": 90.0, "width": 128, "height": 128, "fov": 90}
    suite = SensorSuite([spec], (0.0, 0.0), (0.0, 0.0), np.random.default_rng(0))
    image = suite.read(driven.snapshot, driven.geometry)["right"][1][..., 2::-1]
    ours = render_camera(driven.snapshot, driven.geometry, CameraConfig(
        width_px=128, height_px=128, hfov_deg=90, mount_x_m=0.0, mount_z_m=2.0,
        yaw_deg=-90.0, crop_top_px=0, crop_left_px=0, crop_px=128, output_px=128))
    left = render_camera(driven.snapshot, driven.geometry, CameraConfig(
        width_px=128, height_px=128, hfov_deg=90, mount_x_m=0.0, mount_z_m=2.0,
        yaw_deg=90.0, crop_top_px=0, crop_left_px=0, crop_px=128, output_px=128))
    assert np.array_equal(image, ours)
    assert not np.array_equal(image, left)


@pytest.mark.sumo
def test_every_sensor_reads_as_carla_delivers_it(driven):
    specs = [
        {"type": "sensor.lidar.ray_cast", "id": "lidar", "x": 1.3, "y": 0.0, "z": 2.5,
         "roll": 0.0, "pitch": 0.0, "yaw": -90.0},
        {"type": "sensor.other.gnss", "id": "gps", "x": 0.0, "y": 0.0, "z": 0.0},
        {"type": "sensor.other.imu", "id": "imu", "x": 0.0, "y": 0.0, "z": 0.0,
         "roll": 0.0, "pitch": 0.0, "yaw": 0.0},
        {"type": "sensor.speedometer", "id": "speed", "reading_frequency": 20},
    ]
    suite = SensorSuite(specs, (0.0, 0.0), (0.0, 0.0), np.random.default_rng(0))
    data = suite.read(driven.snapshot, driven.geometry)
    ego = driven.snapshot.ego
    points = data["lidar"][1]
    assert points.dtype == np.float32 and points.ndim == 2 and points.shape[1] == 4
    assert len(points) > 5000  # half a revolution of 64 channels
    assert np.percentile(points[:, 2], 5) == pytest.approx(-2.5, abs=0.1)  # the road
    lat, lon, _ = data["gps"][1]
    assert lon * 111319.49 == pytest.approx(ego.position[0], abs=3.0)  # 5e-6 deg noise
    assert lat * 111319.49 == pytest.approx(ego.position[1], abs=3.0)  # north: our +y
    imu = data["imu"][1]
    assert imu.shape == (7,) and imu[2] == pytest.approx(9.81, abs=0.1)
    assert imu[6] == pytest.approx(yaw_to_compass(ego.yaw_rad), abs=0.01)
    assert data["speed"][1] == {"speed": pytest.approx(ego.speed_mps)}


def test_unknown_sensor_types_and_duplicate_ids_are_named():
    rng = np.random.default_rng(0)
    with pytest.raises(SensorSpecError, match=r"sensor\.camera\.depth.*sensor\.other\.radar "
                                              r"\(radar is not simulated\)"):
        SensorSuite([{"type": "sensor.camera.depth", "id": "a"},
                     {"type": "sensor.other.radar", "id": "b"}], (0, 0), (0, 0), rng)
    with pytest.raises(SensorSpecError, match="duplicated: gps"):
        SensorSuite([{"type": "sensor.other.gnss", "id": "gps"},
                     {"type": "sensor.speedometer", "id": "gps"}], (0, 0), (0, 0), rng)


CHECKER = '''
import json, math
import numpy as np
import carla
from leaderboard.autoagents import autonomous_agent

def get_entry_point():
    return "Checker"

class Checker(autonomous_agent.AutonomousAgent):
    def setup(self, path_to_conf_file):
        self.out = json.load(open(path_to_conf_file))["out"]
        self.seen = {"ticks": 0, "setup": path_to_conf_file}

    def sensors(self):
        return [{"type": "sensor.camera.rgb", "id": "rgb", "x": 1.3, "y": 0.0, "z": 2.3,
                 "roll": 0.0, "pitch": 0.0, "yaw": 0.0, "width": 160, "height": 90, "fov": 100},
                {"type": "sensor.other.gnss", "id": "gps", "x": 0.0, "y": 0.0, "z": 0.0},
                {"type": "sensor.other.imu", "id": "imu", "x": 0.0, "y": 0.0, "z": 0.0,
                 "roll": 0.0, "pitch": 0.0, "yaw": 0.0},
                {"type": "sensor.speedometer", "id": "speed", "reading_frequency": 20}]

    def set_global_plan(self, gps, world):
        super().set_global_plan(gps, world)
        self.seen["dense"] = len(world)
        self.seen["kept"] = len(self._global_plan)
        first = world[0][0]
        self.seen["first_xy_yaw"] = [first.location.x, first.location.y, first.rotation.yaw]
        self.seen["first_gps"] = [gps[0][0]["lat"], gps[0][0]["lon"]]
        self.seen["options"] = sorted({int(o) for _, o in world})

    def run_step(self, input_data, timestamp):
        if self.seen["ticks"] == 0:
            self.seen["timestamp"] = timestamp
            self.seen["keys"] = sorted(input_data)
            self.seen["frames"] = sorted({v[0] for v in input_data.values()})
            self.seen["rgb"] = list(input_data["rgb"][1].shape) + [str(input_data["rgb"][1].dtype)]
            self.seen["gps"] = list(input_data["gps"][1][:2])
            self.seen["compass"] = float(input_data["imu"][1][-1])
        self.seen["ticks"] += 1
        return carla.VehicleControl(throttle=0.0, steer=0.0, brake=1.0)

    def destroy(self):
        json.dump(self.seen, open(self.out, "w"))
'''


@pytest.mark.sumo
def test_a_leaderboard_agent_gets_its_config_plan_and_sensors(tmp_path):
    agent = tmp_path / "checker.py"
    agent.write_text(CHECKER)
    conf = tmp_path / "conf.json"
    conf.write_text(json.dumps({"out": str(tmp_path / "seen.json")}))
    routes = tmp_path / "routes.xml"
    write_routes(routes, generate_routes("Town05", "short", 1, 2))
    summary = evaluate_routes(f"leaderboard:{agent}", routes, out=tmp_path / "eval",
                              agent_config=str(conf),
                              rollout_config=_quiet(max_time_s=2.0))
    assert summary["failed_runs"]["count"] == 0
    seen = json.loads((tmp_path / "seen.json").read_text())
    assert seen["setup"] == str(conf)
    assert seen["keys"] == ["gps", "imu", "rgb", "speed"] and len(seen["frames"]) == 1
    assert seen["rgb"] == [90, 160, 4, "uint8"]
    assert seen["timestamp"] == pytest.approx(0.05)
    assert seen["ticks"] >= 39
    assert 0 < seen["kept"] < seen["dense"] / 5  # downsampled to ~50 m and the turns
    assert 4 in seen["options"]  # LANEFOLLOW, CARLA's value
    x, y, yaw = seen["first_xy_yaw"]
    lat, lon = seen["first_gps"]
    assert lon * 111319.49 == pytest.approx(x, abs=0.01)
    assert -lat * 111319.49 == pytest.approx(y, abs=0.05)  # CARLA's y points south
    assert seen["gps"] == pytest.approx([lat, lon], abs=3e-5)  # the ego starts there
    assert math.degrees(seen["compass"]) % 360 == pytest.approx((yaw + 90) % 360, abs=3)


def _quiet(**kw):
    from pipeline.rollout import RolloutConfig

    return RolloutConfig(**QUIET, **kw)


BROKEN = '''
import carla
from leaderboard.autoagents import autonomous_agent

def get_entry_point():
    return "Broken"

class Broken(autonomous_agent.AutonomousAgent):
    def sensors(self):
        return [{"type": "sensor.speedometer", "id": "speed"}]

    def run_step(self, input_data, timestamp):
        return 1 / 0
'''


@pytest.mark.sumo
def test_an_exception_in_run_step_fails_its_route_and_names_it(tmp_path):
    agent = tmp_path / "broken.py"
    agent.write_text(BROKEN)
    routes = tmp_path / "routes.xml"
    write_routes(routes, generate_routes("Town05", "short", 1, 2))
    # its first run_step raises: as the Leaderboard's "Agent crashed", the route is scored
    # with what it had, nothing
    summary = evaluate_routes(f"leaderboard:{agent}", routes, out=tmp_path / "eval",
                              rollout_config=_quiet(max_time_s=2.0))
    assert summary["failed_runs"]["by_status"] == {"failed_agent": 1}
    assert summary["driving_score"] == summary["route_completion"] == 0.0
    record = json.loads(next((tmp_path / "eval" / "records").glob("*.json")).read_text())
    assert record["status"] == "failed_agent" and record["end_reason"] == "agent_crashed"
    assert record["error"].endswith("Broken.run_step raised ZeroDivisionError: division by zero")


@pytest.mark.parametrize("spec, message", [
    ("leaderboard:nowhere/agent.py", "nowhere/agent.py not found"),
    ("leaderboard:{dummy}:NoSuchAgent", "has no class 'NoSuchAgent'"),
    ("leaderboard:no_such_package.agent", "no module no_such_package.agent"),
])
def test_bad_leaderboard_specs_are_one_line_errors(tmp_path, spec, message):
    spec = spec.format(dummy=EXAMPLES / "dummy_agent.py")
    routes = tmp_path / "routes.xml"
    write_routes(routes, generate_routes("Town05", "short", 1, 2))
    done = subprocess.run([sys.executable, "-m", "pipeline", "evaluate", "--agent", spec,
                           "--routes", str(routes), "--out", str(tmp_path / "eval")],
                          capture_output=True, text=True, cwd=REPO)
    assert done.returncode != 0
    assert message in done.stderr and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


@pytest.mark.sumo
def test_the_leaderboards_dummy_agent_stands_still(tmp_path):
    routes = tmp_path / "routes.xml"
    write_routes(routes, generate_routes("Town05", "short", 1, 2))
    summary = evaluate_routes(f"leaderboard:{EXAMPLES / 'dummy_agent.py'}", routes,
                              out=tmp_path / "eval", rollout_config=_quiet(max_time_s=1.0))
    assert summary["failed_runs"]["count"] == 0 and summary["route_completion"] < 2.0


@pytest.mark.sumo
@needs_shared
def test_a_gps_agent_drives_a_carla_route_in_an_imported_carla_town(tmp_path):
    """The example agent follows its GPS plan through CARLA's own Town01 (no traffic): the
    route file's CARLA coordinates, the net's offset and georeference, the compass and
    the steering sign all have to agree for it to finish."""
    from networks import registry

    registry.import_town("LbTown01", sumo_net=CARLA_MAPS / "Town01.net.xml")
    specs = load_specs(CARLA_ROUTES / "routes_town01_short.xml", "LbTown01")[:1]
    routes = tmp_path / "routes.xml"
    write_routes(routes, specs)
    summary = evaluate_routes(f"leaderboard:{EXAMPLES / 'gps_agent.py'}", routes,
                              out=tmp_path / "eval", town="LbTown01",
                              rollout_config=_quiet())
    assert summary["route_completion"] > 99.0, summary["routes"]
    assert summary["per_km"]["outside_lanes"] == 0.0
    assert summary["per_km"]["route_deviation"] == 0.0
