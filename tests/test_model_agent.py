"""The learned agent: the cvpr2021 agent's tick schedule and control_pid, loads from a
checkpoint, refuses wrong sensor sizes; the constant-throttle baseline."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from model.agent import TransFuserAgent, load_agent
from model.agents import AgentInput
from model.baselines import ConstantThrottleAgent, make_baseline
from model.checkpoint import save_checkpoint
from model.config import ModelConfig
from model.controller import WaypointController
from model.errors import CheckpointError
from model.inference import WaypointNet
from model.transfuser import build_model
from networks.routing.plan import RoadOption
from sensors.frame import SensorFrame
from sumo_bridge.snapshot import Control
from tests.conftest import TINY


def _frame(rng: np.random.Generator, speed: float, px: int = 64) -> AgentInput:
    frame = SensorFrame(
        camera=rng.integers(0, 255, (px, px, 3), dtype=np.uint8),
        lidar_bev=rng.random((2, 64, 64), dtype=np.float32),
        speed_mps=speed, compass_rad=0.0, target_point=np.array([20.0, 3.0]),
        command=RoadOption.LANEFOLLOW,
    )
    return AgentInput(tick=0, time_s=0.0, sensors=frame, snapshot=None, geometry=None, route=None)


@pytest.fixture(scope="module")
def model() -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model(ModelConfig.from_dict(TINY))


def test_student_moves_off_on_cautious_start_up_waypoints(model: torch.nn.Module) -> None:
    # Waypoints 0.1 m apart ask for 0.2 m/s: the expert's controller (0.4) would brake,
    # the student's (cvpr2021, 0.1) pulls away from a standstill.
    agent = TransFuserAgent(model)
    cautious = np.array([[0.1, 0.0], [0.2, 0.0], [0.3, 0.0], [0.4, 0.0]])
    standing = agent.controller.from_waypoints(cautious, 0.0)
    assert standing.brake == 0.0 and standing.throttle > 0.0
    assert WaypointController().from_waypoints(cautious, 0.0).brake == 1.0


def test_tick_schedule_of_the_cvpr2021_agent(model: torch.nn.Module) -> None:
    # transfuser_agent.py: step 0 returns zero control (step < seq_len); the network runs
    # at `step % 2 == 0 or step <= 4`; control_pid runs on every later step.
    net = WaypointNet(model)
    ran: list[int] = []

    class Counting:
        config = net.config

        def predict(self, samples):  # type: ignore[no-untyped-def]
            ran.append(tick)
            return net.predict(samples)

    agent = TransFuserAgent(Counting())
    rng = np.random.default_rng(0)
    reference = WaypointController(agent.controller.config)
    agent.reset(route=None, rng=rng)  # type: ignore[arg-type]
    for tick in range(10):
        control = agent.act(_frame(rng, speed=1.0 + tick))
        if tick == 0:
            assert control == Control(steer=0.0, throttle=0.0, brake=0.0)
            continue  # no PID step either
        expected = reference.from_waypoints(agent.waypoints, 1.0 + tick)
        assert control == expected  # the PID ran this tick on the latest waypoints
    assert ran == [1, 2, 3, 4, 6, 8]
    assert agent.controller.config.cvpr2021_steering  # control_pid's steering (test_controller)
    assert agent.controller.config.brake_speed_mps == 0.1  # cvpr2021's brake_speed
    assert [agent.reads_camera(t) for t in range(10)] == [
        False, True, True, True, True, False, True, False, True, False]
    assert agent.privileged is False and agent.needs_sensors is True


def test_load_agent_from_checkpoint(model: torch.nn.Module, tmp_path: Path) -> None:
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, {"model_config": model.config.to_dict(),
                           "model": model.state_dict(), "epoch": 1})
    agent = load_agent(path, threads=None)
    assert agent.sensor_resolution.camera_px == 64
    frame = _frame(np.random.default_rng(1), 2.0).sensors
    a = agent.predict(frame.camera, frame.lidar_bev, frame.target_point, 2.0)
    b = TransFuserAgent(model).predict(frame.camera, frame.lidar_bev, frame.target_point, 2.0)
    assert a.shape == (4, 2) and np.array_equal(a, b)


def test_bad_checkpoints(model: torch.nn.Module, tmp_path: Path) -> None:
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"\x00" * 100)
    with pytest.raises(CheckpointError, match="corrupt"):
        load_agent(corrupt, threads=None)
    text = tmp_path / "notes.txt"  # pickle's fallback parser trips on it with a KeyError
    text.write_text("hello\n")
    with pytest.raises(CheckpointError, match="not a weights-only torch file") as caught:
        load_agent(text, threads=None)
    assert "weights_only" not in str(caught.value)  # no advice to load it unsafely
    wider = build_model(ModelConfig.from_dict({**TINY, "width": 0.25}))
    mismatched = tmp_path / "mismatch.pt"
    save_checkpoint(mismatched, {"model_config": model.config.to_dict(),
                                 "model": wider.state_dict(), "epoch": 1})
    with pytest.raises(CheckpointError, match="does not match the model"):
        load_agent(mismatched, threads=None)
    with pytest.raises(CheckpointError, match="not found"):
        load_agent(tmp_path / "none.pt", threads=None)


def test_wrong_sensor_size_is_refused(model: torch.nn.Module) -> None:
    agent = TransFuserAgent(model)
    agent.act(_frame(np.random.default_rng(0), 1.0, px=128))  # tick 0: zero control
    with pytest.raises(ValueError, match="camera is"):
        agent.act(_frame(np.random.default_rng(0), 1.0, px=128))


def test_constant_throttle_baseline() -> None:
    agent = make_baseline("constant-throttle")
    assert isinstance(agent, ConstantThrottleAgent) and not agent.needs_sensors
    control = agent.act(AgentInput(0, 0.0, None, None, None, None))
    assert (control.steer, control.throttle, control.brake) == (0.0, 0.3, 0.0)
    with pytest.raises(ValueError):
        make_baseline("random")


def _standing_model() -> torch.nn.Module:
    """A net whose waypoints are all zero: the PID brakes (desired 0 m/s < 0.4)."""
    torch.manual_seed(0)
    net = build_model(ModelConfig.from_dict(TINY))
    torch.nn.init.zeros_(net.output.weight)
    torch.nn.init.zeros_(net.output.bias)
    return net


def _standing_frame(obstacle: bool) -> AgentInput:
    base = _frame(np.random.default_rng(0), speed=0.0)
    bev = np.zeros((2, 64, 64), np.float32)
    if obstacle:  # a wall 3-4 m ahead of the LiDAR: rows (32 - 4) * 2 .. (32 - 3) * 2
        bev[1, 56:58, 28:36] = 1.0
    frame = SensorFrame(base.sensors.camera, bev, 0.0, 0.0, base.sensors.target_point,
                        RoadOption.LANEFOLLOW)
    return AgentInput(0, 0.0, frame, None, None, None)


def test_creep_after_standing_unless_blocked() -> None:
    from model.agent import CreepConfig

    agent = TransFuserAgent(_standing_model(), creep=CreepConfig(after_ticks=6, ticks=3))
    free = _standing_frame(obstacle=False)
    controls = [agent.act(free) for _ in range(11)]
    assert controls[0] == Control(steer=0.0, throttle=0.0, brake=0.0)  # tick 0
    assert [c.brake for c in controls[1:6]] == [1.0] * 5  # the net wants to stand
    assert [c.throttle for c in controls[6:9]] == [0.4] * 3  # ticks 7-9 creep at 0.4
    assert controls[9].brake == 1.0 and controls[10].brake == 1.0  # creep over
    blocked = TransFuserAgent(_standing_model(), creep=CreepConfig(after_ticks=6, ticks=3))
    controls = [blocked.act(_standing_frame(obstacle=True)) for _ in range(11)]
    assert all(c.brake == 1.0 for c in controls[1:])
    off = TransFuserAgent(_standing_model(), creep=CreepConfig(enabled=False))
    assert [off.act(free).brake for _ in range(8)][1:] == [1.0] * 7
