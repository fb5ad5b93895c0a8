"""Routes driven side by side by one learned agent, its network run once for all of them.

libsumo runs one simulation per process, so a group of routes is a small family of
processes: the group's process holds the network (a :class:`model.inference.WaypointNet`
built from the checkpoint) and starts up to ``batch`` route processes, each of which
drives one route at a time from the group's list through :func:`run_task`, as a
one-route worker would, with an agent whose network is a pipe to the group. At every tick
where the network runs, each route sends its sample and waits; once every route that is
under way has sent one, the group runs them in one forward pass and answers each. A route
that ends leaves the batch and its process takes the next route of the list. Route
processes outlive their group: the next group the same worker runs (a study's next
checkpoint) drives with them, warm.

A route's waypoints do not depend on which routes share its forward pass (a row gets the
same bits in any forward, see model/inference.py), so every record is the one a route
gets alone, whatever the batch size or the number of groups.
"""

from __future__ import annotations

import logging
import os
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from model.agent import TransFuserAgent
from model.agents import AgentInput, NetInput, check_input
from model.config import ModelConfig
from networks.routing.plan import DenseRoute
from pipeline.backends import ROUTE_TOWNS_ENV, route_context
from pipeline.evaluation.batch import EvalTask, run_task, write_failure
from sumo_bridge.snapshot import SIM_STEP_S, Control

log = logging.getLogger(__name__)

STOP_WAIT_S = 5.0  # a route process that has not ended this long after "stop" is killed
# Routes per group at most, in multiples of its batch: a group reports when all its routes
# are done, so smaller groups move the progress bar (and balance the workers) more often.
GROUP_BATCHES_MAX = 4


@dataclass(frozen=True, slots=True)
class EvalGroup:
    """Routes one group drives, ``batch`` at a time, with one checkpoint agent."""

    tasks: tuple[EvalTask, ...]
    batch: int


def make_groups(tasks: Sequence[EvalTask], workers: int, batch: int) -> list[EvalGroup]:
    """Split ``tasks`` (in order) into groups of nearly equal size: as many as keep every
    worker busy, each at most GROUP_BATCHES_MAX batches long and at least one batch (more
    routes side by side beat more groups)."""
    n = len(tasks)
    cap = GROUP_BATCHES_MAX * batch
    count = max(1, min(workers * -(-n // (workers * cap)), -(-n // batch)))
    size = -(-n // count)
    return [EvalGroup(tuple(tasks[i:i + size]), batch) for i in range(0, n, size)]


def run_group_into(group: EvalGroup, out: Path) -> tuple[str, ...]:
    """:func:`run_group` writing under ``out`` (OUT locally, a scratch dir on a Ray node)."""
    import dataclasses

    tasks = tuple(dataclasses.replace(t, out=str(out)) for t in group.tasks)
    return run_group(EvalGroup(tasks, group.batch))


def lost_group(group: EvalGroup) -> tuple[str, ...]:
    """The group's process kept dying: every route of it is recorded as lost."""
    for task in group.tasks:
        write_failure(task, "failed_worker_died", "worker process died", 0.0)
    return tuple("failed_worker_died" for _ in group.tasks)


@dataclass(slots=True)
class _Route:
    """The group's view of one route process."""

    process: Any
    conn: Connection
    task: int | None = None  # index into the group's tasks, None when idle
    under_way: bool = False  # between the agent's reset and its destroy
    request: NetInput | None = None
    ended: bool = False


_IDLE: list[_Route] = []  # route processes kept between groups run by this process


@dataclass(slots=True)
class _Group:
    tasks: tuple[EvalTask, ...]
    config: ModelConfig
    queue: deque[int]
    statuses: list[str | None]
    routes: list[_Route] = field(default_factory=list)
    stats: dict[str, float] = field(default_factory=dict)

    def start_route(self) -> None:
        """Put one more route process to work: an idle one this process kept from an
        earlier group (its imports and town caches warm), else a new one."""
        while _IDLE:
            route = _IDLE.pop()
            if route.process.is_alive():
                break
        else:
            context = route_context()
            ours, theirs = context.Pipe()
            forked = context.get_start_method() == "forkserver"
            process = context.Process(target=_route_main,
                                      args=(theirs, None if forked else os.getpid()),
                                      name="sumodrive-route", daemon=True)
            process.start()
            theirs.close()
            route = _Route(process, ours)
        self.routes.append(route)
        self.assign(route)

    def assign(self, route: _Route) -> None:
        route.under_way, route.request = False, None
        if not self.queue:
            route.task = None
            return
        route.task = self.queue.popleft()
        route.conn.send(("task", self.tasks[route.task], self.config))

    def lose(self, route: _Route) -> None:
        """A route process died: its route is recorded as lost, the next starts afresh."""
        route.ended = True
        route.conn.close()
        if route.task is not None:
            task = self.tasks[route.task]
            log.error("route %s seed %d: its process died", task.spec.route_id, task.seed)
            write_failure(task, "failed_worker_died", "worker process died", 0.0)
            self.statuses[route.task] = "failed_worker_died"
            route.task = None
        if self.queue:
            self.start_route()


def run_group(group: EvalGroup, stats: dict[str, float] | None = None) -> tuple[str, ...]:
    """Drive every route of ``group`` (writing its records); returns their statuses.
    ``stats``, when given, receives the simulated seconds driven (``sim_s``) and the CPU
    seconds the network (``network_cpu_s``) and the route processes' rollouts
    (``rollout_cpu_s``, from each route's reset to its end) took."""
    import torch

    from model.agent import load_net
    from model.errors import CheckpointError
    from pipeline.backends import WORKER_THREADS_ENV

    torch.set_num_threads(1)
    for key, value in WORKER_THREADS_ENV.items():  # route processes inherit it at start,
        os.environ.setdefault(key, value)  # before their numpy and torch load
    # the fork server, started with this process's first route process, loads these towns
    os.environ[ROUTE_TOWNS_ENV] = ",".join(sorted({t.spec.town for t in group.tasks}))
    spec = group.tasks[0].agent
    try:
        net = load_net(Path(spec))  # kept: this worker's next group may drive it again
    except CheckpointError as exc:
        for task in group.tasks:
            write_failure(task, "failed_agent", f"CheckpointError: {exc}", 0.0)
        return tuple("failed_agent" for _ in group.tasks)
    state = _Group(group.tasks, net.config, deque(range(len(group.tasks))),
                   [None] * len(group.tasks))
    if stats is not None:
        state.stats = stats
    stats = state.stats
    for key in ("sim_s", "network_cpu_s", "rollout_cpu_s"):
        stats.setdefault(key, 0.0)
    try:
        for _ in range(min(group.batch, len(group.tasks))):
            state.start_route()
        _serve(state, net)
    except BaseException:
        _stop(state.routes)
        raise
    _IDLE.extend(r for r in state.routes if not r.ended)  # for this process's next group
    return tuple(s or "failed_worker_died" for s in state.statuses)


def close_route_processes() -> None:
    """Stop the route processes this process keeps idle between groups (they also end
    with it: they are daemons and die with their parent)."""
    _stop(_IDLE)
    _IDLE.clear()


def _serve(state: _Group, net: Any) -> None:
    """Answer the route processes until every route is done."""
    while True:
        busy = [r for r in state.routes if r.task is not None and not r.ended]
        if not busy:
            return
        for ready in wait([r.conn for r in busy]):
            route = next(r for r in busy if r.conn is ready)
            conn = route.conn
            try:
                kind, payload = conn.recv()
            except (EOFError, OSError):
                state.lose(route)
                continue
            if kind == "begin":
                route.under_way = True
            elif kind == "end":
                route.under_way, route.request = False, None
            elif kind == "predict":
                try:
                    check_input(payload, state.config)
                except ValueError as exc:
                    conn.send(("error", str(exc)))
                else:
                    route.request = payload
            elif kind == "done":
                assert route.task is not None
                status, rollout_cpu_s, sim_s = payload
                state.statuses[route.task] = status
                state.stats["rollout_cpu_s"] += rollout_cpu_s
                state.stats["sim_s"] += sim_s
                state.assign(route)
        waiting = [r for r in state.routes if r.under_way and not r.ended]
        if waiting and all(r.request is not None for r in waiting):
            started = time.process_time()
            outs = net.predict([r.request for r in waiting])
            state.stats["network_cpu_s"] += time.process_time() - started
            for route, waypoints in zip(waiting, outs, strict=True):
                route.request = None
                route.conn.send(("waypoints", waypoints))


def _stop(routes: list[_Route]) -> None:
    for route in routes:
        if not route.ended:
            try:
                route.conn.send(("stop", None))
            except OSError:
                pass
    for route in routes:
        route.process.join(STOP_WAIT_S)
        if route.process.is_alive():
            route.process.kill()
            route.process.join()


class PipeNet:
    """A WaypointPredictor that asks the group's process (route-process side)."""

    def __init__(self, conn: Connection, config: ModelConfig) -> None:
        self.conn, self.config = conn, config

    def predict(self, samples: Sequence[NetInput]) -> list[npt.NDArray[np.float64]]:
        out = []
        for sample in samples:
            self.conn.send(("predict", sample))
            kind, payload = self.conn.recv()
            if kind == "error":
                raise ValueError(payload)
            out.append(payload)
        return out


class LockstepAgent(TransFuserAgent):
    """The TransFuser agent of a route process: tells the group when its route is under
    way (reset) and when it is over (destroy), so that the group never waits for a route
    that is planning, rendering or writing its record."""

    def __init__(self, net: PipeNet) -> None:
        super().__init__(net)
        self._conn = net.conn
        self.rollout_cpu_s = 0.0  # CPU time from reset to destroy, for the bench
        self.acts = 0
        self._started = 0.0

    def reset(self, route: DenseRoute, rng: np.random.Generator) -> None:
        super().reset(route, rng)
        self._conn.send(("begin", None))
        self._started = time.process_time()

    def act(self, observation: AgentInput) -> Control:
        self.acts += 1
        return super().act(observation)

    def destroy(self) -> None:
        self.rollout_cpu_s += time.process_time() - self._started
        self._conn.send(("end", None))


def _route_main(conn: Connection, parent: int | None) -> None:
    """A route process: drive the routes the group sends until it says stop. ``parent``:
    the group's process id, or None when forked from the fork server, which is then the
    parent to die with (the server ends with the group: its control pipe closes)."""
    from pipeline.backends import _init_pool_worker, one_thread_per_job

    _init_pool_worker(os.getppid() if parent is None else parent)
    with one_thread_per_job():
        while True:
            try:
                kind, *payload = conn.recv()
            except (EOFError, OSError):
                return
            if kind != "task":
                return
            task, config = payload
            agent = LockstepAgent(PipeNet(conn, config))
            status = run_task(task, agent=agent)
            conn.send(("done", (status, agent.rollout_cpu_s, agent.acts * SIM_STEP_S)))
