"""``python -m pipeline bench evaluate``: real-time factor of evaluation per core.

Expert (default): drives the expert on a few generated short routes of the town in this
process (one SUMO simulation at a time, as an evaluation worker does), with background
traffic and the route monitor, and reports simulated seconds per wall second and per CPU
second (the per-core figure), plus what the criteria cost per tick. Target: >= 20x real
time per core.

``--agent learned`` measures the expert as above and then an untrained ``small``
TransFuser student (seeded; its weights do not change the cost) as ``evaluate`` drives a
checkpoint: BATCH routes side by side in one worker (pipeline.evaluation.lockstep), each
cut at ``--seconds``. Its per-core figure is the simulated time over the CPU time of the
worker and its route processes while they drive (planning, pictures, records and process
start-up are left out and reported apart). Then the time to validate one checkpoint: 22
short Town05 routes with 2 workers, as ``train --validate-every`` runs them, every route
cut at VALIDATE_ROUTE_S (the untrained student would stand until the Leaderboard timeout;
a student that drives needs 100-160 s for these routes). Target: >= 10x real time per
core; validation <= 1 minute.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

from pipeline.backends import child_processes
from pipeline.evaluation.monitor import RouteMonitor
from pipeline.rollout import RolloutConfig
from sumo_bridge.snapshot import Control, Snapshot

BENCH_ROUTES = 3  # short routes per expert measurement
TARGET_RTF = 20.0  # issue 5: >= 20x real time per core
LEARNED_ROUTES = 8  # short routes of the learned measurement: one batch
LEARNED_TARGET_RTF = 10.0  # issue 25
VALIDATE_ROUTES = 22  # the paper's short validation set (22S)
VALIDATE_WORKERS = 2
VALIDATE_ROUTE_S = 60.0
VALIDATE_TARGET_S = 60.0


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


def run(args: argparse.Namespace) -> dict[str, float]:
    figures = _expert(args)
    if getattr(args, "agent", "expert") == "learned":
        figures |= _learned(args, figures["expert_rtf_per_core"])
    return figures


def _expert(args: argparse.Namespace) -> dict[str, float]:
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
          f"1 process, load average {os.getloadavg()[0]:.1f}")
    for route_id, reason, sim, wall in rows:
        print(f"  {route_id}: {sim:6.1f} s simulated in {wall:5.1f} s wall ({reason})")
    print(f"  real-time factor: {sim_s / wall_s:.1f}x wall, {sim_s / cpu_s:.1f}x per core "
          f"(CPU time; target >= {TARGET_RTF:.0f}x)")
    print(f"  per tick: {1e3 * cpu_s / max(ticks, 1):.2f} ms CPU in all, of which criteria "
          f"{1e3 * monitor_s / max(ticks, 1):.3f} ms ({100 * monitor_s / cpu_s:.1f} %)")
    return {"expert_rtf_wall": sim_s / wall_s, "expert_rtf_per_core": sim_s / cpu_s,
            "expert_ms_per_tick": 1e3 * cpu_s / max(ticks, 1),
            "criteria_ms_per_tick": 1e3 * monitor_s / max(ticks, 1)}


def _student(folder: Path, seed: int) -> Path:
    """An untrained ``small`` student, saved as a checkpoint evaluate can load."""
    import torch

    from model.checkpoint import save_checkpoint
    from model.config import load_preset
    from model.transfuser import build_model

    torch.manual_seed(seed)
    model = build_model(load_preset("small"))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "untrained_small.pt"
    save_checkpoint(path, {"model_config": model.config.to_dict(),
                           "model": model.state_dict(), "epoch": 0})
    return path


REAP_WAIT_S = 30.0  # the longest a descendant takes to end after its work is done


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _adopt_orphans() -> None:
    """Make this process the reaper of its orphaned descendants (Linux). A lockstep
    worker's route processes are forked by a fork server that outlives the worker: their
    CPU time reaches RUSAGE_CHILDREN only once a process in this line waits for them."""
    from pipeline.backends import PR_SET_CHILD_SUBREAPER, prctl

    prctl(PR_SET_CHILD_SUBREAPER, 1)


def _ends_soon(pid: int, state: str) -> bool:
    """Whether a child ends by itself once the measured work is done: every process that
    work started (a worker still exiting after it handed its result over, an adopted fork
    server and what it forked), but not multiprocessing's resource tracker, which lives
    as long as this process."""
    if state == "Z":
        return True
    try:
        return b"multiprocessing.resource_tracker" not in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:  # gone meanwhile
        return True


def _tree_cpu_s(before: set[int]) -> float:
    """RUSAGE_CHILDREN once every child that was not in ``before`` and ends soon has ended
    and been waited for (a worker may still be exiting when its result is in; the fork
    servers of the workers, adopted, end just after their worker, and their route
    processes before them). Read before they ended, a run's figures missed up to 2/3 of
    its CPU (an all-in 20x per core)."""
    deadline = time.monotonic() + REAP_WAIT_S
    while True:
        ending = [pid for pid, state in child_processes(os.getpid()).items()
                  if pid not in before and _ends_soon(pid, state)]
        for pid in ending:
            try:
                os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                pass
        if not ending or time.monotonic() > deadline:
            return _children_cpu_s()
        time.sleep(0.05)


def _drive_group(tasks: tuple) -> dict[str, float]:
    """One lockstep group, in the worker process ``evaluate`` would run it in; returns its
    statistics (:func:`pipeline.evaluation.lockstep.run_group`)."""
    from pipeline.evaluation.lockstep import EvalGroup, close_route_processes, run_group

    stats: dict[str, float] = {}
    run_group(EvalGroup(tasks, LEARNED_ROUTES), stats)
    close_route_processes()
    return stats


def _learned(args: argparse.Namespace, expert_rtf: float) -> dict[str, float]:
    from pipeline.backends import run_ordered
    from pipeline.evaluation.batch import EvalTask
    from pipeline.routes.generate import generate_routes
    from pipeline.routes.leaderboard import write_routes

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        checkpoint = str(_student(root, args.seed))
        rollout = RolloutConfig(vehicles=args.vehicles, max_time_s=args.seconds)
        specs = generate_routes(args.town, "short", LEARNED_ROUTES, args.seed)
        tasks = tuple(EvalTask(checkpoint, spec, i, args.seed, str(root / "learned"), rollout,
                               False, False) for i, spec in enumerate(specs))
        _adopt_orphans()
        before = set(child_processes(os.getpid()))
        wall0, own0, kids0 = time.perf_counter(), time.process_time(), _children_cpu_s()
        (stats,) = run_ordered(_drive_group, [tasks], workers=1, isolate=True)
        wall = time.perf_counter() - wall0
        all_cpu = time.process_time() - own0 + _tree_cpu_s(before) - kids0
        driving_cpu = stats["network_cpu_s"] + stats["rollout_cpu_s"]
        rtf = stats["sim_s"] / driving_cpu
        print(f"learned: an untrained 'small' student on {LEARNED_ROUTES} short {args.town} "
              f"routes side by side in 1 worker, <= {args.seconds:.0f} s each")
        print(f"  real-time factor: {rtf:.1f}x per core while driving (target >= "
              f"{LEARNED_TARGET_RTF:.0f}x; the expert above: {expert_rtf:.1f}x); of its CPU "
              f"time the network {100 * stats['network_cpu_s'] / driving_cpu:.0f} %, the "
              f"route processes {100 * stats['rollout_cpu_s'] / driving_cpu:.0f} %")
        print(f"  with planning, pictures, records and process start-up: {all_cpu:.1f} s CPU "
              f"for {stats['sim_s']:.0f} s simulated ({stats['sim_s'] / all_cpu:.1f}x per "
              f"core), {wall:.1f} s wall")
        routes = root / "validate.xml"
        write_routes(routes, generate_routes("Town05", "short", VALIDATE_ROUTES, args.seed))
        (cold_wall, cold_cpu), (warm_wall, warm_cpu) = _validate_twice(
            routes, (checkpoint, str(_student(root / "next", args.seed + 1))), root)
    print(f"  validating one checkpoint: {VALIDATE_ROUTES} short Town05 routes, "
          f"{VALIDATE_WORKERS} workers, each cut at {VALIDATE_ROUTE_S:.0f} s simulated: "
          f"{cold_wall:.1f} s wall (target <= {VALIDATE_TARGET_S:.0f} s), "
          f"{cold_cpu / 60:.1f} CPU-minutes; the next checkpoint, its workers warm (as "
          f"every later validation of a training run): {warm_wall:.1f} s wall, "
          f"{warm_cpu / 60:.1f} CPU-minutes")
    return {"learned_rtf_per_core": rtf, "learned_rtf_per_core_all_in": stats["sim_s"] / all_cpu,
            "learned_network_share": stats["network_cpu_s"] / driving_cpu,
            "validate_22_short_wall_s": cold_wall,
            "validate_22_short_cpu_min": cold_cpu / 60,
            "validate_22_short_warm_wall_s": warm_wall,
            "validate_22_short_warm_cpu_min": warm_cpu / 60}


def _validate_twice(routes: Path, checkpoints: tuple[str, str], root: Path
                    ) -> list[tuple[float, float]]:
    """(wall, CPU) seconds of validating each checkpoint on ``routes`` in turn, with one
    pool of workers kept open for both, as ``train --validate-every`` keeps it: the first
    starts the workers (imports, fork servers, towns), the second finds them warm."""
    from pipeline.backends import cluster
    from pipeline.evaluation.batch import evaluate_routes

    figures = []
    with cluster("local", None, VALIDATE_WORKERS):
        for k, checkpoint in enumerate(checkpoints):
            wall0, cpu0 = time.perf_counter(), _family_cpu_s()
            evaluate_routes(checkpoint, routes, out=root / f"validate{k}",
                            workers=VALIDATE_WORKERS,
                            rollout_config=RolloutConfig(max_time_s=VALIDATE_ROUTE_S),
                            progress=False)
            figures.append((time.perf_counter() - wall0, _family_cpu_s() - cpu0))
    return figures


def _family_cpu_s() -> float:
    """CPU seconds of this process and all its descendants so far, live or ended: its own,
    its waited-for children's (RUSAGE_CHILDREN: also the orphans it adopted), and each
    live descendant's own and waited-for children's, from /proc (Linux). A pool that
    stays open between two readings is counted by the difference."""
    from pipeline.backends import descendant_processes, proc_stat_fields

    total = time.process_time() + _children_cpu_s()
    tick = os.sysconf("SC_CLK_TCK")
    for pid in descendant_processes(os.getpid()):
        fields = proc_stat_fields(pid)  # None: ended meanwhile, in its parent's figure
        if fields is not None:
            total += sum(int(f) for f in fields[11:15]) / tick  # utime stime cutime cstime
    return total
