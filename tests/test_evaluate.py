"""Batch evaluation on real SUMO runs: records, summary, resume after a kill, determinism
across worker counts, crash isolation, artefacts, CLI errors, and the expert's RC in Town05.

Most tests drive the constant-throttle baseline (it leaves its route within ~15 s, so a
route costs about a second); the expert tests drive the real expert."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from networks.routing.plan import RouteSpec
from pipeline.evaluation.batch import evaluate_routes
from pipeline.rollout import RolloutConfig
from tests.conftest import CARLA_MAPS, CARLA_ROUTES, needs_shared, tiny_checkpoint

REPO = Path(__file__).resolve().parents[1]
BASELINE = "baseline:constant-throttle"
QUIET = RolloutConfig(vehicles=30, pedestrians=10, scenario_rate_per_km=0.0)


@pytest.fixture(scope="module")
def town05_routes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three generated short Town05 routes and one whose keypoints lie far off the road."""
    from pipeline.routes.generate import generate_routes
    from pipeline.routes.leaderboard import write_routes

    specs = generate_routes("Town05", "short", 3, seed=0)
    assert len(specs) == 3
    bad = RouteSpec("off_the_map", "Town05", np.array([[5000.0, 5000.0], [5100.0, 5000.0]]),
                    np.zeros(2))
    path = tmp_path_factory.mktemp("routes") / "town05.xml"
    write_routes(path, [*specs, bad])
    return path


def _records(out: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in sorted((out / "records").glob("*.json"))}


def _without_timing(record: dict) -> dict:
    return {k: v for k, v in record.items() if k != "wall_s"}


@pytest.mark.sumo
def test_batch_scores_records_artefacts_and_isolates_a_failing_route(town05_routes, tmp_path):
    out = tmp_path / "eval"
    summary = evaluate_routes(BASELINE, town05_routes, out=out, seeds=(0,), workers=2,
                              export_sumo=True, rollout_config=QUIET, progress=False)
    records = _records(out)
    assert len(records) == 4
    failed = [r for r in records.values() if r["status"] != "ok"]
    assert [(r["route_id"], r["status"]) for r in failed] == [("off_the_map", "failed_planning")]
    assert "RouteError" in failed[0]["error"]
    assert summary["routes_ok"] == 3 and len(summary["routes_failed"]) == 1
    # driving straight ahead leaves every route: deviation ends it, RC stays low
    ok = [r for r in records.values() if r["status"] == "ok"]
    assert all(r["end_reason"] == "route_deviation" for r in ok)
    assert 0.0 < summary["route_completion"] < 50.0
    assert summary["per_km"]["route_deviation"] == pytest.approx(3 / summary["km_driven"])
    for key in ("driving_score", "route_completion", "infraction_score", "driving_score_std"):
        assert key in summary
    # the route that failed to plan counts, as DS 0 and RC 0, in the means over 4 runs
    assert summary["failed_runs"]["by_status"] == {"failed_planning": 1}
    rows = {row["route_id"]: row for row in summary["routes"]}
    assert rows["off_the_map"]["driving_score"] == 0.0
    assert summary["driving_score"] == pytest.approx(
        sum(row["driving_score"] for row in rows.values()) / 4)
    saved = json.loads((out / "summary.json").read_text())
    assert saved["driving_score"] == pytest.approx(summary["driving_score"])
    assert (out / "summary.csv").read_text().startswith("seed,")
    for record in ok:
        png = out / "routes" / f"{record['key']}.png"
        assert png.stat().st_size > 10_000
        cfg = (out / "sumo" / record["key"] / "scene.sumocfg").read_text()
        assert "net-file" in cfg and "evaluation.add.xml" in cfg


@pytest.mark.sumo
def test_same_seed_gives_identical_records_with_one_or_two_workers(town05_routes, tmp_path):
    # the expert reacts to the seeded traffic, so its drive depends on everything simulated
    from pipeline.routes.leaderboard import load_routes, write_routes

    capped = RolloutConfig(vehicles=60, pedestrians=20, max_time_s=15.0)
    two = tmp_path / "two.xml"
    write_routes(two, load_routes(town05_routes)[:2])
    runs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        evaluate_routes("expert", two, out=out, seeds=(3,), workers=workers,
                        rollout_config=capped, progress=False)
        runs[workers] = {k: _without_timing(r) for k, r in _records(out).items()}
    assert runs[1] == runs[2]


@pytest.mark.sumo
def test_a_killed_batch_resumes_with_the_unfinished_routes(town05_routes, tmp_path):
    out = tmp_path / "eval"
    argv = [sys.executable, "-m", "pipeline", "evaluate", "--agent", BASELINE,
            "--routes", str(town05_routes), "--out", str(out), "--seeds", "0",
            "--workers", "1", "--vehicles", "30", "--pedestrians", "10",
            "--scenario-rate", "0", "--no-progress"]
    proc = subprocess.Popen(argv, cwd=REPO, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(list((out / "records").glob("*.json"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = _records(out)
    assert 2 <= len(before) < 4  # killed with routes left (a route takes about a second)
    done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    after = _records(out)
    assert len(after) == 4
    for key, record in before.items():
        assert after[key] == record  # kept as it was, not driven again
    assert "DS %" in done.stdout


@pytest.mark.sumo
def test_a_rerun_drives_again_the_runs_that_failed_outside_the_agent(town05_routes, tmp_path):
    out = tmp_path / "eval"
    first = evaluate_routes(BASELINE, town05_routes, out=out, seeds=(0,), workers=1,
                            rollout_config=QUIET, progress=False)
    records = _records(out)
    driven = next(k for k, r in records.items() if r["status"] == "ok")
    unplanned = next(k for k, r in records.items() if r["status"] == "failed_planning")
    lost = records[driven] | {"status": "failed_worker_died", "error": "worker process died"}
    (out / "records" / f"{driven}.json").write_text(json.dumps(lost))
    stale = (out / "records" / f"{unplanned}.json").stat().st_mtime_ns
    assert evaluate_routes(BASELINE, town05_routes, out=out, seeds=(0,), workers=1,
                           rollout_config=QUIET, progress=False)["failed_runs"]["count"] == 1
    again = _records(out)
    assert _without_timing(again[driven]) == _without_timing(records[driven])  # driven again
    assert (out / "records" / f"{unplanned}.json").stat().st_mtime_ns == stale  # kept
    assert first["failed_runs"]["count"] == 1


def test_cli_errors_are_one_line(tmp_path):
    bad = subprocess.run([sys.executable, "-m", "pipeline", "evaluate", "--agent", "expert",
                          "--routes", str(tmp_path / "none.xml"), "--out", str(tmp_path / "o")],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "not found" in bad.stderr
    assert "Traceback" not in bad.stderr
    ckpt = subprocess.run([sys.executable, "-m", "pipeline", "evaluate", "--agent",
                           str(tmp_path / "missing.pt"), "--routes", str(tmp_path / "r.xml"),
                           "--out", str(tmp_path / "o")],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert ckpt.returncode == 2 and "checkpoint" in ckpt.stderr and "Traceback" not in ckpt.stderr


@pytest.mark.sumo
def test_other_settings_in_the_same_out_dir_are_refused(town05_routes, tmp_path):
    from pipeline.errors import PipelineError

    out = tmp_path / "eval"
    (out / "records").mkdir(parents=True)
    (out / "run.json").write_text(json.dumps({"agent": "expert"}))
    with pytest.raises(PipelineError, match="other settings"):
        evaluate_routes(BASELINE, town05_routes, out=out, rollout_config=QUIET, progress=False)


def test_an_evaluation_folder_resumes_across_new_rollout_settings_at_their_default(tmp_path):
    """run.json keeps the rollout settings off their default; a folder written before a
    setting existed (or that lists every setting) is the same evaluation, one whose
    setting differs is not."""
    import dataclasses

    from pipeline.errors import PipelineError
    from pipeline.evaluation.batch import _claim_out_dir, settings_off_default
    from pipeline.rollout import RolloutConfig

    quiet = settings_off_default(dataclasses.asdict(QUIET))
    assert quiet and all(v != getattr(RolloutConfig(), k) for k, v in quiet.items())
    every = json.loads(json.dumps(dataclasses.asdict(QUIET)))
    for folder, rollout in (("listed", every), ("older", dict(quiet))):
        out = tmp_path / folder
        (out / "records").mkdir(parents=True)
        (out / "run.json").write_text(json.dumps({"agent": "expert", "rollout": rollout}))
        _claim_out_dir(out, {"agent": "expert", "rollout": quiet})  # no error: resumes
    other = dict(quiet, pedestrians=QUIET.pedestrians + 1)
    with pytest.raises(PipelineError, match="other settings"):
        _claim_out_dir(tmp_path / "listed", {"agent": "expert", "rollout": other})


@pytest.mark.sumo
def test_a_resume_knows_the_route_file_by_its_content_not_its_path(town05_routes, tmp_path):
    from pipeline.errors import PipelineError

    out = tmp_path / "eval"
    evaluate_routes(BASELINE, town05_routes, out=out, seeds=(0,), workers=1,
                    rollout_config=QUIET, progress=False)
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "records").glob("*.json")}
    same = tmp_path / "elsewhere" / "same.xml"
    same.parent.mkdir()
    same.write_bytes(town05_routes.read_bytes())
    evaluate_routes(BASELINE, same, out=out, seeds=(0,), workers=1, rollout_config=QUIET,
                    progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in (out / "records").glob("*.json")} == stamps
    other = tmp_path / "other.xml"
    other.write_text(town05_routes.read_text().replace("off_the_map", "off_the_map_2"))
    with pytest.raises(PipelineError, match="routes_sha1"):
        evaluate_routes(BASELINE, other, out=out, seeds=(0,), workers=1, rollout_config=QUIET,
                        progress=False)


@pytest.mark.sumo
@needs_shared
def test_town_override_runs_a_carla_route_file_on_an_imported_town(tmp_path):
    from networks import registry
    from pipeline.routes.leaderboard import read_route_xml, write_route_xml

    registry.import_town("EvalCarla01", sumo_net=CARLA_MAPS / "Town01.net.xml")
    records = read_route_xml(CARLA_ROUTES / "routes_town01_short.xml")[:2]
    assert {r.town for r in records} == {"Town01"}
    routes = tmp_path / "carla_short.xml"
    write_route_xml(routes, records)
    out = tmp_path / "eval"
    summary = evaluate_routes(BASELINE, routes, out=out, town="EvalCarla01",
                              rollout_config=QUIET, progress=False)
    assert summary["routes_ok"] == 2
    assert {r["town"] for r in _records(out).values()} == {"EvalCarla01"}


@pytest.mark.sumo
def test_expert_completes_a_short_town05_route(town05_routes, tmp_path):
    from pipeline.routes.leaderboard import load_routes, write_routes

    one = tmp_path / "one.xml"
    write_routes(one, load_routes(town05_routes)[:1])
    summary = evaluate_routes("expert", one, out=tmp_path / "eval", seeds=(0,), progress=False,
                              rollout_config=RolloutConfig(scenario_rate_per_km=0.0))
    assert summary["route_completion"] >= 90.0, summary["routes"]


@pytest.mark.sumo
@pytest.mark.slow
def test_expert_scores_rc_at_least_90_on_generated_town05_short_routes(tmp_path):
    from pipeline.routes.generate import generate_routes
    from pipeline.routes.leaderboard import write_routes

    routes = tmp_path / "short.xml"
    write_routes(routes, generate_routes("Town05", "short", 8, seed=1))
    summary = evaluate_routes("expert", routes, out=tmp_path / "eval", seeds=(0,), workers=2,
                              progress=False)
    assert summary["routes_ok"] == summary["routes_total"]
    assert summary["route_completion"] >= 90.0, summary["table"]


@pytest.mark.sumo
@pytest.mark.slow  # ~1 min: torch in two processes and Town05's sensor scene
def test_a_checkpoint_agent_drives_on_rendered_sensors(town05_routes, tmp_path):
    from pipeline.routes.leaderboard import load_routes, write_routes

    ckpt = tiny_checkpoint(tmp_path / "tiny.pt")
    one = tmp_path / "one.xml"
    write_routes(one, load_routes(town05_routes)[:1])
    capped = RolloutConfig(vehicles=30, pedestrians=10, scenario_rate_per_km=0.0, max_time_s=3.0)
    summary = evaluate_routes(str(ckpt), one, out=tmp_path / "eval", rollout_config=capped,
                              progress=False)
    (record,) = _records(tmp_path / "eval").values()
    assert record["status"] == "ok", record.get("error")
    assert record["end_reason"] == "max_time" and record["ticks"] == 60
    assert summary["routes_ok"] == 1
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"\x00" * 64)
    from model.errors import CheckpointError

    with pytest.raises(CheckpointError):
        evaluate_routes(str(corrupt), one, out=tmp_path / "bad", progress=False)


def test_records_say_how_far_a_keypoint_was_snapped() -> None:
    from networks.registry import town_net_path
    from networks.routing.road_graph import OFFROAD_M, road_graph
    from pipeline.evaluation.batch import _keypoint_offset_m
    from pipeline.routes.generate import generate_routes

    spec = generate_routes("Town05", "short", 1, seed=0)[0]
    assert _keypoint_offset_m(spec) < 0.5  # generated on the lanes
    graph, yaw = road_graph(town_net_path("Town05")), float(spec.keypoint_yaw[0])
    side = np.array([-np.sin(yaw), np.cos(yaw)])
    # the start moved 12 m sideways, to whichever side lies farther from every lane: its
    # own lane is 12 m away, so it snaps to that or to one nearer, but not onto the road
    starts = [spec.keypoints[0] + sign * 12.0 * side for sign in (1.0, -1.0)]
    start = max(starts, key=lambda xy: graph.snap(xy, None, 30.0).dist_m)
    moved = RouteSpec(spec.route_id, spec.town, np.vstack([start, spec.keypoints[1:]]),
                      spec.keypoint_yaw)
    assert OFFROAD_M < _keypoint_offset_m(moved) <= 12.0 + 1e-6


def test_a_checkpoint_drives_the_same_alone_or_side_by_side(town05_routes, tmp_path):
    # batch 1: one route per worker process; batch 2 with 2 workers: two groups of two
    # routes side by side; batch 8: all four in one group (the off-map route fails in
    # planning and leaves its place to none). Every record is the same, to the bit.
    ckpt = tiny_checkpoint(tmp_path / "tiny.pt")
    capped = RolloutConfig(vehicles=30, pedestrians=10, scenario_rate_per_km=0.0, max_time_s=4.0)
    runs = {}
    for batch, workers in ((1, 1), (2, 2), (8, 1)):
        out = tmp_path / f"b{batch}w{workers}"
        evaluate_routes(str(ckpt), town05_routes, out=out, rollout_config=capped,
                        batch=batch, workers=workers, progress=False)
        runs[batch] = {k: _without_timing(r) for k, r in _records(out).items()}
    statuses = sorted(r["status"] for r in runs[1].values())
    assert statuses == ["failed_planning", "ok", "ok", "ok"]
    assert all(r["ticks"] == 80 for r in runs[1].values() if r["status"] == "ok")
    assert runs[2] == runs[1] and runs[8] == runs[1]


def test_routes_are_grouped_to_keep_every_worker_busy() -> None:
    from pipeline.evaluation.lockstep import GROUP_BATCHES_MAX, make_groups

    tasks = list(range(100))
    sizes = lambda workers, batch: [len(g.tasks) for g in make_groups(tasks[:n], workers, batch)]  # noqa: E731
    n = 22
    assert sizes(2, 8) == [11, 11]  # two workers, each drives 8 side by side, then 3
    assert sizes(1, 8) == [22]
    n = 5
    assert sizes(4, 8) == [5]  # one batch holds them all: more routes side by side
    n = 100
    groups = make_groups(tasks, 2, 8)
    assert len(groups) % 2 == 0 and max(len(g.tasks) for g in groups) <= GROUP_BATCHES_MAX * 8
    assert [t for g in groups for t in g.tasks] == tasks
