"""The expert driving real SUMO (through the rollout and the Leaderboard criteria)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from networks.routing.plan import DenseRoute
from networks.routing.planner import plan_route
from pipeline.evaluation.criteria import InfractionKind
from pipeline.evaluation.monitor import RouteMonitor
from pipeline.expert.agent import ExpertAgent
from pipeline.rollout import RolloutConfig, run_route
from pipeline.routes.generate import generate_routes
from sumo_bridge.snapshot import Control, Snapshot

EMPTY = RolloutConfig(vehicles=0, pedestrians=0, scenario_rate_per_km=0.0)


@dataclass
class Spy:
    """Records (speed, the expert's limiting reason) per tick."""

    expert: ExpertAgent
    ticks: list[tuple[float, str]] = field(default_factory=list)
    hazards: list[object] = field(default_factory=list)

    def on_start(self, *_: object) -> None:
        self.ticks.clear()
        self.hazards.clear()

    def on_tick(self, snapshot: Snapshot, control: Control) -> str | None:
        assert snapshot.ego is not None
        self.ticks.append((snapshot.ego.speed_mps, self.expert.last_reason))
        self.hazards.append(self.expert.last_hazard)
        return None


def _drive(route: DenseRoute, seed: int = 0) -> tuple[object, object, Spy]:
    expert = ExpertAgent()
    monitor, spy = RouteMonitor(), Spy(expert)
    result = run_route(route, expert, seed, EMPTY, [monitor, spy])
    return result, monitor.outcome(), spy


@pytest.mark.sumo
def test_expert_waits_at_red_lights_and_completes() -> None:
    # Town05 short route 1 (seed 0) crosses four signalised junctions; it meets red ones
    route = plan_route(generate_routes("Town05", "short", 2, seed=0)[1])
    result, outcome, spy = _drive(route)
    assert result.end_reason == "completed"
    assert outcome.progress_pct == pytest.approx(100.0)
    kinds = [e.kind for e in outcome.events]
    assert InfractionKind.RED_LIGHT not in kinds, outcome.events
    waited = [speed for speed, why in spy.ticks if why == "red light"]
    assert waited and min(waited) < 0.1  # it came to a halt in front of a red light
    # what it waited for, as a blocked route's record names it: the junction, at its line
    from networks import registry

    junctions = {j.id for j in registry.load_geometry("Town05").junctions}
    halted = [h for (speed, why), h in zip(spy.ticks, spy.hazards, strict=True)
              if why == "red light" and speed < 0.1]
    assert halted and all(h.other_id in junctions for h in halted)
    assert all(-1.0 <= h.distance_m < 6.0 for h in halted)  # from its front to the line


@pytest.mark.sumo
def test_expert_halts_fully_at_a_stop_sign() -> None:
    from networks import registry

    zones = {z.lane_id for z in registry.load_geometry("Town05").stop_zones}
    candidates = (plan_route(s) for s in generate_routes("Town05", "tiny", 40, seed=0))
    # the first route that crosses a stop line (a stop-sign lane followed by a junction lane)
    route = next(r for r in candidates if any(
        a in zones and b.startswith(":")
        for a, b in zip(r.lane_ids[:-1], r.lane_ids[1:], strict=True)))
    result, outcome, spy = _drive(route)
    assert result.end_reason == "completed"
    assert InfractionKind.STOP_SIGN not in [e.kind for e in outcome.events], outcome.events
    at_sign = np.array([speed for speed, why in spy.ticks if why == "stop sign"])
    assert len(at_sign) and at_sign.min() < 0.1


@pytest.mark.sumo
def test_same_seed_same_drive_bit_for_bit() -> None:
    route = plan_route(generate_routes("Town05", "tiny", 1, seed=4)[0])
    _, first, _ = _drive(route, seed=7)
    _, second, _ = _drive(route, seed=7)
    assert first.ticks == second.ticks
    assert np.array_equal(first.path, second.path)
