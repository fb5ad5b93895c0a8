"""``python -m pipeline bench evaluate``: real-time factor of expert evaluation per core.

Drives the expert on a few generated short routes of the town in this process (one SUMO
simulation at a time, as an evaluation worker does), with background traffic and the route
monitor, and reports simulated seconds per wall second and per CPU second (the per-core
figure), plus what the criteria cost per tick. Target: >= 20x real time per core.
"""

from __future__ import annotations

import argparse
import time

from pipeline.evaluation.monitor import RouteMonitor
from pipeline.rollout import RolloutConfig
from sumo_bridge.snapshot import Control, Snapshot

BENCH_ROUTES = 3  # short routes per measurement
TARGET_RTF = 20.0  # issue 5: >= 20x real time per core


class _TimedMonitor(RouteMonitor):
    """The route monitor, timing its own work per tick in CPU time (robust to a loaded
    machine, as the per-core real-time factor)."""

    def __init__(self) -> None:
        super().__init__()
        self.spent_s = 0.0
        self.calls = 0

    def on_tick(self, snapshot: Snapshot, control: Control) -> str | None:
        started = time.process_time()
        reason = super().on_tick(snapshot, control)
        self.spent_s += time.process_time() - started
        self.calls += 1
        return reason


def _agent_name() -> str:
    try:
        import pipeline.expert.agent  # noqa: F401
    except ModuleNotFoundError:
        return "baseline:constant-throttle"
    return "expert"


def run(args: argparse.Namespace) -> None:
    from networks.routing.planner import plan_route
    from pipeline.evaluation.agents import make_agent
    from pipeline.rollout import run_route
    from pipeline.routes.generate import generate_routes

    agent_name = _agent_name()
    specs = generate_routes(args.town, "short", BENCH_ROUTES, args.seed)
    config = RolloutConfig(vehicles=args.vehicles, max_time_s=args.seconds)
    sim_s = wall_s = cpu_s = monitor_s = 0.0
    ticks = 0
    rows: list[tuple[str, str, float, float]] = []
    for spec in specs:
        route = plan_route(spec)
        monitor = _TimedMonitor()
        wall0, cpu0 = time.perf_counter(), time.process_time()
        result = run_route(route, make_agent(agent_name), args.seed, config, [monitor])
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        sim_s, wall_s, cpu_s = sim_s + result.sim_time_s, wall_s + wall, cpu_s + cpu
        monitor_s, ticks = monitor_s + monitor.spent_s, ticks + monitor.calls
        rows.append((spec.route_id, monitor.end_reason or "capped", result.sim_time_s, wall))
    print(f"bench evaluate: {agent_name} on {len(specs)} short {args.town} routes, "
          f"{args.vehicles} background vehicles, {config.pedestrians} walkers, "
          f"{config.scenario_rate_per_km:g} scenarios/km, <= {args.seconds:.0f} s each, "
          "1 process")
    for route_id, reason, sim, wall in rows:
        print(f"  {route_id}: {sim:6.1f} s simulated in {wall:5.1f} s wall ({reason})")
    print(f"  real-time factor: {sim_s / wall_s:.1f}x wall, {sim_s / cpu_s:.1f}x per core "
          f"(CPU time; target >= {TARGET_RTF:.0f}x)")
    print(f"  per tick: {1e3 * cpu_s / max(ticks, 1):.2f} ms CPU in all, of which criteria "
          f"{1e3 * monitor_s / max(ticks, 1):.3f} ms ({100 * monitor_s / cpu_s:.1f} %)")
