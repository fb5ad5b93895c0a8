"""End to end through real libsumo: collect with the expert, resume a killed collection,
and evaluate the expert on the collected routes (the Quick start's main job, small)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sensors.shards import load_shard
from tests.conftest import shard_arrays

pytestmark = pytest.mark.sumo

SMALL = ["--town", "Town05", "--kind", "tiny", "--count", "2", "--vehicles", "15",
         "--pedestrians", "5", "--seed", "3"]


def _pipeline(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run([sys.executable, "-m", "pipeline", *args], capture_output=True,
                          text=True, timeout=900)
    if check:
        assert proc.returncode == 0, proc.stderr[-2000:]
    return proc


@pytest.fixture(scope="module")
def collected(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("collect") / "data"
    _pipeline("collect", *SMALL, "--out", str(out))
    return out


def test_collect_writes_shards_manifest_and_labels(collected: Path) -> None:
    manifest = json.loads((collected / "manifest.json").read_text())
    assert manifest["format"] == "sumodrive-dataset/1"
    assert (collected / "routes.xml").is_file()
    shards = shard_arrays(collected)
    assert len(shards) == len(manifest["shards"]) >= 1
    for arrays in shards.values():
        t = len(arrays["camera"])
        # recorded at the small preset's 128 px, what train takes by default
        assert arrays["camera"].shape == (t, 128, 128, 3) and arrays["camera"].dtype == np.uint8
        assert arrays["lidar_bev"].shape == (t, 2, 128, 128) and arrays["lidar_bev"].max() <= 5
        assert arrays["waypoints"].shape == (t, 4, 2)
        # The expert drives forward: waypoints of moving frames lie ahead of the car.
        moving = arrays["speed"] > 2.0
        assert moving.any()
        assert (arrays["waypoints"][moving, -1, 0] > 1.0).all()
        # Consecutive recorded positions are 0.5 s apart: |dp| <= 0.5 s * 20 m/s.
        steps = np.linalg.norm(np.diff(arrays["position"], axis=0), axis=1)
        assert steps.max() < 10.0


def test_a_default_collection_trains_with_the_default_train(collected: Path,
                                                            tmp_path: Path) -> None:
    done = _pipeline("train", "--data", str(collected), "--epochs", "1", "--out",
                     str(tmp_path / "run"))
    assert (tmp_path / "run" / "checkpoints" / "epoch_001.pt").is_file(), done.stdout


def test_dataset_stats_and_show(collected: Path, tmp_path: Path) -> None:
    stats = _pipeline("dataset", "stats", str(collected)).stdout
    assert "Town05" in stats
    header, row = stats.splitlines()[:2]
    counts = dict(zip(header.split()[1:], row.split()[1:], strict=False))
    shards = [load_shard(collected, s["file"]) for s in
              json.loads((collected / "manifest.json").read_text())["shards"]]
    speed = np.concatenate([a["speed"] for a in shards])
    reach = np.concatenate([np.linalg.norm(a["waypoints"][:, -1], axis=-1) for a in shards])
    standing = int(((speed < 0.1) & (reach < 0.5)).sum())  # still, and stays for 2 s
    startups = int(((speed < 0.1) & (reach >= 0.5)).sum())  # still, then moving off
    assert (int(counts["standing"]), int(counts["start-ups"])) == (standing, startups)
    assert 0 < startups and standing + startups < len(speed)
    route = json.loads((collected / "manifest.json").read_text())["shards"][0]["route_id"]
    png = tmp_path / "strip.png"
    _pipeline("dataset", "show", str(collected), "--route", route, "-o", str(png))
    assert png.stat().st_size > 10_000


def test_collect_refuses_to_overwrite_a_dataset(collected: Path) -> None:
    before = (collected / "manifest.json").read_bytes()
    proc = _pipeline("collect", *SMALL, "--out", str(collected), check=False)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "--resume" in proc.stderr
    assert (collected / "manifest.json").read_bytes() == before


def test_a_route_file_with_a_bad_route_fails_before_driving_and_leaves_nothing(
        tmp_path: Path) -> None:
    from networks.routing.plan import RouteSpec
    from pipeline.routes.generate import generate_routes
    from pipeline.routes.leaderboard import write_routes

    good = generate_routes("Town05", "tiny", 1, seed=0)
    off = RouteSpec("off", "Town05", np.array([[5000.0, 5000.0], [5100.0, 5000.0]]), np.zeros(2))
    routes, out = tmp_path / "mixed.xml", tmp_path / "data"
    write_routes(routes, [*good, off])  # the bad route comes after a good one
    proc = _pipeline("collect", "--routes", str(routes), "--out", str(out), check=False)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "'off'" in proc.stderr and "off the road" in proc.stderr
    assert not out.exists()  # no shard of the good route, no folder


def test_town_drives_a_route_file_on_that_town(tmp_path: Path) -> None:
    from pipeline.routes.generate import generate_routes
    from pipeline.routes.leaderboard import read_route_xml, write_routes

    routes, out = tmp_path / "elsewhere.xml", tmp_path / "data"
    write_routes(routes, generate_routes("Town05", "tiny", 1, seed=0))
    routes.write_text(routes.read_text().replace('town="Town05"', 'town="Nowhere"'))
    two = _pipeline("collect", "--routes", str(routes), "--town", "Town05", "Town03",
                    "--out", str(out), check=False)
    assert two.returncode == 2 and "one town" in two.stderr and "Traceback" not in two.stderr
    _pipeline("collect", "--routes", str(routes), "--town", "Town05", "--vehicles", "5",
              "--pedestrians", "0", "--out", str(out))
    assert {r.town for r in read_route_xml(out / "routes.xml")} == {"Town05"}
    assert json.loads((out / "manifest.json").read_text())["shards"]


def test_a_fresh_collection_ignores_the_routes_a_failed_one_left(tmp_path: Path) -> None:
    from pipeline.data.collect import CollectConfig, make_jobs
    from pipeline.routes.generate import generate_routes
    from pipeline.routes.leaderboard import write_routes

    out, wanted = tmp_path / "data", tmp_path / "wanted.xml"
    out.mkdir()
    write_routes(out / "routes.xml", generate_routes("Town01", "tiny", 2, seed=0))  # stale
    write_routes(wanted, generate_routes("Town05", "tiny", 1, seed=0))
    jobs = make_jobs(CollectConfig(towns=(), routes_file=str(wanted)), out)
    assert [job.spec.town for job in jobs] == ["Town05"]
    resumed = make_jobs(CollectConfig(towns=(), routes_file=str(tmp_path / "gone.xml")), out,
                        resume=True)  # a resume drives what the folder holds
    assert [job.spec.town for job in resumed] == ["Town05"]


def test_resume_refuses_settings_that_change_the_data(collected: Path) -> None:
    before = {p: p.read_bytes() for p in collected.rglob("*") if p.is_file()}
    other_seed = [*SMALL[:-1], "4"]
    proc = _pipeline("collect", *other_seed, "--out", str(collected), "--resume", check=False)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "seed was 3, now 4" in proc.stderr
    assert {p: p.read_bytes() for p in collected.rglob("*") if p.is_file()} == before


def test_resume_takes_settings_an_older_manifest_lacks_as_their_defaults(
        collected: Path, tmp_path: Path) -> None:
    import shutil

    old = tmp_path / "old"
    shutil.copytree(collected, old)
    manifest = json.loads((old / "manifest.json").read_text())
    del manifest["config"]["shift_views"], manifest["config"]["rollout"]["actor_regions"]
    (old / "manifest.json").write_text(json.dumps(manifest))  # as written before they existed
    _pipeline("collect", *SMALL, "--out", str(old), "--resume")
    proc = _pipeline("collect", *SMALL, "--out", str(old), "--resume", "--shift-views", "0.5",
                     check=False)
    assert proc.returncode != 0 and "shift_views was 0.0, now 0.5" in proc.stderr


def test_killed_collection_resumes_to_the_same_dataset(collected: Path, tmp_path: Path) -> None:
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", "collect", *SMALL, "--out",
                             str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    while not list((out / "shards").glob("*.npz")) and time.monotonic() < deadline:
        if proc.poll() is not None:
            break
        time.sleep(0.2)
    proc.kill()
    proc.wait()
    _pipeline("collect", *SMALL, "--out", str(out), "--resume")
    reference, resumed = shard_arrays(collected), shard_arrays(out)
    assert reference.keys() == resumed.keys()
    for name, arrays in reference.items():
        for key, value in arrays.items():
            np.testing.assert_array_equal(value, resumed[name][key], err_msg=f"{name}:{key}")
    assert not list(out.rglob("*.tmp"))


def test_two_workers_write_the_same_shard_files_byte_for_byte(collected: Path,
                                                              tmp_path: Path) -> None:
    # Each worker process reuses one in-memory shard image from route to route; the
    # files must not depend on which process wrote which route, nor on what it held before.
    out = tmp_path / "two"
    _pipeline("collect", *SMALL, "--workers", "2", "--out", str(out))
    names = sorted(p.name for p in (collected / "shards").glob("*.npz"))
    assert names == sorted(p.name for p in (out / "shards").glob("*.npz"))
    for name in names:
        assert (collected / "shards" / name).read_bytes() == (out / "shards" / name).read_bytes()


def test_shifted_views_keep_the_drive_and_relabel_it(collected: Path, tmp_path: Path) -> None:
    from networks.frames import world_to_ego
    from pipeline.data.collect import VIEW_SHIFT_MAX_M, VIEW_SHIFT_MIN_SPEED_MPS

    out = tmp_path / "shifted"
    _pipeline("collect", *SMALL, "--out", str(out), "--shift-views", "1")
    reference, shifted = shard_arrays(collected), shard_arrays(out)
    assert reference.keys() == shifted.keys()
    for name, arrays in shifted.items():
        real = reference[name]
        # Shifting only moves the sensors: the expert drove exactly the same path.
        np.testing.assert_array_equal(arrays["position"], real["position"])
        side, turn = arrays["view_offset"][:, 0], arrays["view_offset"][:, 1]
        # Every frame where the expert drives is shifted, no standing one.
        np.testing.assert_array_equal(side != 0, real["speed"] >= VIEW_SHIFT_MIN_SPEED_MPS)
        assert (np.abs(side) <= VIEW_SHIFT_MAX_M).all()
        still = side == 0
        np.testing.assert_array_equal(arrays["waypoints"][still], real["waypoints"][still])
        assert not np.array_equal(arrays["camera"], real["camera"])
        # The labels of a shifted frame end on the real path, seen from the viewpoint.
        i = int(np.flatnonzero(side != 0)[0])
        yaw = float(real["yaw"][i])
        view = real["position"][i] + side[i] * np.array([-np.sin(yaw), np.cos(yaw)])
        future = real["position"][i + 1:i + 5]
        np.testing.assert_allclose(arrays["waypoints"][i, -1],
                                   world_to_ego(future, view, yaw + float(turn[i]))[-1], atol=1e-4)
    assert not any(a["view_offset"].any() for a in reference.values())


def test_expert_evaluation_of_the_collected_routes(collected: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval"
    _pipeline("evaluate", "--agent", "expert", "--routes", str(collected / "routes.xml"),
              "--vehicles", "15", "--out", str(out))
    summary = json.loads((out / "summary.json").read_text())
    for key in ("driving_score", "route_completion", "infraction_score"):
        assert 0.0 <= summary[key] <= 100.0
    assert summary["route_completion"] >= 80.0
