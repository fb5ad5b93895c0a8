"""The learned driving agent: TransFuser on the rendered sensors, PID control every tick.

As TransFuser's cvpr2021 ``transfuser_agent.py``: zero control at tick 0, the network on
every tick up to 4 and then on every second tick (10 Hz at the 20 Hz simulation,
:func:`network_runs`); the PID controllers of :mod:`model.controller` run every tick from
tick 1 on the latest predicted waypoints, with ``control_pid``'s steering (no heading error
at a standstill, its unwrapped aim angle) and its 0.1 m/s brake speed.

One departure, behind its own option: a creep controller (TransFuser's 2022 agent,
``CreepConfig.enabled``, on by default) breaks the standstill that imitation learns: after
55 s standing it applies throttle for 1 s if nothing is right in front.
``sensor_resolution`` tells the rollout at which size to render.

The network itself is a :class:`WaypointPredictor`: in this process a
:class:`model.inference.WaypointNet` (a fixed graph at a fixed batch shape), or one that
answers for several routes at once in another process (pipeline.evaluation.lockstep);
both give a route the same waypoints to the bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, cast

import numpy as np
import numpy.typing as npt

from model.agents import AgentInput, NetInput
from model.config import ModelConfig, SensorResolution
from model.controller import ControllerConfig, WaypointController
from networks.routing.plan import DenseRoute
from sumo_bridge.snapshot import Control

if TYPE_CHECKING:  # torch loads only where a network runs: not in lockstep route processes
    from model.transfuser import TransFuser

NETWORK_EVERY_TICKS = 2  # TransFuser agent: inference every 2nd tick, PID every tick
NETWORK_EVERY_TICK_UNTIL = 4  # cvpr2021 agent: `self.step % 2 == 0 or self.step <= 4`
# The paper's TransFuser (cvpr2021) brakes when its waypoints ask for under 0.1 m/s. The
# 2022 agent's 0.4 (model/controller.py's default, which the expert keeps) holds a student
# standing at a green light: its start-up waypoints there ask for 0.1-0.4 m/s.
STUDENT_BRAKE_SPEED_MPS = 0.1
INFERENCE_THREADS = 1  # evaluation runs one agent per process, one process per core
# Creep controller of TransFuser's 2022 agent: imitation learns "standing -> keep standing"
# (a third of the expert's frames stand still), so after standing this long the agent
# pushes forward briefly unless the LiDAR sees something right in front.
STUCK_SPEED_MPS = 0.1  # "standing", as the Leaderboard's agent-blocked test
CREEP_AFTER_TICKS = 1100  # TransFuser 2022 stuck_threshold: 55 s, longer than a red light
CREEP_TICKS = 20  # TransFuser 2022 creep_duration
CREEP_THROTTLE = 0.4  # TransFuser 2022 creep_throttle
BEV_AHEAD_M, BEV_SIDE_M = 32.0, 16.0  # BEV extent in front of the LiDAR and to each side
SAFETY_BOX_M = (1.5, 6.0, 1.2)  # ours: x from, x to (ahead of the LiDAR), half width [m]
SAFETY_BOX_MIN_POINTS = 0.4  # BEV above-ground channel sum (counts / 5) that blocks creeping


@dataclass(frozen=True, slots=True)
class CreepConfig:
    """When the agent creeps: after ``after_ticks`` ticks below ``stuck_speed_mps`` it
    applies ``throttle`` for ``ticks`` ticks, unless obstacles fill the safety box."""

    enabled: bool = True
    after_ticks: int = CREEP_AFTER_TICKS
    ticks: int = CREEP_TICKS
    throttle: float = CREEP_THROTTLE
    stuck_speed_mps: float = STUCK_SPEED_MPS

    def __post_init__(self) -> None:
        if self.after_ticks < 1 or self.ticks < 1 or not 0.0 < self.throttle <= 1.0:
            raise ValueError("creep after_ticks and ticks must be >= 1, throttle in (0, 1]")


def obstacle_ahead(lidar_bev: npt.NDArray[np.float32]) -> bool:
    """Whether above-ground LiDAR returns (channel 1 of the (2, H, W) BEV, row 0 = 32 m
    ahead, column 0 = 16 m left) fill the safety box right in front of the ego."""
    rows_per_m = lidar_bev.shape[-2] / BEV_AHEAD_M
    cols_per_m = lidar_bev.shape[-1] / (2.0 * BEV_SIDE_M)
    near, far, half = SAFETY_BOX_M
    r0, r1 = int((BEV_AHEAD_M - far) * rows_per_m), int(np.ceil((BEV_AHEAD_M - near) * rows_per_m))
    c0 = int((BEV_SIDE_M - half) * cols_per_m)
    c1 = int(np.ceil((BEV_SIDE_M + half) * cols_per_m))
    return float(lidar_bev[1, r0:r1, c0:c1].sum()) >= SAFETY_BOX_MIN_POINTS


def network_runs(tick: int) -> bool:
    """Whether the cvpr2021 agent runs its network at ``tick`` (0 = the route's first):
    not at tick 0 (zero control), at every tick up to 4, then at every second tick."""
    return tick > 0 and (tick <= NETWORK_EVERY_TICK_UNTIL or tick % NETWORK_EVERY_TICKS == 0)


class WaypointPredictor(Protocol):
    """The network as the agent uses it: the model's config and waypoints (4, 2) [m] for
    each of a list of samples."""

    config: ModelConfig

    def predict(self, samples: Sequence[NetInput]) -> list[npt.NDArray[np.float64]]: ...


class TransFuserAgent:
    """Agent protocol (model/agents.py): privileged=False, needs_sensors=True. ``model`` is
    a TransFuser (run here through a WaypointNet) or any WaypointPredictor."""

    privileged = False
    needs_sensors = True

    def __init__(self, model: TransFuser | WaypointPredictor,
                 controller: ControllerConfig | None = None,
                 creep: CreepConfig | None = None) -> None:
        if hasattr(model, "predict"):
            self.net: WaypointPredictor = cast("WaypointPredictor", model)
        else:
            from model.inference import WaypointNet

            self.net = WaypointNet(cast("TransFuser", model))
        self.sensor_resolution: SensorResolution = self.net.config.sensors
        self.controller = WaypointController(controller or ControllerConfig(
            brake_speed_mps=STUDENT_BRAKE_SPEED_MPS, cvpr2021_steering=True))
        self.creep = creep or CreepConfig()
        self.waypoints: npt.NDArray[np.float64] | None = None  # (4, 2) [m] ego frame
        self._ticks = 0
        self._stuck_ticks = 0
        self._creep_left = 0

    def reset(self, route: DenseRoute, rng: np.random.Generator) -> None:
        self.controller.reset()
        self.waypoints = None
        self._ticks = self._stuck_ticks = self._creep_left = 0

    def reads_camera(self, tick: int) -> bool:
        """Whether :meth:`act` looks at the camera at ``tick``: only when the network runs
        (the sensor source renders it then and hands the last image in between)."""
        return network_runs(tick)

    def reads_lidar(self, tick: int) -> bool:
        """Whether :meth:`act` looks at the LiDAR BEV at ``tick``: when the network runs,
        and whenever the creep controller may run or runs (it checks the BEV for what is
        right in front)."""
        cfg = self.creep
        creeping = cfg.enabled and (self._creep_left > 0
                                    or self._stuck_ticks + 1 > cfg.after_ticks)
        return network_runs(tick) or creeping

    def act(self, observation: AgentInput) -> Control:
        frame = observation.sensors
        if frame is None:
            raise ValueError("TransFuserAgent needs sensors, the rollout gave none")
        tick = self._ticks
        self._ticks += 1
        if network_runs(tick):
            self.waypoints = self.predict(frame.camera, frame.lidar_bev, frame.target_point,
                                          frame.speed_mps)
        if self.waypoints is None:  # tick 0: the original returns zero control
            control = Control(steer=0.0, throttle=0.0, brake=0.0)
        else:
            control = self.controller.from_waypoints(self.waypoints, frame.speed_mps)
        return self._creep(control, frame.speed_mps, frame.lidar_bev)

    def _creep(self, control: Control, speed_mps: float,
               lidar_bev: npt.NDArray[np.float32]) -> Control:
        cfg = self.creep
        if not cfg.enabled:
            return control
        self._stuck_ticks = self._stuck_ticks + 1 if speed_mps < cfg.stuck_speed_mps else 0
        if self._stuck_ticks > cfg.after_ticks:
            self._creep_left, self._stuck_ticks = cfg.ticks, 0
        if self._creep_left <= 0:
            return control
        self._creep_left -= 1
        if obstacle_ahead(lidar_bev):
            return control
        return Control(steer=control.steer, throttle=cfg.throttle, brake=0.0)

    def predict(
        self,
        camera: npt.NDArray[np.uint8],
        lidar_bev: npt.NDArray[np.float32],
        target_point: npt.NDArray[np.floating],
        speed_mps: float,
    ) -> npt.NDArray[np.float64]:
        """Waypoints (4, 2) [m] ego frame from camera (H, W, 3) uint8, BEV (2, H, W) in
        [0, 1], target point (2,) [m] ego frame and speed [m/s]."""
        return self.net.predict([NetInput(camera, lidar_bev, target_point, speed_mps)])[0]


CheckpointKey = tuple[str, int, int]
_NETS: dict[CheckpointKey, WaypointPredictor] = {}  # the last checkpoint's network


def load_agent(path: Path | str, *, threads: int | None = INFERENCE_THREADS) -> TransFuserAgent:
    """A TransFuserAgent from a checkpoint file (CheckpointError if it is bad). ``threads``
    sets torch's intra-op threads for this process (None leaves it)."""
    import torch

    if threads is not None:
        torch.set_num_threads(threads)
    return TransFuserAgent(load_net(path))


def load_net(path: Path | str) -> WaypointPredictor:
    """The driving network of a checkpoint file (a :class:`model.inference.WaypointNet`;
    CheckpointError if the file is bad). The last one loaded is kept, so that a process
    driving route after route (or group after group, pipeline.evaluation.lockstep) with
    one checkpoint builds its graph once."""
    from model.checkpoint import load_model
    from model.inference import WaypointNet

    key = _checkpoint_key(Path(path))
    net = _NETS.get(key) if key is not None else None
    if net is None:
        model, _ = load_model(path)
        net = WaypointNet(model)
        _NETS.clear()
        if key is not None:
            _NETS[key] = net
    return net


def _checkpoint_key(path: Path) -> CheckpointKey | None:
    """Which file, as it is now: resolved path, modification time and size."""
    try:
        stat = path.stat()
    except OSError:
        return None  # load_model names the problem
    return str(path.resolve()), stat.st_mtime_ns, stat.st_size
