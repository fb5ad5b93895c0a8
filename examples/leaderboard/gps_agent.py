"""A Leaderboard 1.0 agent that follows its GPS plan: an example of an agent file that runs
unchanged in CARLA's leaderboard_evaluator.py and in sumodrive
(``python -m pipeline evaluate --agent leaderboard:examples/leaderboard/gps_agent.py``).

It reads GNSS, the IMU's compass and the speedometer, steers by pure pursuit towards a
point of the dense GPS plan a few metres ahead and brakes when its LiDAR sees something
in its lane close ahead. No learning: it shows the interface, not how to drive well.
"""

import math

import carla
import numpy as np
from leaderboard.autoagents import autonomous_agent

EARTH_RADIUS_M = 6378137.0
WHEELBASE_M = 2.87
MAX_WHEEL_RAD = math.radians(70.0)  # the wheel angle at steer 1: CARLA's MKZ, and sumodrive's ego


def get_entry_point():
    return "GpsAgent"


class GpsAgent(autonomous_agent.AutonomousAgent):
    def setup(self, path_to_conf_file):
        self.track = autonomous_agent.Track.SENSORS
        self.target_speed = 6.0  # m/s
        self.dense = None
        self.index = 0

    def sensors(self):
        return [
            {"type": "sensor.other.gnss", "x": 0.0, "y": 0.0, "z": 0.0, "id": "gps"},
            {"type": "sensor.other.imu", "x": 0.0, "y": 0.0, "z": 0.0, "roll": 0.0,
             "pitch": 0.0, "yaw": 0.0, "id": "imu"},
            {"type": "sensor.speedometer", "reading_frequency": 20, "id": "speed"},
            {"type": "sensor.lidar.ray_cast", "x": 1.3, "y": 0.0, "z": 2.5, "roll": 0.0,
             "pitch": 0.0, "yaw": 0.0, "id": "lidar"},
        ]

    def set_global_plan(self, global_plan_gps, global_plan_world_coord):
        super().set_global_plan(global_plan_gps, global_plan_world_coord)
        self.scale = math.cos(math.radians(global_plan_gps[0][0]["lat"]))
        self.dense = np.array([self._metres(p["lat"], p["lon"]) for p, _ in global_plan_gps])

    def _metres(self, lat, lon):
        """GPS to local metres (east, north), the inverse of the Leaderboard's Mercator."""
        east = self.scale * EARTH_RADIUS_M * math.radians(lon)
        half = math.pi / 4 + math.radians(lat) / 2
        north = self.scale * EARTH_RADIUS_M * math.log(math.tan(half))
        return east, north

    def run_step(self, input_data, timestamp):
        lat, lon, _ = input_data["gps"][1]
        here = np.array(self._metres(lat, lon))
        heading = math.pi / 2 - input_data["imu"][1][-1]  # compass: 0 north, clockwise
        speed = input_data["speed"][1]["speed"]
        near = np.linalg.norm(self.dense[self.index:self.index + 30] - here, axis=1)
        self.index += int(np.argmin(near))
        ahead = max(4.0, 1.2 * speed)
        aim = self.dense[min(self.index + int(ahead), len(self.dense) - 1)] - here
        alpha = math.atan2(aim[1], aim[0]) - heading
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))  # left of the heading: positive
        wheel = math.atan(2.0 * WHEELBASE_M * math.sin(alpha) / max(np.linalg.norm(aim), 1.0))
        points = input_data["lidar"][1]  # x forward, y right, z up from the sensor
        close = points[(points[:, 0] > 1.5) & (points[:, 0] < 2.0 + 1.5 * speed)
                       & (np.abs(points[:, 1]) < 1.3) & (points[:, 2] > -2.0)]
        control = carla.VehicleControl()
        control.steer = float(np.clip(-wheel / MAX_WHEEL_RAD, -1.0, 1.0))  # CARLA: right +
        if len(close) > 3:
            control.throttle, control.brake = 0.0, 1.0
        else:
            control.throttle = float(np.clip(0.4 * (self.target_speed - speed), 0.0, 0.75))
        return control
