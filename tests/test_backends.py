"""pipeline.backends, local backend: ordered results, worker loss, shipped outputs, no Ray."""

from __future__ import annotations

import os
import signal
import sys
import time
from functools import partial
from pathlib import Path

import pytest

from pipeline.backends import BackendError, Shipped, run_ordered, ship_outputs, write_shipped
from pipeline.cli import main
from tests.conftest import process_alive


def square_slowly(x: int) -> tuple[int, int]:
    """Later jobs finish first (job 0 sleeps longest), so order must come from the driver."""
    time.sleep(0.05 * (4 - x % 4))
    return x, x * x


def die_once(x: int, marker_dir: Path) -> int:
    """Kill this worker process the first time job 2 runs (a marker file remembers)."""
    marker = marker_dir / f"died-{x}"
    if x == 2 and not marker.exists():
        marker.touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return x + 100


def always_die(x: int) -> int:
    os.kill(os.getpid(), signal.SIGKILL)
    return x


def die_on_two(x: int) -> int:
    """Job 2 kills its worker every time; the others take a while, so they run with it."""
    if x == 2:
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.2)
    return x


def reject_three(x: int) -> int:
    if x == 3:
        raise ValueError("job 3 is bad")
    return x


def write_two_files(x: int, out: Path) -> str:
    (out / "shards").mkdir(parents=True, exist_ok=True)
    (out / "shards" / f"{x:02d}.bin").write_bytes(bytes([x]) * 3)
    (out / f"top-{x}.txt").write_text(f"job {x}")
    return f"done {x}"


def test_pool_yields_in_job_order_same_as_one_worker() -> None:
    jobs = list(range(8))
    expected = [(x, x * x) for x in jobs]
    assert list(run_ordered(square_slowly, jobs, workers=1)) == expected
    assert list(run_ordered(square_slowly, jobs, workers=2)) == expected


def cv2_threads(x: int) -> int:
    import cv2

    return int(cv2.getNumThreads())


def test_jobs_run_with_one_opencv_thread_and_the_caller_keeps_its_own() -> None:
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        assert list(run_ordered(cv2_threads, [0, 1], workers=1)) == [1, 1]
        assert list(run_ordered(cv2_threads, [0, 1], workers=2)) == [1, 1]
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)


def test_pool_reruns_a_job_whose_worker_died(tmp_path: Path) -> None:
    results = list(run_ordered(partial(die_once, marker_dir=tmp_path), range(5), workers=2))
    assert results == [100, 101, 102, 103, 104]
    assert (tmp_path / "died-2").exists()  # it really died once


def test_pool_gives_up_after_max_retries() -> None:
    with pytest.raises(BackendError, match="died 2 times"):
        list(run_ordered(always_die, [7], workers=2, max_retries=1))


def test_only_the_job_that_kills_its_worker_is_lost() -> None:
    results = list(run_ordered(die_on_two, range(6), workers=2, max_retries=1,
                               lost=lambda x: f"lost {x}"))
    assert results == [0, 1, "lost 2", 3, 4, 5]


def test_job_exception_reaches_caller_as_itself() -> None:
    results = run_ordered(reject_three, range(5), workers=2)
    assert [next(results) for _ in range(3)] == [0, 1, 2]
    with pytest.raises(ValueError, match="job 3 is bad"):
        next(results)


def test_local_pool_writes_into_out(tmp_path: Path) -> None:
    results = list(run_ordered(write_two_files, [1, 2], workers=2, out=tmp_path))
    assert results == ["done 1", "done 2"]
    assert (tmp_path / "shards" / "02.bin").read_bytes() == b"\x02\x02\x02"


def test_shipped_outputs_round_trip_to_the_driver_dir(tmp_path: Path) -> None:
    shipped = ship_outputs(write_two_files, 5)
    assert shipped == Shipped("done 5", (("shards/05.bin", b"\x05\x05\x05"),
                                         ("top-5.txt", b"job 5")))
    write_shipped(tmp_path / "dataset", shipped.files)
    assert (tmp_path / "dataset" / "shards" / "05.bin").read_bytes() == b"\x05\x05\x05"
    assert (tmp_path / "dataset" / "top-5.txt").read_text() == "job 5"
    assert sorted(p.name for p in (tmp_path / "dataset").rglob("*")) == [
        "05.bin", "shards", "top-5.txt"]  # no temporary files left behind


def test_shipped_file_cannot_escape_the_output_dir(tmp_path: Path) -> None:
    with pytest.raises(BackendError, match="outside"):
        write_shipped(tmp_path / "out", [("../evil.txt", b"x")])
    assert not (tmp_path / "evil.txt").exists()


def test_bad_backend_and_address_without_ray() -> None:
    with pytest.raises(BackendError, match="unknown backend 'spark'"):
        run_ordered(reject_three, [1], workers=1, backend="spark")
    with pytest.raises(BackendError, match="--address is for --backend ray"):
        run_ordered(reject_three, [1], workers=1, address="10.0.0.1:6379")


def test_ray_backend_without_ray_says_how_to_install(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    with pytest.raises(BackendError, match=r"pip install 'sumodrive\[ray\]'"):
        run_ordered(reject_three, [1], workers=1, backend="ray")
    code = main(["collect", "--town", "Town05", "--count", "1", "--backend", "ray",
                 "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.splitlines() == [
        "error: --backend ray needs Ray: pip install 'sumodrive[ray]' (or 'ray>=2.9')"]


def test_scale_figures_and_efficiency() -> None:
    from pipeline.bench.scale import ScaleRun, scaling_efficiency

    one = ScaleRun("local", 1, routes=4, samples=100, wall_s=10.0)
    two = ScaleRun("local", 2, routes=4, samples=100, wall_s=6.25)
    assert (one.samples_per_s, one.routes_per_min) == (10.0, 24.0)
    assert two.samples_per_s == 16.0
    assert scaling_efficiency(one, two) == pytest.approx(0.8)  # 16 / (2 x 10)


def _pid(_: int) -> int:
    import os

    return os.getpid()


def test_local_cluster_keeps_one_warm_pool_across_calls() -> None:
    from pipeline.backends import cluster, run_ordered

    with cluster("local", workers=2):
        first = set(run_ordered(_pid, list(range(6)), workers=2))
        second = set(run_ordered(_pid, list(range(6)), workers=2, isolate=True))
    assert second <= first and len(first) <= 2  # the same worker processes served both
    third = set(run_ordered(_pid, list(range(4)), workers=2))
    assert not third & first  # outside the context every call has its own pool


def test_a_bench_prints_its_figures_as_one_json_object() -> None:
    import json
    import subprocess

    done = subprocess.run([sys.executable, "-m", "pipeline", "bench", "evaluate", "--seconds",
                           "2", "--vehicles", "20", "--json"], capture_output=True, text=True,
                          timeout=300, cwd=Path(__file__).resolve().parents[1])
    assert done.returncode == 0, done.stderr[-2000:]
    figures = json.loads(done.stdout)  # stdout holds the JSON object and nothing else
    assert figures["bench"] == "evaluate" and figures["cpus"] >= 1
    assert figures["expert_rtf_per_core"] > 0 and "real-time factor" in done.stderr


_BURN = """
import multiprocessing, os, time


def burn():  # 0.5 s of CPU
    start = time.process_time()
    while time.process_time() - start < 0.5:
        pass
"""
_WORKER = _BURN + """

if __name__ == "__main__":
    multiprocessing.get_context("forkserver").Process(target=burn).start()
    time.sleep(0.2)
    os._exit(0)  # ends first: its fork server and the process it forked go on
"""
_BENCH = """
import subprocess, sys
import os
from pipeline.backends import child_processes
from pipeline.bench.evaluate import _adopt_orphans, _children_cpu_s, _tree_cpu_s
_adopt_orphans()
before, cpu0 = set(child_processes(os.getpid())), _children_cpu_s()
subprocess.run([sys.executable, sys.argv[1]], check=True)
print(_tree_cpu_s(before) - cpu0)
"""


@pytest.mark.skipif(sys.platform != "linux", reason="child subreapers are Linux's")
def test_the_bench_counts_the_cpu_of_forked_processes_whose_worker_ended_first(
        tmp_path: Path) -> None:
    # as a lockstep worker leaves its fork server and the route processes it forked
    import subprocess

    worker = tmp_path / "worker.py"
    worker.write_text(_WORKER)
    done = subprocess.run([sys.executable, "-c", _BENCH, str(worker)], capture_output=True,
                          text=True, timeout=120, cwd=Path(__file__).resolve().parents[1])
    assert done.returncode == 0, done.stderr[-2000:]
    assert float(done.stdout) >= 0.45  # the forked process's 0.5 s, not only the worker's


_BENCH_UNJOINED = _BURN + """
from pipeline.backends import child_processes
from pipeline.bench.evaluate import _adopt_orphans, _children_cpu_s, _tree_cpu_s

if __name__ == "__main__":
    _adopt_orphans()
    before, cpu0 = set(child_processes(os.getpid())), _children_cpu_s()
    # not joined: still running when the figures are read, as a worker that has handed its
    # result over and is exiting; spawning also starts the resource tracker, which stays
    multiprocessing.get_context("spawn").Process(target=burn).start()
    print(_tree_cpu_s(before) - cpu0)
"""


@pytest.mark.skipif(sys.platform != "linux", reason="/proc is Linux's")
def test_the_bench_counts_the_cpu_of_a_worker_still_exiting(tmp_path: Path) -> None:
    import subprocess

    bench = tmp_path / "bench.py"
    bench.write_text(_BENCH_UNJOINED)
    done = subprocess.run([sys.executable, str(bench)], capture_output=True, text=True,
                          timeout=120, cwd=Path(__file__).resolve().parents[1])
    assert done.returncode == 0, done.stderr[-2000:]
    assert float(done.stdout) >= 0.45  # the worker's 0.5 s: the bench waited for it


def _what_a_forked_route_process_has(queue) -> None:  # runs in the forked process
    import threading

    from networks.registry import load_geometry
    from sensors import camera_kernels, lidar_kernels, scene

    geometry = load_geometry("Town05")
    queue.put({"scene_cached": any(hit[0] is geometry for hit in scene._CACHE.values()),
               "loops_compiled": len(lidar_kernels.box_hits.signatures),
               "camera_loops_compiled": len(camera_kernels.box_faces.signatures),
               "threads": threading.active_count()})


@pytest.mark.skipif(sys.platform != "linux", reason="the fork server is how Linux starts them")
def test_route_processes_start_with_their_town_loaded_and_the_lidar_compiled() -> None:
    from pipeline.backends import ROUTE_TOWNS_ENV, route_context

    before = os.environ.get(ROUTE_TOWNS_ENV)
    # read once, when the server starts: no other test starts one in this process
    os.environ[ROUTE_TOWNS_ENV] = "Town05,NoSuchTown"
    try:
        context = route_context()
        assert context.get_start_method() == "forkserver"
        queue = context.Queue()
        process = context.Process(target=_what_a_forked_route_process_has, args=(queue,))
        process.start()
        have = queue.get(timeout=120)
        process.join(30)
    finally:
        if before is None:
            os.environ.pop(ROUTE_TOWNS_ENV)
        else:
            os.environ[ROUTE_TOWNS_ENV] = before
    # box_hits and box_faces twice: for the actors' and props' arrays and for the signal
    # heads' read-only ones
    assert have == {"scene_cached": True, "loops_compiled": 2, "camera_loops_compiled": 2,
                    "threads": 1}


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc (Linux)")
def test_processes_started_in_a_block_end_with_it(monkeypatch: pytest.MonkeyPatch,
                                                  tmp_path: Path) -> None:
    """ending_what_it_starts: a child, a setsid daemon whose parent exited and a child
    that ignores SIGTERM (killed after the grace) all end with the block; a process
    started before it lives on."""
    import subprocess

    from pipeline import backends

    monkeypatch.setattr(backends, "LEFT_PROCESS_GRACE_S", 0.3)
    earlier = subprocess.Popen(["sleep", "60"])
    daemon_pid = tmp_path / "daemon.pid"
    started = time.monotonic()
    with backends.ending_what_it_starts():
        child = subprocess.Popen(["sleep", "60"])
        stubborn = subprocess.Popen(["bash", "-c", "trap '' TERM; sleep 60 & wait"])
        subprocess.run(["bash", "-c", f"(setsid sleep 61 & echo $! > {daemon_pid})"],
                       check=True)
        daemon = int(daemon_pid.read_text())
        assert process_alive(daemon)
    assert time.monotonic() - started < 5.0
    # ended and waited for (the block reaps what it ends, so Popen sees no status)
    assert not [p for p in (child.pid, stubborn.pid, daemon) if Path(f"/proc/{p}").exists()]
    assert earlier.poll() is None
    earlier.kill()
    earlier.wait()
