"""pipeline.backends, ray backend: a local Ray cluster on 127.0.0.1 with 2 workers.

Skipped without Ray (the optional extra ``sumodrive[ray]``). Starting a cluster takes
~10 s, so the default suite holds one smoke test; the collect comparisons are slow."""

from __future__ import annotations

import os
import signal
from dataclasses import replace
from functools import partial
from pathlib import Path

import pytest

from pipeline.backends import BackendError, cluster, run_ordered

pytest.importorskip("ray")

TINY_ROLLOUT = {"vehicles": 5, "pedestrians": 2, "max_time_s": 8.0}


def write_or_die(x: int, marker_dir: Path, out: Path) -> tuple[int, int]:
    """Write shards/<x>.bin; job 1 kills its worker process on the first attempt, job 5
    on every attempt."""
    marker = marker_dir / f"died-{x}"
    if (x == 1 and not marker.exists()) or x == 5:
        marker.touch()
        os.kill(os.getpid(), signal.SIGKILL)
    (out / "shards").mkdir(parents=True, exist_ok=True)
    (out / "shards" / f"{x}.bin").write_bytes(str(x * x).encode())
    return x, os.getpid()


def test_ray_orders_results_ships_files_and_survives_a_dead_worker(tmp_path: Path) -> None:
    import ray

    out, markers = tmp_path / "out", tmp_path / "markers"
    markers.mkdir()
    with cluster("ray", None, workers=2):
        results = list(run_ordered(partial(write_or_die, marker_dir=markers), range(6),
                                   workers=2, backend="ray", out=out, max_retries=1,
                                   lost=lambda x: (-x, 0)))
        assert ray.is_initialized()  # the cluster outlives one batch...
        assert list(run_ordered(abs, [-3, 4], workers=2, backend="ray")) == [3, 4]
    assert not ray.is_initialized()  # ...and ends with the block
    assert [x for x, _ in results] == [0, 1, 2, 3, 4, -5]
    assert (markers / "died-1").exists()  # job 1's first worker really died
    assert os.getpid() not in {pid for _, pid in results[:5]}  # the work ran in Ray workers
    assert {p.name: p.read_bytes() for p in (out / "shards").iterdir()} == {
        "0.bin": b"0", "1.bin": b"1", "2.bin": b"4", "3.bin": b"9", "4.bin": b"16"}


def test_unreachable_cluster_is_one_line_fast() -> None:
    results = run_ordered(abs, [1], workers=1, backend="ray", address="127.0.0.1:1")
    with pytest.raises(BackendError, match="cannot reach a Ray cluster at 127.0.0.1:1"):
        next(results)


def _tiny_config(**changes: object):
    from pipeline.data.collect import CollectConfig
    from pipeline.rollout import RolloutConfig

    config = CollectConfig(towns=("Town05",), count=3, seed=3, image_px=64, bev_px=64,
                           rollout=RolloutConfig(**TINY_ROLLOUT))  # type: ignore[arg-type]
    return replace(config, **changes)


def _shard_bytes(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((root / "shards").iterdir())}


def collect_or_die(job, marker_dir: Path, config, out: Path):
    """collect_route, except that the worker driving route 1 dies on its first attempt."""
    from pipeline.data.collect import collect_route

    marker = marker_dir / f"died-{job.index}"
    if job.index == 1 and not marker.exists():
        marker.touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return collect_route(job, config, out)


@pytest.mark.sumo
@pytest.mark.slow
def test_ray_collect_equals_local_collect_and_survives_a_dead_worker(tmp_path: Path) -> None:
    from pipeline.data.collect import collect, make_jobs

    local = collect(_tiny_config(workers=2), tmp_path / "local")
    on_ray = collect(_tiny_config(workers=2, backend="ray"), tmp_path / "ray")
    assert on_ray["shards"] == local["shards"]
    assert sum(s["frames"] for s in local["shards"]) > 0
    assert _shard_bytes(tmp_path / "ray") == _shard_bytes(tmp_path / "local")

    # the same routes through run_ordered, one worker killed mid-batch: nothing lost
    config, out, markers = _tiny_config(workers=2), tmp_path / "killed", tmp_path / "markers"
    markers.mkdir()
    out.mkdir()
    jobs = make_jobs(config, out)
    infos = list(run_ordered(partial(collect_or_die, marker_dir=markers, config=config), jobs,
                             workers=2, backend="ray", out=out))
    assert (markers / "died-1").exists()
    assert [i.to_json() for i in infos] == local["shards"]
    assert _shard_bytes(out) == _shard_bytes(tmp_path / "local")


def run_task_into(task, out: Path) -> str:
    """evaluate's worker function writing under ``out`` (what evaluate.py would call)."""
    from pipeline.evaluation.batch import run_task

    return run_task(replace(task, out=str(out)))


@pytest.mark.sumo
@pytest.mark.slow
def test_ray_evaluate_gives_the_local_records(tmp_path: Path) -> None:
    import json

    from pipeline.evaluation.batch import EvalTask, evaluate_routes
    from pipeline.rollout import RolloutConfig
    from pipeline.routes.generate import generate_routes
    from pipeline.routes.leaderboard import write_routes

    routes = tmp_path / "routes.xml"
    specs = generate_routes("Town05", "short", 2, seed=0)
    write_routes(routes, specs)
    rollout = RolloutConfig(vehicles=20, pedestrians=5, max_time_s=10.0)
    evaluate_routes("expert", routes, out=tmp_path / "local", seeds=(3,), workers=2,
                    rollout_config=rollout, progress=False)
    out = tmp_path / "ray"
    tasks = [EvalTask(agent="expert", spec=spec, index=i, seed=3, out=str(out), rollout=rollout,
                      video=False, export_sumo=False) for i, spec in enumerate(specs)]
    statuses = list(run_ordered(run_task_into, tasks, workers=2, backend="ray", out=out))
    assert statuses == ["ok", "ok"]

    def records(root: Path) -> dict[str, dict]:
        return {p.name: {k: v for k, v in json.loads(p.read_text()).items() if k != "wall_s"}
                for p in sorted((root / "records").glob("*.json"))}

    assert records(out) == records(tmp_path / "local")
    assert len(records(out)) == 2
