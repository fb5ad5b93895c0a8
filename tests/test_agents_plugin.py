"""Your own agent from the CLI and from Python: the README's example agent drives a real
route as FILE.py:CLASS; a missing file or class is one line; an exception inside an agent
fails its route, not the batch."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

QUIET = ["--vehicles", "10", "--pedestrians", "5", "--scenario-rate", "0", "--no-progress"]


def _readme_agent(tmp_path: Path) -> Path:
    """The README's example agent, written as the user would save it."""
    text = (REPO / "README.md").read_text()
    code = re.search(r"<!-- example-agent -->\n```python\n(.*?)```", text, re.S)
    assert code is not None, "the README lost its example agent"
    assert len(code.group(1).strip().splitlines()) <= 25
    path = tmp_path / "my_agent.py"
    path.write_text(code.group(1))
    return path


@pytest.fixture(scope="module")
def routes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from pipeline.routes.generate import generate_routes
    from pipeline.routes.leaderboard import write_routes

    path = tmp_path_factory.mktemp("routes") / "tiny.xml"
    write_routes(path, generate_routes("Town05", "tiny", 2, seed=6))
    return path


def _user_agent(folder: Path, name: str, reset: str, act: str, head: str = "",
                destroy: str | None = None) -> str:
    """The --agent spec of a privileged agent class ``name`` saved in ``folder``: ``reset``
    and ``act`` (and ``destroy``, if given) are the bodies of its methods (indented lines),
    ``head`` its module's imports."""
    path = folder / f"{name.lower()}.py"
    end = "" if destroy is None else f"\n    def destroy(self):\n{destroy}\n"
    path.write_text(f"{head}\n\nclass {name}:\n    privileged, needs_sensors = True, False\n\n"
                    f"    def reset(self, route, rng):\n{reset}\n\n"
                    f"    def act(self, observation):\n{act}\n{end}")
    return f"{path}:{name}"


def _evaluate(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline", "evaluate", *args, *QUIET],
                          cwd=REPO, capture_output=True, text=True, timeout=600)


def _evaluate_agent(agent: str, routes: Path, tmp_path: Path, workers: int
                    ) -> tuple[subprocess.CompletedProcess, list[dict]]:
    """``evaluate --agent AGENT`` on ``routes`` into tmp_path/eval: the finished process
    and the records it wrote."""
    done = _evaluate("--agent", agent, "--routes", str(routes), "--workers", str(workers),
                     "--out", str(tmp_path / "eval"))
    records = [json.loads(p.read_text()) for p in (tmp_path / "eval" / "records").glob("*.json")]
    return done, records


@pytest.mark.sumo
def test_the_readme_agent_drives_its_routes_from_the_cli(routes: Path, tmp_path: Path) -> None:
    agent = _readme_agent(tmp_path)
    done = _evaluate("--agent", f"{agent}:FollowRoute", "--routes", str(routes),
                     "--out", str(tmp_path / "eval"))
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert summary["failed_runs"]["count"] == 0
    assert summary["route_completion"] > 50.0  # it follows the route, unlike driving blind


@pytest.mark.sumo
def test_an_agent_object_from_python(routes: Path, tmp_path: Path) -> None:
    from pipeline.evaluation.agents import make_agent
    from pipeline.evaluation.batch import evaluate_routes

    sys.path.insert(0, str(_readme_agent(tmp_path).parent))
    try:
        agent = make_agent("my_agent:FollowRoute")
        summary = evaluate_routes(agent, routes, out=tmp_path / "eval", progress=False)
    finally:
        sys.path.remove(str(tmp_path))
    assert summary["routes_ok"] == 2 and summary["route_completion"] > 50.0


def test_bad_agent_specs_are_one_line(routes: Path, tmp_path: Path) -> None:
    agent = _readme_agent(tmp_path)
    missing_config = ["--agent-config", str(tmp_path / "missing.yaml")]
    for args, words in (([f"{tmp_path}/none.py:X"], "not found"),
                        ([f"{agent}:NoSuchClass"], "no class 'NoSuchClass'"),
                        (["no_such_module_xyz:Agent"], "cannot import"),
                        ([f"{agent}:FollowRoute", *missing_config], "missing.yaml not found")):
        done = _evaluate("--agent", *args, "--routes", str(routes), "--out", str(tmp_path / "o"))
        assert done.returncode == 2, done.stderr[-2000:]
        line = done.stderr.strip().splitlines()
        assert len(line) == 1 and words in line[0] and "Traceback" not in done.stderr


@pytest.mark.sumo
def test_an_exception_inside_an_agent_fails_its_route_not_the_batch(routes: Path,
                                                                    tmp_path: Path) -> None:
    agent = _user_agent(tmp_path, "Crashes", "        self.ticks = 0",
                        "        self.ticks += 1\n"
                        "        if self.ticks > 200:\n"
                        "            raise KeyError('lost my map')\n"
                        "        return Control(throttle=0.3)",
                        head="from sumo_bridge.snapshot import Control")
    done, records = _evaluate_agent(agent, routes, tmp_path, 2)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    assert "2 whose agent crashed mid-drive" in done.stdout
    assert [r["status"] for r in records] == ["failed_agent", "failed_agent"]
    assert all("KeyError" in r["error"] and "lost my map" in r["error"] for r in records)
    # as the Leaderboard scores an "Agent crashed" route: with the progress made by then
    assert all(r["end_reason"] == "agent_crashed" and r["ticks"] == 200 for r in records)
    assert all(r["progress_pct"] > 0.0 for r in records)
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert summary["failed_runs"]["count"] == 2
    assert summary["route_completion"] == pytest.approx(
        sum(r["progress_pct"] for r in records) / 2)


@pytest.mark.sumo
def test_an_agent_that_cannot_be_set_up_drives_nothing(routes: Path, tmp_path: Path) -> None:
    agent = _user_agent(tmp_path, "Unready", "        raise OSError('no weights')",
                        "        raise AssertionError('never driven')")
    done, records = _evaluate_agent(agent, routes, tmp_path, 1)
    assert done.returncode == 2  # no route drove: the summary says so in one line
    assert "all 2 evaluated routes failed" in done.stderr and "Traceback" not in done.stderr
    assert [r["status"] for r in records] == ["failed_agent", "failed_agent"]
    assert all("no weights" in r["error"] and "progress_pct" not in r for r in records)


def test_the_readme_rollout_steps_a_real_route(tmp_path: Path) -> None:
    text = (REPO / "README.md").read_text()
    code = re.search(r"<!-- example-rollout -->\n```python\n(.*?)```", text, re.S)
    assert code is not None, "the README lost its rollout example"
    script = tmp_path / "step.py"
    script.write_text(code.group(1))
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          cwd=REPO, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    reason, rest = done.stdout.split(" ", 1)
    assert reason in ("route_timeout", "route_deviation", "agent_blocked")
    assert float(rest.split(" %")[0]) > 5.0  # it drove: 20 s at up to 5 m/s, straight ahead


def test_a_rollout_stepped_by_hand_matches_the_agent_loop() -> None:
    # The same agent driven through run_route and by stepping a Rollout with its controls
    # gives the same drive: Rollout is the closed loop evaluate runs.
    from networks.routing.planner import plan_route
    from pipeline.evaluation.monitor import RouteMonitor
    from pipeline.expert.agent import ExpertAgent
    from pipeline.rollout import Rollout, RolloutConfig, run_route
    from pipeline.routes.generate import generate_routes

    route = plan_route(generate_routes("Town05", "short", 1, seed=3)[0])
    config = RolloutConfig(vehicles=20, pedestrians=5, max_time_s=8.0)
    looped = RouteMonitor()
    result = run_route(route, ExpertAgent(), 1, config, [looped])
    stepped, agent = RouteMonitor(), ExpertAgent()
    with Rollout(route, 1, config, [stepped], agent=agent) as rollout:
        while not rollout.done:
            rollout.step(agent.act(rollout.observation))
    assert rollout.result().ticks == result.ticks == 160
    assert rollout.end_reason == result.end_reason == "route_timeout"
    assert [tuple(p) for p in stepped.outcome().path] == [tuple(p) for p in looped.outcome().path]
    with pytest.raises(RuntimeError, match="over"):
        rollout.step(agent.act(rollout.observation))


def _collect(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline", "collect", *args, "--vehicles",
                           "10", "--pedestrians", "5", "--scenario-rate", "0"],
                          cwd=REPO, capture_output=True, text=True, timeout=600)


@pytest.mark.sumo
def test_your_privileged_agent_collects_a_dataset(routes: Path, tmp_path: Path) -> None:
    """The README's agent records a dataset: it states no target point or command, so
    those labels come from the route as the learned agent's planner has them."""
    import numpy as np

    from tests.conftest import shard_arrays

    agent = _readme_agent(tmp_path)
    done = _collect("--agent", f"{agent}:FollowRoute", "--routes", str(routes), "--out",
                    str(tmp_path / "data"))
    assert done.returncode == 0, done.stderr[-2000:]
    manifest = json.loads((tmp_path / "data" / "manifest.json").read_text())
    assert manifest["config"]["agent"] == f"{agent}:FollowRoute"
    arrays = shard_arrays(tmp_path / "data")
    assert arrays, "no shard written"
    for shard in arrays.values():
        assert np.all(shard["throttle"] <= 0.5)  # its own controls, not the expert's
        assert np.all(np.isin(shard["command"], [1, 2, 3, 4, 5, 6]))
        ahead = shard["target_point"][:, 0]
        assert np.all(ahead > -5.0) and np.median(ahead) > 2.0  # ahead of the ego


@pytest.mark.parametrize("spec, message", [
    ("baseline:constant-throttle", "collect needs a privileged agent"),
    ("{agent}:Blind", "has privileged = False"),
])
def test_collect_refuses_agents_that_do_not_see_the_world(routes: Path, tmp_path: Path,
                                                         spec: str, message: str) -> None:
    agent = tmp_path / "blind.py"
    agent.write_text("class Blind:\n    privileged, needs_sensors = False, True\n"
                     "    def reset(self, route, rng): pass\n"
                     "    def act(self, observation): pass\n")
    done = _collect("--agent", spec.format(agent=agent), "--routes", str(routes), "--out",
                    str(tmp_path / "data"))
    assert done.returncode != 0 and message in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "data").exists()


def test_a_study_takes_your_privileged_agent_as_its_teacher(tmp_path: Path) -> None:
    from pipeline.study.run import _to_raw, load_study_config

    agent = _readme_agent(tmp_path)
    override = tmp_path / "study.yaml"
    override.write_text(f"teacher: {agent}:FollowRoute\n")
    config = load_study_config("smoke", override)
    assert config.teacher == f"{agent}:FollowRoute"
    assert _to_raw(config)["teacher"] == config.teacher  # study.yaml says who taught
    done = subprocess.run([sys.executable, "-m", "pipeline", "study", "--agent",
                           "baseline:constant-throttle", "--out", str(tmp_path / "study")],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode != 0 and "collect needs a privileged agent" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and not (tmp_path / "study").exists()


def test_an_agent_that_stops_answering_fails_its_call(monkeypatch: pytest.MonkeyPatch) -> None:
    """The watchdog: a call of a user's agent that runs past AGENT_CALL_LIMIT_S raises
    AgentError (its route is then scored as far as it got), and the timer is gone after."""
    import signal
    import time

    from pipeline.evaluation import agents

    class Hangs:
        privileged, needs_sensors = True, False

        def reset(self, route, rng):
            pass

        def act(self, observation):
            time.sleep(30)

    monkeypatch.setattr(agents, "AGENT_CALL_LIMIT_S", 0.2)
    guarded = agents.GuardedAgent(Hangs())
    started = time.perf_counter()
    with pytest.raises(agents.AgentError, match=r"Hangs.act did not return within 0.2 s"):
        guarded.act(None)
    assert time.perf_counter() - started < 5.0
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)
    guarded.reset(None, None)  # a call that returns in time is untouched


@pytest.mark.sumo
def test_an_agent_that_calls_sys_exit_fails_its_route(routes: Path, tmp_path: Path) -> None:
    agent = _user_agent(tmp_path, "Exits", "        pass", "        sys.exit(3)",
                        head="import sys")
    done, records = _evaluate_agent(agent, routes, tmp_path, 1)
    assert done.returncode == 0, done.stderr
    assert len(records) == 2 and all("raised SystemExit: 3" in r["error"] for r in records)


@pytest.mark.sumo
def test_an_agent_whose_destroy_fails_keeps_its_drive(routes: Path, tmp_path: Path) -> None:
    """As the Leaderboard registers a route's statistics before it destroys the agent: the
    drive is scored whole, the run is failed_agent and its error names destroy."""
    agent = _user_agent(tmp_path, "BadEnd", "        pass",
                        "        return Control(throttle=0.3)",
                        head="from sumo_bridge.snapshot import Control",
                        destroy="        raise RuntimeError('cannot close my log')")
    done, records = _evaluate_agent(agent, routes, tmp_path, 1)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    assert "2 whose agent failed once its drive was over" in done.stdout
    assert [r["status"] for r in records] == ["failed_agent", "failed_agent"]
    assert all(r["error"] == "AgentError: BadEnd.destroy raised RuntimeError: cannot close "
               "my log" for r in records)
    assert all(r["end_reason"] != "agent_crashed" and r["progress_pct"] > 0.0 for r in records)
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert summary["route_completion"] == pytest.approx(
        sum(r["progress_pct"] for r in records) / 2)


@pytest.mark.sumo
def test_processes_an_agent_starts_end_with_its_route(routes: Path, tmp_path: Path) -> None:
    """A helper process and a double-forked daemon the agent launches (both holding the
    evaluation's output pipe) are gone when evaluate returns; before, `evaluate | tail`
    waited for them."""
    pids = tmp_path / "pids.txt"
    reset = (f"        subprocess.Popen(['sleep', '300'])\n"
             f"        subprocess.Popen(['bash', '-c', '(setsid sleep 301 & echo $! >> {pids}) "
             f"; exit 0']).wait()")
    agent = _user_agent(tmp_path, "Spawns", reset, "        return Control(throttle=0.3)",
                        head="import subprocess\nfrom sumo_bridge.snapshot import Control")
    done = _evaluate("--agent", agent, "--routes", str(routes), "--workers", "2",
                     "--out", str(tmp_path / "eval"))  # times out if the pipe stays open
    assert done.returncode == 0, done.stderr
    assert "outlived it: ending them" in done.stderr
    daemons = [int(line) for line in pids.read_text().split()]
    assert len(daemons) == 2 and not [p for p in daemons if Path(f"/proc/{p}").exists()]
