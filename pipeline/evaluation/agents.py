"""Agents by spec: the expert, a baseline, a training checkpoint, or your own class.

A spec is ``"expert"``, ``"baseline:NAME"``, the path of a checkpoint (``.pt``),
``"package.module:ClassName"``, ``"path/to/file.py:ClassName"`` or a CARLA Leaderboard
agent, ``"leaderboard:path/to/agent.py[:ClassName]"`` (:mod:`pipeline.leaderboard`).
A class of your own is built as ``ClassName(config)`` with the ``--agent-config`` path,
or ``ClassName()`` without one, and must follow :class:`model.agents.Agent`: ``privileged`` and
``needs_sensors`` flags, ``reset(route, rng)`` per route, ``act(observation) -> Control``
per tick. Its exceptions become :class:`AgentError` (the run is recorded as
``failed_agent`` with the exception's type and message), never a dead batch.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import importlib.util
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from model.errors import CheckpointError
from pipeline.errors import PipelineError
from sumo_bridge.snapshot import Control

EXPERT = "expert"
BASELINE_PREFIX = "baseline:"
LEADERBOARD_PREFIX = "leaderboard:"


class AgentSpecError(PipelineError):
    """An agent spec that names no loadable agent."""


class AgentError(PipelineError):
    """An exception raised inside a user's agent."""


def is_plugin(spec: str) -> bool:
    """A class of the user's own (MODULE:CLASS, FILE.py:CLASS or a Leaderboard agent)."""
    return ":" in spec and not spec.startswith(BASELINE_PREFIX)


def is_leaderboard(spec: Any) -> bool:
    return isinstance(spec, str) and spec.startswith(LEADERBOARD_PREFIX)


def is_checkpoint(spec: Any) -> bool:
    """Whether ``spec`` names a training checkpoint (a path, not another kind of spec)."""
    return (isinstance(spec, str) and spec != EXPERT and not spec.startswith(BASELINE_PREFIX)
            and not is_plugin(spec))


def check_spec(spec: Any, config: str | None = None) -> Any:
    """Fail before a batch on an agent no route could run: builds it once here and returns
    that trial agent (None for the expert, an agent object and a Leaderboard agent, which
    are not built here). What its constructor launched has ended by then."""
    if not isinstance(spec, str) or spec == EXPERT:
        return None
    if not spec.startswith(BASELINE_PREFIX) and not is_plugin(spec) and not Path(spec).is_file():
        raise CheckpointError(f"agent must be 'expert', '{BASELINE_PREFIX}NAME', a checkpoint "
                              f"file, MODULE:CLASS / FILE.py:CLASS or "
                              f"{LEADERBOARD_PREFIX}FILE.py; {spec} not found")
    if config is not None and not Path(config).is_file():
        raise AgentSpecError(f"agent {spec}: --agent-config {config} not found")
    if is_leaderboard(spec):
        from pipeline.leaderboard.adapter import check

        check(spec)  # without importing it: the Leaderboard builds agents per route
        return None
    from pipeline.backends import ending_what_it_starts

    with ending_what_it_starts():  # what its constructor launched goes with this agent
        return make_agent(spec, config)


def make_agent(spec: Any, config: str | None = None) -> Any:
    """The agent a spec names (an agent object is returned as it is)."""
    if not isinstance(spec, str):
        return spec
    if spec == EXPERT:
        from pipeline.expert.agent import ExpertAgent

        return ExpertAgent()
    if spec.startswith(BASELINE_PREFIX):
        from model.baselines import make_baseline

        return make_baseline(spec[len(BASELINE_PREFIX):])
    if is_leaderboard(spec):
        from pipeline.leaderboard.adapter import LeaderboardAgent

        return LeaderboardAgent(spec, config)
    if is_plugin(spec):
        return GuardedAgent(_build(spec, config))
    from model.agent import load_agent

    return load_agent(Path(spec))


def _build(spec: str, config: str | None) -> Any:
    target, _, name = spec.rpartition(":")
    cls = getattr(load_module(target, spec), name, None)
    if not isinstance(cls, type):
        raise AgentSpecError(f"agent {spec}: {target} has no class {name!r}")
    if config is not None and not Path(config).is_file():
        raise AgentSpecError(f"agent {spec}: --agent-config {config} not found")
    try:
        agent = cls(config) if config is not None else cls()
    except (Exception, SystemExit) as exc:  # user code: any failure is the agent's
        raise AgentSpecError(f"agent {spec}: its constructor raised "
                             f"{type(exc).__name__}: {exc}") from None
    missing = [m for m in ("reset", "act") if not callable(getattr(agent, m, None))]
    if missing:
        raise AgentSpecError(f"agent {spec}: {name} lacks {', '.join(missing)} "
                             "(see model.agents.Agent)")
    return agent


def load_module(target: str, spec: str) -> Any:
    """The module a spec's target names: a .py file (loaded once per process) or an
    importable module; failures are one-line AgentSpecErrors."""
    if target.endswith(".py"):
        path = Path(target).resolve()
        if not path.is_file():
            raise AgentSpecError(f"agent {spec}: {target} not found")
        key = "sumodrive_agent_" + hashlib.sha1(str(path).encode()).hexdigest()[:12]
        if key in sys.modules:
            return sys.modules[key]
        loader = importlib.util.spec_from_file_location(key, path)
        if loader is None or loader.loader is None:
            raise AgentSpecError(f"agent {spec}: {target} is not a Python file")
        module = importlib.util.module_from_spec(loader)
        sys.modules[key] = module
        try:
            loader.loader.exec_module(module)
        except (Exception, SystemExit) as exc:  # a module that exits at import fails too
            del sys.modules[key]
            raise AgentSpecError(f"agent {spec}: importing {target} raised "
                                 f"{type(exc).__name__}: {exc}") from None
        return module
    try:
        return importlib.import_module(target)
    except ImportError as exc:
        raise AgentSpecError(f"agent {spec}: cannot import {target} ({exc})") from None
    except (Exception, SystemExit) as exc:
        raise AgentSpecError(f"agent {spec}: importing {target} raised "
                             f"{type(exc).__name__}: {exc}") from None


class GuardedAgent:
    """A user's agent with its exceptions turned into AgentError; every other attribute
    (privileged, needs_sensors, sensor_resolution, reads_camera, actor_region) is its own."""

    def __init__(self, agent: Any) -> None:
        self._agent = agent
        self.privileged = bool(getattr(agent, "privileged", False))
        self.needs_sensors = bool(getattr(agent, "needs_sensors", not self.privileged))

    def __getattr__(self, name: str) -> Any:
        if name == "_agent":  # not set yet (while unpickling in a worker)
            raise AttributeError(name)
        return getattr(self._agent, name)

    def reset(self, route: Any, rng: np.random.Generator) -> None:
        self._call("reset", route, rng)

    def act(self, observation: Any) -> Control:
        control = self._call("act", observation)
        if not isinstance(control, Control):
            raise AgentError(f"{type(self._agent).__name__}.act returned a "
                             f"{type(control).__name__}, not a sumo_bridge.snapshot.Control")
        return control

    def destroy(self) -> None:
        """The route is over: the agent's own ``destroy``, if it has one, guarded too."""
        if callable(getattr(self._agent, "destroy", None)):
            self._call("destroy")

    def _call(self, method: str, *args: Any) -> Any:
        name = f"{type(self._agent).__name__}.{method}"
        try:
            with _time_limit(AGENT_CALL_LIMIT_S, name):
                return getattr(self._agent, method)(*args)
        except AgentError:
            raise
        except (Exception, SystemExit) as exc:  # user code: any failure is the agent's
            raise AgentError(f"{name} raised {type(exc).__name__}: {exc}") from None


# ours: a call of a user's agent that takes longer than this [s] of wall time fails its
# route (the Leaderboard's watchdog stops a route whose agent stops answering)
AGENT_CALL_LIMIT_S = 120.0


@contextlib.contextmanager
def _time_limit(seconds: float, name: str) -> Iterator[None]:
    """Raise AgentError in the block once it has run ``seconds`` of wall time (a timer
    signal; only in the main thread, where Python delivers signals)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(
            signal, "setitimer"):
        yield
        return

    def expire(signum: int, frame: Any) -> None:
        raise AgentError(f"{name} did not return within {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
