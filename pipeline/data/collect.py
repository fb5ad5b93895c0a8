"""Data collection: the expert drives routes through traffic; a recorder keeps 2 Hz frames.

One route is one shard, written atomically; the manifest is rewritten after every
finished shard, so a killed run resumes (``resume=True``) with the routes not finished
and loses or duplicates no frames. Every route's simulation seed is derived from the
collection seed and the route's index, so the dataset is the same whatever ``workers``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import platform
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from networks.files import OutputLock, atomic_write_json, safe_file_stem
from networks.frames import world_to_ego
from networks.geometry import MapGeometry
from networks.routing.plan import DenseRoute, RouteSpec
from pipeline.errors import PipelineError
from pipeline.rollout import RolloutConfig, run_route
from sensors import shards
from sensors.config import check_sensor_sizes
from sensors.errors import DatasetError
from sumo_bridge.snapshot import (
    EGO_TICK_MOTION_M,
    NOTHING,
    ActorRegion,
    Control,
    EgoState,
    Snapshot,
)

log = logging.getLogger(__name__)

RECORD_EVERY_TICKS = 10  # 20 Hz simulation recorded at 2 Hz (paper Sec. 4.1)
FUTURE_WAYPOINTS = 4  # labels: the next 4 recorded ego positions, 0.5 s apart
# Shifted views (--shift-views): the sensors look from the ego pose moved sideways by up
# to this much and turned by up to this much, both uniform. The student we trained drove
# 1.5-3.4 m left of its lane on validation routes, so the range covers a whole lane.
VIEW_SHIFT_MAX_M = 3.0
VIEW_SHIFT_MAX_YAW_DEG = 20.0
# Only frames where the expert drives are shifted: a standing expert has no path to return
# to, and a label that walks back to it would teach the student to creep off at red.
VIEW_SHIFT_MIN_SPEED_MPS = 1.0


@dataclass(frozen=True, slots=True)
class CollectConfig:
    """What to collect. Without ``routes_file``, ``count`` routes of each kind are generated
    per town; with it, its routes are driven, on their own towns or, when ``towns`` names
    one, on that town (a CARLA route file on an imported CARLA town). ``target_frames``
    stops once the dataset holds at least that many frames."""

    towns: tuple[str, ...]
    kinds: tuple[str, ...] = ("short",)
    count: int = 4
    routes_file: str | None = None
    seed: int = 0
    workers: int = 1
    target_frames: int | None = None
    image_px: int = 256
    bev_px: int = 256
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    shift_views: float = 0.0
    backend: str = "local"
    address: str | None = None
    agent: str = "expert"  # a privileged agent's spec (pipeline.evaluation.agents)
    agent_config: str | None = None

    def __post_init__(self) -> None:
        if self.backend not in ("local", "ray"):
            raise ValueError(f"backend must be local or ray, got {self.backend!r}")
        if self.backend == "ray":
            from pipeline.backends import require_ray

            require_ray()
        if not self.towns and not self.routes_file:
            raise ValueError("name at least one town or a routes file")
        if self.routes_file and len(self.towns) > 1:
            raise ValueError(f"a routes file is driven on one town, got {len(self.towns)}: "
                             f"{' '.join(self.towns)}")
        if self.count < 1 or self.workers < 1:
            raise ValueError("count and workers must be >= 1")
        if self.target_frames is not None and self.target_frames < 1:
            raise ValueError("target_frames must be >= 1")
        check_sensor_sizes(self.image_px, self.bev_px)
        if not 0.0 <= self.shift_views <= 1.0:
            raise ValueError(f"shift_views is a share of frames in [0, 1], got {self.shift_views}")
        if self.agent != "expert":
            check_collector(self.agent, self.agent_config)


def check_collector(spec: str, config: str | None) -> None:
    """PipelineError unless ``spec`` builds a privileged agent: labels come from the world,
    so a dataset is recorded by an agent that sees it (the expert, or your own)."""
    from pipeline.evaluation.agents import check_spec, is_checkpoint

    if is_checkpoint(spec) or spec.startswith("baseline:") or spec.startswith("leaderboard:"):
        raise DatasetError(f"collect needs a privileged agent (the expert or a class of your "
                           f"own with privileged = True); {spec} is not one")
    if not getattr(check_spec(spec, config), "privileged", False):
        raise DatasetError(f"collect needs a privileged agent: {spec} has privileged = False "
                           "(it would see only sensors, and labels come from the world)")


@dataclass(frozen=True, slots=True)
class Job:
    index: int
    spec: RouteSpec
    seed: int

    @property
    def shard_name(self) -> str:
        """The shard's file name: route ids and towns come from a user's route file, so
        both pass through safe_file_stem and the shard stays inside the dataset."""
        town, route = safe_file_stem(self.spec.town), safe_file_stem(self.spec.route_id)
        return f"{self.index:05d}_{town}_{route}.npz"


def route_seed(collection_seed: int, index: int) -> int:
    """The simulation seed of route ``index``: independent of worker count and order."""
    return int(np.random.SeedSequence([collection_seed, index]).generate_state(1)[0] >> 1)


class Recorder:
    """Tick observer that keeps every 10th tick: camera, LiDAR BEV counts, measurements.

    With ``shift_views`` > 0 that share of the frames where the expert drives (at least
    VIEW_SHIFT_MIN_SPEED_MPS) is seen from a shifted viewpoint: the
    ego pose moved sideways and turned (uniform within VIEW_SHIFT_MAX_M and
    VIEW_SHIFT_MAX_YAW_DEG). Camera, LiDAR, target point and waypoint labels are all in
    that viewpoint's frame. The labels lead from the viewpoint back onto the expert's real
    path, merging with it at the last waypoint (``recovery_waypoints``), so the frame
    shows how to get back to the lane from off it: the recovery the expert's own driving
    never shows. ``view_offset`` records the shift, (0, 0) for a real view."""

    def __init__(self, expert: Any, rig: Any, rng: np.random.Generator,
                 shift_views: float = 0.0, view_rng: np.random.Generator | None = None
                 ) -> None:
        # the target point and command labels: the agent's own (the expert's far node), or
        # for an agent without them the learned agent's planner over the route
        self.expert: Any = (expert if hasattr(expert, "target_point_world")
                            and hasattr(expert, "command") else None)
        self._own_labels = self.expert is None  # ours to step along the route
        self.rig, self.rng = rig, rng
        self.shift_views = shift_views
        self.view_rng = view_rng or np.random.default_rng(0)
        self.frames: dict[str, list[Any]] = {k: [] for k in shards.SHARD_KEYS if k != "waypoints"}
        self.frames["view_offset"] = []
        self._geometry: MapGeometry | None = None
        self._previous: Snapshot | None = None

    def on_start(self, route: DenseRoute, geometry: MapGeometry, first: Snapshot) -> None:
        self._geometry, self._previous = geometry, first
        if self.expert is None:
            from sensors.rig import RouteTarget

            self.expert = RouteTarget(route)

    def actor_region(self, tick: int, ego: EgoState) -> ActorRegion:
        """What the sensors see on a recorded tick and the LiDAR on the tick before it
        (its half sweep, seen again from the next pose), from any shifted viewpoint;
        nothing on the other ticks."""
        phase = tick % RECORD_EVERY_TICKS
        if phase == 0:
            return (self.rig.camera_region(ego, VIEW_SHIFT_MAX_M)
                    | self.rig.lidar_region(ego, VIEW_SHIFT_MAX_M))
        if phase == RECORD_EVERY_TICKS - 1:
            return self.rig.lidar_region(ego, VIEW_SHIFT_MAX_M + EGO_TICK_MOTION_M)
        return NOTHING

    def on_tick(self, snapshot: Snapshot, control: Control) -> str | None:
        previous, self._previous = self._previous, snapshot
        if self._own_labels and snapshot.ego is not None:
            self.expert.update(snapshot.ego.position)
        if snapshot.tick % RECORD_EVERY_TICKS or snapshot.ego is None or previous is None:
            return None
        assert self._geometry is not None
        ego = snapshot.ego
        moving = ego.speed_mps >= VIEW_SHIFT_MIN_SPEED_MPS
        offset = self._view_offset() if moving else (0.0, 0.0)
        if offset[0] or offset[1]:
            previous, snapshot = shift_view(previous, *offset), shift_view(snapshot, *offset)
        view = snapshot.ego
        assert view is not None
        f = self.frames
        f["camera"].append(self.rig.camera(snapshot, self._geometry))
        f["lidar_bev"].append(self.rig.lidar_counts(previous, snapshot, self._geometry, self.rng))
        target = world_to_ego(np.asarray(self.expert.target_point_world)[None], view.position,
                              view.yaw_rad)[0]
        f["target_point"].append(target.astype(np.float32))
        f["command"].append(np.int8(int(self.expert.command)))
        f["speed"].append(np.float32(ego.speed_mps))
        f["steer"].append(np.float32(control.steer))
        f["throttle"].append(np.float32(control.throttle))
        f["brake"].append(np.float32(control.brake))
        f["position"].append(np.asarray(ego.position, dtype=np.float64))
        f["yaw"].append(np.float64(ego.yaw_rad))
        f["view_offset"].append(np.asarray(offset, dtype=np.float32))
        return None

    def _view_offset(self) -> tuple[float, float]:
        """(sideways [m], left positive; turn [rad]) for the next frame; (0, 0) = real view.
        Drawn from ``view_rng`` only when shifting is on, so it leaves other streams alone."""
        if self.shift_views <= 0.0 or self.view_rng.random() >= self.shift_views:
            return 0.0, 0.0
        side = float(self.view_rng.uniform(-VIEW_SHIFT_MAX_M, VIEW_SHIFT_MAX_M))
        turn = math.radians(float(self.view_rng.uniform(-VIEW_SHIFT_MAX_YAW_DEG,
                                                        VIEW_SHIFT_MAX_YAW_DEG)))
        return side, turn

    def columns(self) -> dict[str, Any]:
        """All recorded frames that have 4 future frames, with their waypoint labels: per
        shard key the list of its frames (``shards.write_shard`` writes them one by one)
        and waypoints (T, 4, 2) float32; {} when no frame has 4 future frames."""
        n = len(self.frames["position"]) - FUTURE_WAYPOINTS
        if n <= 0:
            return {}
        positions = np.stack(self.frames["position"])
        yaws = np.asarray(self.frames["yaw"])
        out: dict[str, Any] = {k: v[:n] for k, v in self.frames.items()}
        offsets = np.asarray(out["view_offset"], dtype=np.float64)
        view_xy, view_yaw = view_pose(positions[:n], yaws[:n], offsets[:, 0], offsets[:, 1])
        real_path = future_waypoints(positions, yaws, view_xy, view_yaw)[:n]
        out["waypoints"] = recovery_waypoints(real_path, offsets)
        return out


def recovery_waypoints(real_path: np.ndarray, view_offset: np.ndarray) -> np.ndarray:
    """(T, 4, 2) float32 labels for frames seen from shifted viewpoints: the real path
    (T, 4, 2), in each viewpoint's frame, moved towards the viewpoint by a share that falls
    from 3/4 at the first waypoint to 0 at the last. The path starts at the viewpoint and
    closes the offset within the 2 s the waypoints span, a lane change's pace, instead of
    jumping back at once, which no car can do. Real views (offset 0) keep the real path."""
    ego = shards.ego_in_view(view_offset)  # where the real path starts, from the viewpoint
    remaining = 1.0 - np.arange(1, FUTURE_WAYPOINTS + 1) / FUTURE_WAYPOINTS
    moved = real_path.astype(np.float64) - remaining[None, :, None] * ego[:, None, :]
    return moved.astype(np.float32)


def view_pose(position: np.ndarray, yaw: Any, side_m: Any, turn_rad: Any
              ) -> tuple[np.ndarray, Any]:
    """The viewpoint of a shifted view: ``position`` ((2,) or (T, 2)) moved ``side_m`` to
    the ego's left and ``yaw`` turned by ``turn_rad`` (scalars or (T,) arrays)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    normal = np.stack([-np.sin(yaw), np.cos(yaw)], axis=-1)
    xy = np.asarray(position, dtype=np.float64) + np.asarray(side_m)[..., None] * normal
    return xy, yaw + turn_rad


def shift_view(snapshot: Snapshot, side_m: float, turn_rad: float) -> Snapshot:
    """The snapshot with its ego at the shifted viewpoint (:func:`view_pose`); the sensors
    then look from there, and the rest of the world is unchanged."""
    ego = snapshot.ego
    assert ego is not None
    xy, yaw = view_pose(ego.position, ego.yaw_rad, side_m, turn_rad)
    return dataclasses.replace(snapshot, ego=dataclasses.replace(ego, position=xy,
                                                                 yaw_rad=float(yaw)))


def future_waypoints(positions: np.ndarray, yaws: np.ndarray,
                     view_xy: np.ndarray | None = None,
                     view_yaw: np.ndarray | None = None) -> np.ndarray:
    """(T, 4, 2) float32: for each frame, the next 4 positions in that frame's ego frame,
    or in the frame of its viewpoint (``view_xy`` (T, 2), ``view_yaw`` (T,)) where given
    (rows without 4 successors are filled with the last position)."""
    t = len(positions)
    origin = positions if view_xy is None else view_xy
    heading = yaws if view_yaw is None else view_yaw
    idx = np.minimum(np.arange(t)[:, None] + np.arange(1, FUTURE_WAYPOINTS + 1)[None], t - 1)
    out = np.empty((len(origin), FUTURE_WAYPOINTS, 2), dtype=np.float32)
    for i in range(len(origin)):
        out[i] = world_to_ego(positions[idx[i]], origin[i], float(heading[i]))
    return out


def make_jobs(config: CollectConfig, out: Path, resume: bool = False) -> list[Job]:
    """The collection's routes in a fixed order, written to (or, on resume, read from)
    ``out/routes.xml`` so a resumed run drives exactly the same routes. A fresh run
    replaces a routes.xml that a failed run left behind."""
    from pipeline.routes.generate import generate_routes
    from pipeline.routes.leaderboard import load_routes, load_specs, write_routes

    routes_path = out / "routes.xml"
    if resume and routes_path.is_file():
        specs = load_routes(routes_path)
    elif config.routes_file:
        from networks.routing.planner import plan_route

        specs = load_specs(Path(config.routes_file), config.towns[0] if config.towns else None)
        for spec in specs:  # a bad route fails here (~3 ms each), not after the good ones ran
            plan_route(spec)
        write_routes(routes_path, specs)
    else:
        groups = [
            generate_routes(town, kind, config.count, config.seed + 7919 * t + 104729 * k)
            for t, town in enumerate(config.towns)
            for k, kind in enumerate(config.kinds)
        ]
        specs = interleave(groups)
        if not specs:
            kinds, towns = "/".join(config.kinds), ", ".join(config.towns)
            raise PipelineError(f"no {kinds} routes found in {towns}")
        write_routes(routes_path, specs)
    return [Job(i, spec, route_seed(config.seed, i)) for i, spec in enumerate(specs)]


def interleave(groups: Sequence[Sequence[RouteSpec]]) -> list[RouteSpec]:
    """Round-robin over (town, kind) groups, so every prefix of the route list (a dataset
    cut at a target size) has about the same mix of towns and maneuvers."""
    out: list[RouteSpec] = []
    for i in range(max((len(g) for g in groups), default=0)):
        out += [g[i] for g in groups if i < len(g)]
    return out


def collect(
    config: CollectConfig, out: Path, *, resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Collect a dataset into ``out``; returns the manifest."""
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out} is a file, not a dataset directory")
    if (out / "manifest.json").exists() and not resume:
        raise DatasetError(f"{out} already holds a dataset; pass --resume or choose another --out")
    # without a manifest nothing counts as done: a resume of a run killed on its first
    # route starts afresh, with this run's settings and routes
    resume = resume and (out / "manifest.json").exists()
    if resume:
        _check_resumable(out, config)
    created = not out.exists()
    with OutputLock(out, "collection"):  # makes OUT
        return _collect(config, out, resume, created, progress)


def _collect(config: CollectConfig, out: Path, resume: bool, created: bool,
             progress: Callable[[int, int], None] | None) -> dict[str, Any]:
    try:
        jobs = make_jobs(config, out, resume)
    except BaseException:  # bad routes or towns: leave no folder behind that we made
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise
    done: dict[int, shards.ShardInfo] = {}
    started_ns = time.time_ns()
    if resume:
        for entry in shards.read_manifest(out)["shards"]:
            if entry["frames"] == 0 or (out / "shards" / entry["file"]).is_file():
                done[int(entry["file"].split("_", 1)[0])] = shards.ShardInfo(**entry)
        # whole shards a killed run wrote after its last manifest (same settings: checked)
        done |= _finished_on_disk(out, jobs, done, since_ns=0)
    todo = [job for job in jobs if job.index not in done]
    if progress:
        progress(len(done), len(jobs))
    try:
        for job, info in _run_jobs(todo, config, out):
            done[job.index] = info
            if _reached_target(done, config.target_frames, jobs):
                break
            _write_manifest(out, config, done, jobs)
            if progress:
                progress(len(done), len(jobs))
    except KeyboardInterrupt:  # record every route this run finished, in turn or not
        done |= _finished_on_disk(out, jobs, done, since_ns=started_ns)
        _write_manifest(out, config, done, jobs)
        raise
    finally:
        shards.ShardImage.release()  # routes collected in this process kept it
    return _write_manifest(out, config, done, jobs)


def _finished_on_disk(out: Path, jobs: Sequence[Job], done: dict[int, shards.ShardInfo], *,
                      since_ns: int) -> dict[int, shards.ShardInfo]:
    """Shards of jobs not in ``done`` that lie whole in OUT/shards (written atomically)
    and were written at ``since_ns`` or later, with their manifest entries rebuilt."""
    found = {}
    for job in jobs:
        path = out / "shards" / job.shard_name
        if job.index in done or not path.is_file() or path.stat().st_mtime_ns < since_ns:
            continue
        try:
            command = shards.load_shard(out, job.shard_name, ("command",))["command"]
        except DatasetError:
            continue  # not a whole shard after all: it is driven again
        found[job.index] = shards.ShardInfo(
            job.spec.route_id, job.spec.town, job.shard_name, len(command),
            shards.command_counts(command), shards.file_sha256(path))
    return found


def _reached_target(
    done: dict[int, shards.ShardInfo], target: int | None, jobs: Sequence[Job]
) -> bool:
    """True once the finished prefix of routes (in index order) holds ``target`` frames."""
    if target is None:
        return False
    total = 0
    for job in jobs:
        if job.index not in done:
            return False
        total += done[job.index].frames
        if total >= target:
            return True
    return False


def _kept(done: dict[int, shards.ShardInfo], target: int | None) -> list[shards.ShardInfo]:
    """The shards the dataset keeps: all, or the shortest index prefix reaching the target."""
    kept, total = [], 0
    for index in sorted(done):
        if target is not None and total >= target:
            break
        kept.append(done[index])
        total += done[index].frames
    return kept


# What a resumed collection may change: how it runs, how much it keeps and how the
# bridge reads actors (the same data either way), not what it records. Every other
# setting must be the one the manifest holds; the routes are those of OUT/routes.xml.
RESUME_MAY_CHANGE = frozenset({"workers", "backend", "address", "target_frames",
                               "rollout.actor_regions"})


def _manifest_config(config: CollectConfig) -> dict[str, Any]:
    """The config as the manifest holds it (JSON values: tuples become lists)."""
    return json.loads(json.dumps({**asdict(config), "rollout": asdict(config.rollout)}))


def _check_resumable(out: Path, config: CollectConfig) -> None:
    """Refuse to resume ``out`` with settings that change the data its shards hold (a
    setting the manifest predates counts as its default)."""
    from model.resume import changed_setting, flat

    defaults = flat(_manifest_config(CollectConfig(towns=("-",))))  # towns: always stored
    now = {k: v for k, v in flat(_manifest_config(config)).items() if k not in RESUME_MAY_CHANGE}
    changed = changed_setting(flat(shards.read_manifest(out).get("config", {})), now,
                              defaults=defaults, paths=("routes_file",))
    if changed is not None:
        key, before, value = changed
        raise DatasetError(f"cannot resume {out}: {key} was {before}, now {value}")


def _write_manifest(out: Path, config: CollectConfig, done: dict[int, shards.ShardInfo],
                    jobs: Sequence[Job]) -> dict[str, Any]:
    manifest = {
        "format": shards.FORMAT,
        "config": _manifest_config(config),
        "seed": config.seed,
        "routes_total": len(jobs),
        "versions": {"python": platform.python_version(), "numpy": np.__version__,
                     "torch": _version("torch"), "sumo": _version("eclipse-sumo"),
                     "sumodrive": code_commit()},
        "shards": [s.to_json() for s in _kept(done, config.target_frames)],
    }
    atomic_write_json(out / "manifest.json", manifest)
    return manifest


@functools.cache
def code_commit() -> str | None:
    """The git commit of the code that drives (the expert, the bridge, the sensors), with
    "+dirty" when the work tree has changes; None outside a git checkout. Datasets keep it
    (manifest versions.sumodrive), so a dataset says which expert recorded it."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=10)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--",
                                "networks", "sumo_bridge", "sensors", "model", "pipeline"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        return None
    return head.stdout.strip() + ("+dirty" if dirty else "")


def _version(distribution: str) -> str:
    """Installed version without importing the package (importing torch costs seconds)."""
    from importlib.metadata import version

    return version(distribution)


def _run_jobs(todo: Sequence[Job], config: CollectConfig, out: Path):
    """Yield (job, shard info) in index order, up to ``workers`` routes at once on
    ``config.backend`` (ray tasks return their shard's bytes; this process writes them)."""
    from functools import partial

    from pipeline.backends import run_ordered

    results = run_ordered(partial(collect_route, config=config), todo, workers=config.workers,
                          backend=config.backend, address=config.address, out=out)
    yield from zip(todo, results, strict=True)


def collect_route(job: Job, config: CollectConfig, out: Path) -> shards.ShardInfo:
    """Plan, drive and record one route; write its shard. Runs in a worker process; what
    the route's agent launched ends with the route."""
    from pipeline.backends import ending_what_it_starts

    with ending_what_it_starts():
        return _collect_route(job, config, out)


def _collect_route(job: Job, config: CollectConfig, out: Path) -> shards.ShardInfo:
    from networks.routing.planner import plan_route
    from pipeline.evaluation.criteria import TERMINAL_CRITERIA
    from pipeline.evaluation.monitor import RouteMonitor
    from pipeline.expert.agent import ExpertAgent
    from sensors.rig import SensorRig

    route = plan_route(job.spec)
    if config.agent == "expert":
        expert: Any = ExpertAgent()
    else:
        from pipeline.evaluation.agents import make_agent

        expert = make_agent(config.agent, config.agent_config)
    rig = SensorRig(image_px=config.image_px, bev_px=config.bev_px)
    recorder = Recorder(expert, rig, np.random.default_rng([job.seed, 2]),
                        config.shift_views, np.random.default_rng([job.seed, 3]))
    # A dataset keeps no infractions: only the criteria that end a route run (same end).
    monitor = RouteMonitor(TERMINAL_CRITERIA)
    result = run_route(route, expert, job.seed, config.rollout, [monitor, recorder])
    columns = recorder.columns()
    frames = len(columns.get("position", ()))
    digest = shards.write_shard(out / "shards" / job.shard_name, columns) if frames else None
    log.info("route %s: %d frames, %s", job.spec.route_id, frames, result.end_reason)
    commands = shards.command_counts(np.asarray(columns["command"])) if frames else {}
    return shards.ShardInfo(job.spec.route_id, job.spec.town, job.shard_name, frames, commands,
                            digest)
