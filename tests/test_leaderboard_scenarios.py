"""Leaderboard 1.0 scenario files: trigger points on a route place our scenario actors
where the Leaderboard's route scenario would fire them, and every trigger met is named in
the route's record, the types we do not simulate included."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from networks.frames import world_to_carla
from networks.routing.planner import plan_route
from pipeline.expert.agent import ExpertAgent
from pipeline.rollout import Rollout, RolloutConfig
from pipeline.routes.generate import generate_routes
from pipeline.routes.leaderboard import write_routes
from tests.conftest import REPO


def _pose(route, i: int, turn_deg: float = 0.0) -> dict[str, str]:
    x, y, yaw = world_to_carla(float(route.points[i, 0]), float(route.points[i, 1]),
                               float(route.yaw_rad[i]), (0.0, 0.0))  # Town05: no net offset
    return {"x": str(x + 0.5), "y": str(y), "z": "0.0", "pitch": "0.0",
            "yaw": str(yaw + turn_deg)}


@pytest.fixture(scope="module")
def scenario_route(tmp_path_factory):
    """A Town05 short route, its file, and a scenario file with triggers on it (a
    pedestrian crossing, a junction crossing, control loss), one facing the other way and
    one far from it."""
    tmp = tmp_path_factory.mktemp("scenarios")
    spec = generate_routes("Town05", "short", 1, 7)[0]
    route = plan_route(spec)
    write_routes(tmp / "routes.xml", [spec])

    def event(kind: str, pose: dict[str, str]) -> dict:
        return {"scenario_type": kind, "available_event_configurations": [
            {"transform": pose, "other_actors": {}}]}

    scenarios = {"available_scenarios": [{"Town05": [
        event("Scenario3", _pose(route, 45)),
        event("Scenario7", _pose(route, 20)),
        event("Scenario1", _pose(route, 15)),
        event("Scenario3", _pose(route, 120, turn_deg=180.0)),  # the oncoming direction
        event("Scenario3", {"x": "9999", "y": "0", "z": "0", "pitch": "0", "yaw": "0"}),
    ]}, {"Town01": [event("Scenario3", _pose(route, 60))]}]}
    (tmp / "scenarios.json").write_text(json.dumps(scenarios))
    return route, tmp


@pytest.mark.sumo
def test_triggers_on_the_route_place_their_actors_and_are_reported(scenario_route):
    route, tmp = scenario_route
    agent = ExpertAgent()
    config = RolloutConfig(scenario_file=str(tmp / "scenarios.json"), max_time_s=40.0)
    seen = set()
    with Rollout(route, 0, config, agent=agent) as rollout:
        report = rollout.scenarios
        while not rollout.done:
            seen |= {i for i in rollout.snapshot.actors.ids if i.startswith("scenario.")}
            rollout.step(agent.act(rollout.observation))
    assert [e["type"] for e in report] == ["Scenario1", "Scenario7", "Scenario3"]
    assert "control loss" in report[0]["skipped"]
    assert report[1]["kind"] == "red_light_runner" and report[2]["kind"] == "jaywalker"
    assert all(e["site_s_m"] >= e["route_s_m"] for e in report[1:])
    assert {i.rsplit(".", 1)[0] for i in seen} == {"scenario.red_light_runner",
                                                  "scenario.jaywalker"}


@pytest.mark.sumo
def test_without_a_file_the_rate_places_the_actors(scenario_route):
    route, _ = scenario_route
    with Rollout(route, 0, RolloutConfig(scenario_rate_per_km=20.0, max_time_s=1.0)) as rollout:
        assert rollout.scenarios == []
        assert rollout._session.scenarios.sites  # planned from the rate, as before


@pytest.mark.sumo
def test_evaluate_records_the_triggers_of_each_route(scenario_route, tmp_path):
    _, tmp = scenario_route
    done = subprocess.run(
        [sys.executable, "-m", "pipeline", "evaluate", "--agent", "expert", "--routes",
         str(tmp / "routes.xml"), "--scenarios", str(tmp / "scenarios.json"), "--out",
         str(tmp_path / "eval"), "--no-progress"], capture_output=True, text=True, cwd=REPO)
    assert done.returncode == 0, done.stderr
    record = json.loads(next((tmp_path / "eval" / "records").glob("*.json")).read_text())
    assert [e["type"] for e in record["scenarios"]] == ["Scenario1", "Scenario7", "Scenario3"]


@pytest.mark.parametrize("content, message", [
    ("{not json", "not JSON"),
    ('{"scenarios": []}', "no 'available_scenarios' list"),
    ('{"available_scenarios": [{"Town05": [{"available_event_configurations": []}]}]}',
     "Town05 scenario 0: no scenario_type"),
    ('{"available_scenarios": [{"Town05": [{"scenario_type": "Scenario3", '
     '"available_event_configurations": [{"transform": {"x": "a", "y": "0", "yaw": "0"}}]}]}]}',
     "event 0, x: 'a' is not a number"),
])
def test_a_bad_scenario_file_is_a_one_line_error(tmp_path: Path, content, message):
    (tmp_path / "s.json").write_text(content)
    write_routes(tmp_path / "routes.xml", generate_routes("Town05", "short", 1, 7))
    done = subprocess.run(
        [sys.executable, "-m", "pipeline", "evaluate", "--agent", "expert", "--routes",
         str(tmp_path / "routes.xml"), "--scenarios", str(tmp_path / "s.json"), "--out",
         str(tmp_path / "eval")], capture_output=True, text=True, cwd=REPO)
    assert done.returncode != 0
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "eval").exists()
