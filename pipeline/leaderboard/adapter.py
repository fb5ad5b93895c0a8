"""Run a CARLA Leaderboard 1.0 agent as sumodrive's Agent, as ``leaderboard_evaluator`` does.

Per route: the agent class is built with the ``--agent-config`` path (its constructor calls
``setup``), ``sensors()`` is read and each spec rendered (:mod:`.sensors`),
``set_global_plan`` receives the GPS and CARLA-world plans of the dense route (a point
about every metre, as the Leaderboard's ``interpolate_trajectory``; the base class keeps
them downsampled), then every tick ``run_step(input_data, timestamp)`` gives a
``carla.VehicleControl``; ``destroy()`` runs when the route is over, however it ended.

A spec is ``leaderboard:path/to/agent.py`` or ``leaderboard:package.module``, with
``:ClassName`` where the module has no ``get_entry_point()`` (the Leaderboard's rule for
naming the class) or another class is wanted. Exceptions from the agent become
:class:`pipeline.evaluation.agents.AgentError`: its route is recorded as failed.
"""

from __future__ import annotations

import ast
import importlib.util
import math
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np

from networks.frames import carla_to_gps, world_to_carla
from networks.routing.plan import DenseRoute, RoadOption
from pipeline.evaluation.agents import AgentError, AgentSpecError, load_module
from pipeline.leaderboard import autonomous_agent, carla_api
from pipeline.leaderboard.sensors import SensorSpecError, SensorSuite
from sumo_bridge.snapshot import SIM_STEP_S, ActorRegion, Control, EgoState

PREFIX = "leaderboard:"


def install_aliases() -> None:
    """Make ``import carla``, ``from leaderboard.autoagents import autonomous_agent`` and
    ``from agents.navigation.local_planner import RoadOption`` find the adapter's modules in
    this process (a CARLA installation's own modules are never shadowed once imported)."""
    local_planner = types.ModuleType("agents.navigation.local_planner")
    local_planner.RoadOption = RoadOption  # type: ignore[attr-defined]
    modules: dict[str, types.ModuleType] = {
        "carla": carla_api,
        "leaderboard.autoagents.autonomous_agent": autonomous_agent,
        "agents.navigation.local_planner": local_planner,
    }
    for name, module in modules.items():
        if name in sys.modules:
            continue
        sys.modules[name] = module
        parent, _, leaf = name.rpartition(".")
        while parent:  # package shells: leaderboard, leaderboard.autoagents, ...
            shell = sys.modules.get(parent)
            if shell is None:
                shell = types.ModuleType(parent)
                shell.__path__ = []
                sys.modules[parent] = shell
            setattr(shell, leaf, sys.modules[f"{parent}.{leaf}"])
            parent, _, leaf = parent.rpartition(".")


def split_spec(spec: str) -> tuple[str, str | None]:
    """``leaderboard:TARGET[:Class]`` -> (TARGET, Class or None)."""
    body = spec[len(PREFIX):]
    target, sep, name = body.rpartition(":")
    if sep and name.isidentifier() and target:
        return target, name
    return body, None


def check(spec: str) -> None:
    """Fail early, without importing the agent (its imports may be heavy): the file or
    module exists and names a class by ``get_entry_point`` or by the spec."""
    target, name = split_spec(spec)
    if target.endswith(".py"):
        path = Path(target)
        if not path.is_file():
            raise AgentSpecError(f"agent {spec}: {target} not found")
        try:
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        except (SyntaxError, UnicodeDecodeError) as exc:
            raise AgentSpecError(f"agent {spec}: {target} is not valid Python ({exc})") from None
        classes = {n.name for n in tree.body if isinstance(n, ast.ClassDef)}
        entry = any(isinstance(n, ast.FunctionDef) and n.name == "get_entry_point"
                    for n in tree.body)
        if name is not None and name not in classes:
            raise AgentSpecError(f"agent {spec}: {target} has no class {name!r}")
        if name is None and not entry:
            raise AgentSpecError(f"agent {spec}: {target} has no get_entry_point(); name the "
                                 f"class as {PREFIX}{target}:ClassName")
        return
    try:
        found = importlib.util.find_spec(target)
    except (ImportError, ValueError):
        found = None
    if found is None:
        raise AgentSpecError(f"agent {spec}: no module {target} (nor a file {target})")


class LeaderboardAgent:
    """A Leaderboard agent behind sumodrive's Agent interface. Privileged here means that
    the adapter reads the snapshot to render the agent's sensors; the agent itself gets
    only ``input_data`` and the route plans, as in CARLA."""

    privileged = True
    needs_sensors = False

    def __init__(self, spec: str, config: str | None = None) -> None:
        self.spec, self.config = spec, config
        self._agent: Any = None
        self._name = "agent"  # the class's name, for errors
        self._suite: SensorSuite | None = None
        self._t0: float | None = None

    def _class(self) -> type:
        install_aliases()
        target, name = split_spec(self.spec)
        module = load_module(target, self.spec)
        if name is None:
            entry = getattr(module, "get_entry_point", None)
            if not callable(entry):
                raise AgentSpecError(f"agent {self.spec}: {target} has no get_entry_point()")
            name = str(self._call(entry, "get_entry_point"))
        cls = getattr(module, name, None)
        if not isinstance(cls, type):
            raise AgentSpecError(f"agent {self.spec}: {target} has no class {name!r}")
        return cls

    def _call(self, fn: Any, what: str, *args: Any) -> Any:
        try:
            return fn(*args)
        except (Exception, SystemExit) as exc:  # user code: any failure is the agent's
            raise AgentError(f"{self._name}.{what} raised {type(exc).__name__}: {exc}") from None

    def reset(self, route: DenseRoute, rng: np.random.Generator) -> None:
        from networks.registry import town_files
        from pipeline.routes.leaderboard import georeference_of, net_offset_of

        cls = self._class()
        self._name = cls.__name__
        self._agent = self._call(cls, "__init__", self.config or "")
        specs = self._call(self._agent.sensors, "sensors")
        net = str(town_files(route.spec.town).net_path)
        offset, georef = net_offset_of(net), georeference_of(net)
        try:
            self._suite = SensorSuite(specs, offset, georef, rng)
        except SensorSpecError as exc:
            raise AgentSpecError(f"agent {self.spec}: {exc}") from None
        gps, world = global_plan(route, offset, georef)
        self._call(self._agent.set_global_plan, "set_global_plan", gps, world)
        self._t0 = None

    def actor_region(self, tick: int, ego: EgoState) -> ActorRegion | None:
        return self._suite.actor_region(ego) if self._suite is not None else None

    def act(self, observation: Any) -> Control:
        snapshot, geometry = observation.snapshot, observation.geometry
        if self._agent is None or self._suite is None:
            raise AgentError("the Leaderboard agent was not reset for a route")
        input_data = self._suite.read(snapshot, geometry)
        if self._t0 is None:  # GameTime starts with the route: the first step is one tick in
            self._t0 = snapshot.time_s - SIM_STEP_S
        control = self._call(self._agent.run_step, "run_step", input_data,
                             snapshot.time_s - self._t0)
        return to_control(control, self._name)

    def destroy(self) -> None:
        agent, self._agent, self._suite = self._agent, None, None
        destroy = getattr(agent, "destroy", None)
        if callable(destroy):
            self._call(destroy, "destroy")


def to_control(control: Any, owner: str) -> Control:
    """A ``carla.VehicleControl`` (or anything with its fields) as our Control: CARLA's
    steer is positive to the right, ours to the left; values are clipped to their ranges as
    CARLA does; a hand brake brakes fully."""
    try:
        steer, throttle, brake = (float(getattr(control, k)) for k in ("steer", "throttle",
                                                                         "brake"))
    except (AttributeError, TypeError, ValueError):
        raise AgentError(f"{owner}.run_step returned a {type(control).__name__}, not a "
                         "carla.VehicleControl") from None
    if not all(math.isfinite(v) for v in (steer, throttle, brake)):
        raise AgentError(f"{owner}.run_step returned a control with a non-finite value "
                         f"(steer {steer}, throttle {throttle}, brake {brake})")
    if getattr(control, "hand_brake", False):
        brake = 1.0
    return Control(steer=min(1.0, max(-1.0, -steer)), throttle=min(1.0, max(0.0, throttle)),
                   brake=min(1.0, max(0.0, brake)))


def global_plan(route: DenseRoute, net_offset: tuple[float, float],
                georeference: tuple[float, float]
                ) -> tuple[list[tuple[dict[str, float], RoadOption]],
                           list[tuple[carla_api.Transform, RoadOption]]]:
    """The dense route as the Leaderboard hands it over: (GPS dict, RoadOption) and
    (carla.Transform, RoadOption) per point, in CARLA's frame."""
    gps, world = [], []
    for (x, y), yaw, command in zip(route.points.tolist(), route.yaw_rad.tolist(),
                                    route.commands.tolist(), strict=True):
        xc, yc, yaw_c = world_to_carla(x, y, yaw, net_offset)
        option = RoadOption(int(command))
        lat, lon, z = carla_to_gps(*georeference, xc, yc, 0.0)
        gps.append(({"lat": lat, "lon": lon, "z": z}, option))
        world.append((carla_api.Transform(carla_api.Location(xc, yc, 0.0),
                                          carla_api.Rotation(yaw=yaw_c)), option))
    return gps, world
