"""Faithful replays: the exported folder holds SUMO's trace of the drive that was scored
(the ego's trace is the record's path), it replays from anywhere it is moved to, and
`replay` makes it for a run evaluated without --export-sumo by driving it again."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.evaluation.batch import evaluate_routes
from pipeline.evaluation.replay import FCD_FILE, ego_trace
from pipeline.rollout import RolloutConfig
from pipeline.routes.generate import generate_routes
from pipeline.routes.leaderboard import write_routes
from tests.conftest import REPO

pytestmark = pytest.mark.sumo
QUIET = RolloutConfig(vehicles=20, pedestrians=10, max_time_s=15.0)


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("replay")
    write_routes(tmp / "routes.xml", generate_routes("Town05", "short", 1, 3))
    evaluate_routes("expert", tmp / "routes.xml", out=tmp / "eval", rollout_config=QUIET,
                    progress=False, export_sumo=True)
    return tmp / "eval"


def _nearest(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For each point of a, the distance to the nearest point of b."""
    return np.min(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2), axis=1)


def test_the_trace_is_the_drive_that_was_scored(exported: Path) -> None:
    record = json.loads(next((exported / "records").glob("*.json")).read_text())
    scene = exported / "sumo" / record["key"]
    times, centres = ego_trace(scene / FCD_FILE, length_m=4.9)
    path = np.asarray(record["path"], float)
    assert len(centres) > 100 and len(path) > 10
    assert _nearest(path, centres).max() < 0.3  # every recorded point lies on the trace
    t = np.linspace(0.0, 1.0, 11)[:-1, None]  # the record's path between its 2 Hz points
    dense = np.concatenate([(path[:-1, None] * (1 - t) + path[1:, None] * t).reshape(-1, 2),
                            path[-1:]])
    assert _nearest(centres, dense).max() < 0.3  # and the whole trace along the path
    assert times[-1] - times[0] == pytest.approx(record["sim_time_s"], abs=0.3)


def test_the_folder_replays_from_anywhere(exported: Path, tmp_path: Path) -> None:
    key = next((exported / "records").glob("*.json")).stem
    moved = tmp_path / "elsewhere" / "scene"
    shutil.copytree(exported / "sumo" / key, moved)
    config = (moved / "scene.sumocfg").read_text()
    assert str(exported) not in config and '<net-file value="net.net.xml"/>' in config
    done = subprocess.run([sys.executable, str(moved / "replay.py"), "--headless", "--check"],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path,
                          env={"PATH": f"{Path(sys.executable).parent}:/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr[-2000:]
    assert "replayed ego within 0.000 m of the trace" in done.stdout


def test_replay_makes_the_scene_of_a_run_evaluated_without_it(tmp_path: Path) -> None:
    write_routes(tmp_path / "routes.xml", generate_routes("Town05", "short", 1, 3))
    evaluate_routes("expert", tmp_path / "routes.xml", out=tmp_path / "eval",
                    rollout_config=QUIET, progress=False)
    assert not (tmp_path / "eval" / "sumo").exists()
    done = subprocess.run([sys.executable, "-m", "pipeline", "replay", str(tmp_path / "eval"),
                           "--route", "short_Town05_0000", "--headless"], capture_output=True,
                          text=True, timeout=300, cwd=REPO)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "driving it again" in done.stdout and "within 0.000 m" in done.stdout
    assert not (tmp_path / "eval" / ".redrive").exists()
    bad = subprocess.run([sys.executable, "-m", "pipeline", "replay", str(tmp_path / "eval"),
                          "--route", "nope"], capture_output=True, text=True, cwd=REPO)
    assert bad.returncode != 0 and "has no route 'nope'" in bad.stderr
