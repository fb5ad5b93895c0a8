"""Closed-loop batch evaluation: routes x seeds, headless, in a process pool, with
Leaderboard 1.0 scores.

Each (route, seed) pair runs in a worker process (one SUMO simulation per process, spawn
context) and writes its record atomically to OUT/records/; a killed batch resumes with the
pairs that have no record. A route that fails (planning, town, simulation or agent error) is
recorded with its status and error and the batch goes on. Same seed -> same record, whatever
the number of workers. OUT/summary.json and OUT/summary.csv hold the global scores.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from model.errors import CheckpointError
from networks.errors import NetworkError, RouteError, SumodriveError
from networks.files import (
    OutputLock,
    load_json_object,
    refuse_foreign_folder,
    safe_file_stem,
)
from networks.routing.plan import RouteSpec
from pipeline.errors import PipelineError
from pipeline.evaluation.agents import (
    AgentError,
    AgentSpecError,
    check_spec,
    is_checkpoint,
    make_agent,
)
from pipeline.evaluation.criteria import InfractionKind, route_time_limit_s
from pipeline.evaluation.files import (
    load_records,
    record_problem,
    write_json_atomic,
    write_summary,
)
from pipeline.rollout import RolloutConfig
from pipeline.routes.leaderboard import load_specs
from sumo_bridge.errors import BridgeError

log = logging.getLogger(__name__)

RECORD_FORMAT = "sumodrive-eval-record/1"
RUN_FILE = "run.json"
PATH_EVERY_TICKS = 10  # driven path kept in records at 2 Hz
# CARLA projects route keypoints onto the nearest lane at any distance. TransFuser's short
# routes keep the raw corners of the 100 m squares they were drawn on, up to 105 m from
# the nearest lane on the real towns (42 of their 125 short routes lie over 30 m off);
# a keypoint farther than this is off the map, and its route file is wrong.
KEYPOINT_SNAP_M = 150.0
TIMEOUT_SLACK_S = 1.0
END_MAX_TIME = "max_time"  # the rollout's own time cap sits past the Leaderboard timeout
END_AGENT_CRASHED = "agent_crashed"  # the agent raised mid-drive: scored as far as it got
DEFAULT_BATCH = 8  # routes a worker drives side by side (checkpoint agents)


@dataclass(frozen=True, slots=True)
class EvalTask:
    """One (route, seed) pair: everything a worker needs, picklable."""

    agent: Any  # a spec (pipeline.evaluation.agents) or, run in this process, an agent
    spec: RouteSpec
    index: int
    seed: int
    out: str
    rollout: RolloutConfig
    video: bool
    export_sumo: bool
    agent_config: str | None = None

    @property
    def key(self) -> str:
        """File stem of the run's record, picture, video and scene (safe_file_stem)."""
        return f"{self.index:04d}_{safe_file_stem(self.spec.route_id)}__seed{self.seed}"


def evaluate_routes(
    agent: Any,
    routes: Path,
    *,
    out: Path,
    agent_config: str | None = None,
    seeds: Sequence[int] = (0,),
    workers: int = 1,
    town: str | None = None,
    video: bool = False,
    export_sumo: bool = False,
    rollout_config: RolloutConfig | None = None,
    progress: bool = True,
    backend: str = "local",
    address: str | None = None,
    batch: int = DEFAULT_BATCH,
) -> dict[str, Any]:
    """Evaluate ``agent`` on every route of ``routes`` for every seed: a spec ("expert",
    "baseline:NAME", a checkpoint path, "module:Class" or "file.py:Class" built with
    ``agent_config``; see :mod:`pipeline.evaluation.agents`) or an agent object (it must
    pickle when ``workers`` > 1). Returns the summary (also written to OUT/summary.json):
    driving_score, route_completion, infraction_score [%] (mean over routes and seeds),
    their *_std over seeds, every run counted (a failed one as DS 0, RC 0:
    ``failed_runs``), pooled per-km rates, and one row per (route, seed) under "routes".
    A checkpoint drives ``batch`` routes side by side in each worker, its network run once
    for all of them (pipeline.evaluation.lockstep); the records are the same for any
    ``batch`` and ``workers``."""
    if workers < 1 or batch < 1:
        raise ValueError(f"workers and batch must be >= 1, got {workers} and {batch}")
    if not seeds:
        raise ValueError("at least one seed is needed")
    if min(seeds) < 0:
        raise ValueError(f"seeds must be >= 0 (SUMO's --seed), got {min(seeds)}")
    check_spec(agent, agent_config)
    out = Path(out)
    specs = load_specs(Path(routes), town)
    rollout = rollout_config or RolloutConfig()
    name = agent if isinstance(agent, str) else f"{type(agent).__module__}.{type(agent).__name__}"
    run: dict[str, Any] = {
        "format": RECORD_FORMAT, "agent": name, "routes": str(routes), "town": town,
        "routes_sha1": hashlib.sha1(Path(routes).read_bytes()).hexdigest(),
        "rollout": settings_off_default(dataclasses.asdict(rollout))}
    if agent_config is not None:
        run["agent_config"] = str(agent_config)
    tasks = [EvalTask(agent, spec, i, seed, str(out), rollout, video, export_sumo,
                      agent_config)
             for seed in sorted(set(seeds)) for i, spec in enumerate(specs)]
    with OutputLock(out, "evaluation"):
        _claim_out_dir(out, run)  # records are per (route, seed): more seeds may join later
        run["seeds"] = sorted(set(seeds))
        done = finished_keys(out / "records")
        todo = [t for t in tasks if t.key not in done]
        if len(todo) < len(tasks):
            log.info("resuming: %d of %d (route, seed) pairs already done",
                     len(tasks) - len(todo), len(tasks))
        _run_all(todo, workers, progress, backend, address, batch)
        if video or export_sumo:
            redrive([t for t in tasks if t.key in done], out, video=video, export=export_sumo,
                    workers=workers, progress=progress, backend=backend, address=address,
                    batch=batch)
        records = load_records(out / "records", [t.key for t in tasks])
        return write_summary(out, run, records)


REDRIVE_DIR = ".redrive"
# What a re-drive must reproduce of a record for its artefacts to be that run's
REDRIVE_FIELDS = ("status", "end_reason", "ticks", "progress_pct", "events")


def _lacks(task: EvalTask, out: Path, video: bool, export: bool) -> bool:
    from pipeline.evaluation.replay import SCENE_FILE

    return ((video and not (out / "videos" / f"{task.key}.mp4").is_file())
            or (export and not (out / "sumo" / task.key / SCENE_FILE).is_file()))


def redrive(finished: Sequence[EvalTask], out: Path, *, video: bool, export: bool,
            workers: int = 1, progress: bool = False, backend: str = "local",
            address: str | None = None, batch: int = 1) -> list[str]:
    """Videos and sumo-gui scenes for runs finished without them: drive them again (the
    simulation is deterministic) into OUT/.redrive and keep what they made where the new
    record matches the kept one; where it does not, warn and keep them apart
    (videos/KEY.redrive.mp4, sumo/KEY.redrive). Returns the keys that matched."""
    lacking = [t for t in finished if _lacks(t, out, video, export)]
    if not lacking:
        return []
    scratch = out / REDRIVE_DIR
    shutil.rmtree(scratch, ignore_errors=True)
    log.info("driving %d finished run(s) again for their %s", len(lacking),
             " and ".join(w for w, on in (("videos", video), ("sumo-gui scenes", export)) if on))
    again = [dataclasses.replace(t, out=str(scratch), video=video, export_sumo=export)
             for t in lacking]
    _run_all(again, workers, progress, backend, address, batch)
    matched = []
    for task in lacking:
        try:
            kept = json.loads((out / "records" / f"{task.key}.json").read_text())
            new = json.loads((scratch / "records" / f"{task.key}.json").read_text())
        except (OSError, ValueError, RecursionError):
            log.warning("run %s could not be driven again", task.key)
            continue
        differs = [k for k in REDRIVE_FIELDS if kept.get(k) != new.get(k)]
        suffix = ".redrive" if differs else ""
        made = [(scratch / "videos" / f"{task.key}.mp4",
                 out / "videos" / f"{task.key}{suffix}.mp4")] if video else []
        if export:
            made.append((scratch / "sumo" / task.key, out / "sumo" / f"{task.key}{suffix}"))
        for source, target in made:
            if not source.exists():
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            if target.is_dir():
                shutil.rmtree(target)
            source.replace(target)
        if differs:
            log.warning("run %s driven again differs from its record (%s): the code or the "
                        "agent changed since; what it made is kept as %s.redrive", task.key,
                        ", ".join(differs), task.key)
        else:
            matched.append(task.key)
    shutil.rmtree(scratch, ignore_errors=True)
    return matched


def rescore(out: Path) -> dict[str, Any]:
    """Score a finished evaluation again from its records with today's scoring, without
    driving: rewrites OUT/summary.json, summary.csv and routes.csv; returns the summary."""
    out = Path(out)
    path = out / RUN_FILE
    if not path.is_file():
        raise PipelineError(f"{out} holds no evaluation (no {RUN_FILE})")
    with OutputLock(out, "evaluation"):  # before reading: no run may write meanwhile
        run = read_run_file(path)
        keys = sorted(p.stem for p in (out / "records").glob("*.json"))
        records = load_records(out / "records", keys)
        if not records:
            raise PipelineError(f"{out} holds no records to score")
        records.sort(key=lambda r: (int(r["seed"]), int(r.get("index", 0)), str(r["key"])))
        return write_summary(out, run, records)


def finished_keys(records_dir: Path) -> set[str]:
    """Keys of the records a rerun keeps: all but the runs that failed for a reason outside
    the agent (RETRY_STATUSES) and records that cannot be read or scored, which run again."""
    keys = set()
    for path in records_dir.glob("*.json"):
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError, RecursionError):
            continue
        if record_problem(record) is None and record["status"] not in RETRY_STATUSES:
            keys.add(path.stem)
    return keys


def settings_off_default(rollout: dict[str, Any]) -> dict[str, Any]:
    """The rollout settings that differ from RolloutConfig's defaults. run.json keeps only
    these, and two evaluations compare by them, so a setting added to RolloutConfig later
    (at a default that drives as before) leaves earlier evaluation folders resumable."""
    defaults = json.loads(json.dumps(dataclasses.asdict(RolloutConfig())))
    given = json.loads(json.dumps(rollout))  # as run.json holds them (lists, not tuples)
    return {k: v for k, v in given.items() if k not in defaults or v != defaults[k]}


def read_run_file(path: Path) -> dict[str, Any]:
    """An evaluation's run.json: a JSON object, or PipelineError naming the file."""
    return load_json_object(path, PipelineError)


def _claim_out_dir(out: Path, run: dict[str, Any]) -> None:
    """Record what this evaluation is; refuse to mix results of another one, or a folder
    no evaluation wrote, into OUT."""
    refuse_foreign_folder(out, lambda folder: (folder / RUN_FILE).is_file(), "evaluation")
    (out / "records").mkdir(parents=True, exist_ok=True)
    path = out / RUN_FILE
    if path.is_file():
        previous = read_run_file(path)
        now = json.loads(json.dumps(run))  # its rollout is already off-default only
        if isinstance(previous.get("rollout"), dict):  # a folder written with every setting
            previous["rollout"] = settings_off_default(previous["rollout"])
        # the route file counts by its content (routes_sha1), not by the path it was given by
        changed = sorted(k for k in set(now) | set(previous)
                         if k != "routes" and previous.get(k) != now.get(k))
        if changed:
            raise PipelineError(f"{out} holds an evaluation with other settings (changed: "
                                f"{', '.join(changed)}); use another --out")
        return
    write_json_atomic(path, run)


def _run_all(todo: list[EvalTask], workers: int, progress: bool, backend: str = "local",
             address: str | None = None, batch: int = 1) -> None:
    """Run every task in worker processes (pipeline.backends: a local spawn pool or Ray);
    a worker that keeps dying costs only its own route, recorded as failed. Checkpoint
    agents with ``batch`` > 1 run in groups of routes driven side by side."""
    from tqdm import tqdm

    from pipeline.backends import run_ordered

    bar = tqdm(total=len(todo), desc="evaluate", unit="route", disable=not progress)
    if todo and batch > 1 and len(todo) > 1 and is_checkpoint(todo[0].agent):
        from pipeline.evaluation.lockstep import lost_group, make_groups, run_group_into

        groups = make_groups(todo, workers, batch)
        statuses = run_ordered(run_group_into, groups, workers=min(workers, len(groups)),
                               backend=backend, address=address, out=Path(todo[0].out),
                               lost=lost_group, isolate=True)
        for group, done in zip(groups, statuses, strict=True):
            bar.set_postfix_str(f"{group.tasks[-1].spec.route_id}: {done[-1]}", refresh=False)
            bar.update(len(group.tasks))
    elif todo:
        results = run_ordered(run_task_into, todo, workers=min(workers, len(todo)),
                              backend=backend, address=address, out=Path(todo[0].out),
                              lost=_record_lost, isolate=True)
        for task, status in zip(todo, results, strict=True):
            bar.set_postfix_str(f"{task.spec.route_id}: {status}", refresh=False)
            bar.update(1)
    bar.close()


def run_task_into(task: EvalTask, out: Path) -> str:
    """:func:`run_task` writing under ``out`` (OUT locally, a scratch dir on a Ray node)."""
    return run_task(dataclasses.replace(task, out=str(out)))


def _record_lost(task: EvalTask) -> str:
    write_failure(task, "failed_worker_died", "worker process died", 0.0)
    return "failed_worker_died"


FAILURE_STATUS: tuple[tuple[type[BaseException], str], ...] = (
    (RouteError, "failed_planning"),
    (CheckpointError, "failed_agent"),
    (AgentError, "failed_agent"),
    (AgentSpecError, "failed_agent"),
    (NetworkError, "failed_town"),
    (BridgeError, "failed_simulation"),
    (SumodriveError, "failed"),
    (ValueError, "failed_crash"),
    (RuntimeError, "failed_crash"),
    (ArithmeticError, "failed_crash"),
)


def failure_status(exc: BaseException) -> str:
    """The record status of a failure FAILURE_STATUS lists."""
    return next(status for cls, status in FAILURE_STATUS if isinstance(exc, cls))


# failures a rerun on the same --out drives again: the worker or the simulation failed, not
# the agent or the route (those would fail again the same way)
RETRY_STATUSES = frozenset({"failed_worker_died", "failed_simulation"})


def run_task(task: EvalTask, agent: Any = None) -> str:
    """Drive one (route, seed) pair and write its record; returns its status. Runs in a
    worker process. Errors listed in FAILURE_STATUS are recorded, not raised. ``agent``:
    the agent to drive with (None: the one the task's spec names)."""
    from pipeline.backends import ending_what_it_starts

    started = time.perf_counter()
    try:
        with ending_what_it_starts():  # nothing the route's agent launched outlives it
            record = drive_task(task, agent)
    except tuple(cls for cls, _ in FAILURE_STATUS) as exc:
        status = failure_status(exc)
        log.error("route %s seed %d %s: %s", task.spec.route_id, task.seed, status, exc,
                  exc_info=status == "failed_crash")
        write_failure(task, status, f"{type(exc).__name__}: {exc}",
                       time.perf_counter() - started)
        return status
    write_json_atomic(Path(task.out) / "records" / f"{task.key}.json", record)
    return str(record["status"])


def write_failure(task: EvalTask, status: str, error: str, wall_s: float) -> None:
    record = _base_record(task) | {"status": status, "error": error, "wall_s": wall_s}
    write_json_atomic(Path(task.out) / "records" / f"{task.key}.json", record)


def _base_record(task: EvalTask) -> dict[str, Any]:
    return {"format": RECORD_FORMAT, "key": task.key, "route_id": task.spec.route_id,
            "index": task.index, "town": task.spec.town, "seed": task.seed}


def drive_task(task: EvalTask, agent: Any = None) -> dict[str, Any]:
    """Plan, drive and monitor one route; render its artefacts; return its record."""
    from networks.registry import load_geometry, town_files
    from networks.routing.planner import plan_route
    from pipeline.evaluation.monitor import RouteMonitor
    from pipeline.evaluation.render import render_route_png
    from pipeline.evaluation.replay import FCD_FILE, export_scene
    from pipeline.rollout import run_route
    from pipeline.routes.report import detour_warning

    route = plan_route(task.spec, max_snap_m=KEYPOINT_SNAP_M)
    if agent is None:
        agent = make_agent(task.agent, task.agent_config)
    monitor = RouteMonitor()
    observers: list[Any] = [monitor]
    video = _video_observer(task, monitor) if task.video else None
    if video is not None:
        observers.append(video)
    rollout = task.rollout
    if rollout.max_time_s is None:  # let the route monitor's timeout criterion end it
        rollout = dataclasses.replace(
            rollout, max_time_s=route_time_limit_s(route.length_m) + TIMEOUT_SLACK_S)
    scene = Path(task.out) / "sumo" / task.key
    if task.export_sumo:  # SUMO writes the trace of every actor as it drives
        shutil.rmtree(scene, ignore_errors=True)
        scene.mkdir(parents=True)
    # an agent that raises mid-drive ends its route there, scored with what it had, as the
    # Leaderboard's evaluator does ("Agent crashed"); one that fails its setup drives nothing
    result = run_route(route, agent, task.seed, rollout, observers,
                       sensor_source_factory=_sensor_factory(agent),
                       fcd_path=str(scene / FCD_FILE) if task.export_sumo else None,
                       stop_on=(AgentError,))
    outcome = monitor.outcome()
    crash = result.crash
    out = Path(task.out)
    geometry = load_geometry(task.spec.town)
    render_route_png(geometry, route, outcome, out / "routes" / f"{task.key}.png",
                     title=f"{task.spec.town} route {task.spec.route_id} seed {task.seed}: "
                     f"{END_AGENT_CRASHED if crash else result.end_reason}")
    # an agent whose destroy fails has its drive scored whole, the failure named
    failure = crash or result.end_crash
    status = "ok" if failure is None else failure_status(failure)
    if video is not None:
        video.close()
    if task.export_sumo:
        files = town_files(task.spec.town)
        export_scene(scene, files.net_path.resolve(),
                     files.poly_path.resolve() if files.poly_path else None, route, outcome)
    if failure is not None:
        log.error("route %s seed %d %s %s: %s", task.spec.route_id, task.seed, status,
                  "mid-drive" if crash else "after the drive", failure)
    end_reason = END_AGENT_CRASHED if crash else outcome.end_reason or END_MAX_TIME
    return _base_record(task) | _blocked_by(agent, outcome) | {
        "status": status,
        "error": f"{type(failure).__name__}: {failure}" if failure is not None else None,
        "length_m": route.length_m,
        "keypoint_offroad_m": round(_keypoint_offset_m(task.spec), 2),
        **({"detour": warning} if (warning := detour_warning(route)) else {}),
        "progress_pct": outcome.progress_pct, "outside_m": outcome.outside_m,
        # the monitor's reason; without one the rollout stopped at a configured max_time_s
        "end_reason": end_reason, "ticks": result.ticks,
        "sim_time_s": result.sim_time_s, "wall_s": result.wall_s,
        "traffic": {k: int(v) for k, v in sorted(result.extra.items())},
        **({"scenarios": list(result.scenarios)} if rollout.scenario_file else {}),
        "events": [e.to_dict() for e in outcome.events],
        "scenes": list(outcome.scenes),  # the actors around the ego at its infractions
        "path": [[round(float(x), 2), round(float(y), 2)]
                 for x, y in outcome.path[::PATH_EVERY_TICKS]],
    }


def _blocked_by(agent: Any, outcome: Any) -> dict[str, Any]:
    """For a route the agent ended blocked: what it waited for at the end, when the agent
    says (the expert's ``last_hazard``: kind, actor or junction id, distance ahead)."""
    if outcome.end_reason != InfractionKind.AGENT_BLOCKED.value:
        return {}
    if not hasattr(agent, "last_hazard"):
        return {"blocked_by": None}  # the agent does not say
    hazard = agent.last_hazard
    if hazard is None:  # nothing limited its speed: it stood of its own accord
        return {"blocked_by": {"kind": "", "id": "", "distance_m": None}}
    return {"blocked_by": {"kind": hazard.kind, "id": hazard.other_id,
                           "distance_m": round(float(hazard.distance_m), 2)}}


def _keypoint_offset_m(spec: RouteSpec) -> float:
    """How far [m] the planner moved the route file's farthest keypoint onto its lane
    (evaluation snaps up to KEYPOINT_SNAP_M, as CARLA does, where routes validate and
    collect stop at OFFROAD_M)."""
    from networks.routing.planner import snap_keypoints

    return max(snap.dist_m for snap in snap_keypoints(spec, max_snap_m=KEYPOINT_SNAP_M))


def _sensor_factory(agent: Any) -> Any:
    """The rollout's sensor source factory for agents that need sensors (None otherwise)."""
    if not getattr(agent, "needs_sensors", False):
        return None
    from sensors.rig import sensor_source_factory  # the sensors package's adapter

    return sensor_source_factory(agent)


def _video_observer(task: EvalTask, monitor: Any) -> Any:
    from pipeline.evaluation.render import VideoObserver

    return VideoObserver(Path(task.out) / "videos" / f"{task.key}.mp4", monitor)
