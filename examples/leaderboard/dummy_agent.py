"""The smallest Leaderboard 1.0 agent: asks for every sensor type, looks at none of them,
and stands still (as the Leaderboard's own dummy agent does)."""

import carla
from leaderboard.autoagents.autonomous_agent import AutonomousAgent, Track


def get_entry_point():
    return "DummyAgent"


class DummyAgent(AutonomousAgent):
    def setup(self, path_to_conf_file):
        self.track = Track.SENSORS

    def sensors(self):
        return [
            {"type": "sensor.camera.rgb", "x": 0.7, "y": -0.4, "z": 1.60, "roll": 0.0,
             "pitch": 0.0, "yaw": 0.0, "width": 300, "height": 200, "fov": 100, "id": "Left"},
            {"type": "sensor.camera.rgb", "x": 0.7, "y": 0.4, "z": 1.60, "roll": 0.0,
             "pitch": 0.0, "yaw": 0.0, "width": 300, "height": 200, "fov": 100, "id": "Right"},
            {"type": "sensor.lidar.ray_cast", "x": 0.7, "y": 0.0, "z": 1.60, "yaw": 0.0,
             "pitch": 0.0, "roll": 0.0, "id": "LIDAR"},
            {"type": "sensor.other.gnss", "x": 0.7, "y": -0.4, "z": 1.60, "id": "GPS"},
            {"type": "sensor.other.imu", "x": 0.7, "y": -0.4, "z": 1.60, "roll": 0.0,
             "pitch": 0.0, "yaw": 0.0, "id": "IMU"},
            {"type": "sensor.speedometer", "reading_frequency": 20, "id": "SPEED"},
        ]

    def run_step(self, input_data, timestamp):
        control = carla.VehicleControl()
        control.steer, control.throttle, control.brake = 0.0, 0.0, 0.0
        control.hand_brake = False
        return control
