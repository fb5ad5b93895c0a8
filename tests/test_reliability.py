"""Hostile and unlucky input: each test is one numbered fault of the reliability issue, and
fails on the code before it (writes outside --out, orphaned workers, two runs in one
folder, tracebacks, expansion bombs, silent corruption, cache code execution, unbounded
values, Ctrl-C losing finished work)."""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from networks.errors import RouteError
from networks.files import (
    MAX_STEM_CHARS,
    InputFileError,
    OutputInUseError,
    OutputLock,
    load_yaml,
    refuse_xml_entities,
    safe_file_stem,
)
from pipeline.backends import child_processes
from tests.conftest import REPO, netgenerate_grid, process_alive, tiny_checkpoint

CLI = [sys.executable, "-m", "pipeline"]
QUIET = ["--vehicles", "10", "--pedestrians", "5", "--scenario-rate", "0"]


def _cli(*args: str, timeout: float = 300, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, env=env)


def _one_line_error(done: subprocess.CompletedProcess, *words: str) -> None:
    assert done.returncode == 2, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr[-2000:]
    for word in words:
        assert word in lines[0], lines[0]


def _routes(path: Path, ids: list[str], kind: str = "tiny") -> Path:
    from pipeline.routes.generate import generate_routes
    from pipeline.routes.leaderboard import write_routes

    specs = generate_routes("Town05", kind, len(ids), seed=4)
    write_routes(path, [dataclasses.replace(s, route_id=i) for s, i in zip(specs, ids,
                                                                            strict=True)])
    return path


# 1. route ids ---------------------------------------------------------------------------

def test_route_ids_become_file_names_that_stay_in_their_folder() -> None:
    for hostile in ("../../../../tmp/TRAV", "a/b", "..", ".hidden", "x\u202egnp.exe",
                    "tab\there", "x" * 300):
        stem = safe_file_stem(hostile)
        assert "/" not in stem and not stem.startswith(".") and len(stem) <= MAX_STEM_CHARS
        assert "\u202e" not in stem and stem.isprintable()
        assert safe_file_stem(hostile) == stem  # same id, same name
    assert safe_file_stem("short_Town05_0003") == "short_Town05_0003"  # safe ids unchanged
    assert safe_file_stem("a/b") != safe_file_stem("a_b")  # no two ids share a file
    with pytest.raises(ValueError):
        safe_file_stem("")


def test_an_empty_route_id_is_refused(tmp_path: Path) -> None:
    from pipeline.routes.leaderboard import read_route_xml

    path = tmp_path / "r.xml"
    path.write_text('<routes><route id="" town="Town05"><waypoint x="0" y="0" z="0"/>'
                    '<waypoint x="9" y="0" z="0"/></route></routes>')
    with pytest.raises(RouteError, match="non-empty 'id'"):
        read_route_xml(path)


@pytest.mark.sumo
def test_a_traversal_route_id_writes_only_inside_out(tmp_path: Path) -> None:
    routes = _routes(tmp_path / "trav.xml", ["../../../../" + str(tmp_path / "TRAV")])
    check = _cli("routes", "validate", str(routes))
    assert check.returncode == 1 and "not a safe file name" in check.stdout
    out = tmp_path / "deep" / "data"
    done = _cli("collect", "--routes", str(routes), "--out", str(out), *QUIET)
    assert done.returncode == 0, done.stderr[-2000:]
    written = {p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file()}
    assert all(p.parts[0] in ("deep", "trav.xml") for p in written), written
    assert not list(tmp_path.glob("TRAV*"))
    shard = json.loads((out / "manifest.json").read_text())["shards"][0]["file"]
    assert (out / "shards" / shard).is_file() and "/" not in shard


# 2. workers die with their parent ------------------------------------------------------

@pytest.mark.sumo
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_pool_workers_die_with_a_killed_parent(tmp_path: Path, sig: int) -> None:
    routes = _routes(tmp_path / "r.xml", [f"r{i}" for i in range(4)], kind="short")
    proc = subprocess.Popen([*CLI, "evaluate", "--agent", "expert", "--routes", str(routes),
                             "--workers", "2", "--out", str(tmp_path / "eval"), *QUIET,
                             "--no-progress"], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    workers: list[int] = []
    while time.monotonic() < deadline:
        workers = [p for p in child_processes(proc.pid) if b"spawn_main" in _cmdline(p)]
        if len(workers) >= 2:
            break
        time.sleep(0.2)
    assert len(workers) >= 2, "the pool never started"
    assert _survivors(proc, sig, workers) == [], "workers outlived their parent"


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:  # ended meanwhile
        return b""


def _survivors(proc: subprocess.Popen, sig: int, pids: list[int]) -> list[int]:
    """Send ``sig`` to the run; which of ``pids`` still live 10 s later (killed then)."""
    os.kill(proc.pid, sig)
    proc.wait(timeout=30)
    deadline = time.monotonic() + 10
    while any(process_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = [p for p in pids if process_alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    return left


def _descendants(pid: int) -> list[int]:
    found, todo = [], [pid]
    while todo:
        kids = list(child_processes(todo.pop()))
        found += kids
        todo += kids
    return found


@pytest.mark.sumo
def test_route_processes_die_with_a_killed_parent(tmp_path: Path) -> None:
    # A learned agent drives routes side by side: the pool's worker has route processes
    # forked by a fork server it started. Killing the run must take the worker, the
    # server and every route process with it, whichever of them notices first.
    ckpt = tiny_checkpoint(tmp_path / "tiny.pt")
    routes = _routes(tmp_path / "r.xml", [f"r{i}" for i in range(4)], kind="short")
    proc = subprocess.Popen([*CLI, "evaluate", "--agent", str(ckpt), "--routes", str(routes),
                             "--workers", "2", "--batch", "2", "--out", str(tmp_path / "eval"),
                             *QUIET, "--no-progress"], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    family: list[int] = []
    while time.monotonic() < deadline:
        family = _descendants(proc.pid)
        forked = [p for p in family if b"forkserver" in _cmdline(p)]
        if len(forked) >= 3:  # a server and route processes under it
            break
        time.sleep(0.2)
    assert len(forked) >= 3, "no route process was forked"
    assert _survivors(proc, signal.SIGKILL, family) == [], "processes outlived the run"


# 3. one run per folder ------------------------------------------------------------------

def test_a_second_run_into_a_held_folder_is_refused_naming_the_holder(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with OutputLock(out, "collection"):
        with pytest.raises(OutputInUseError, match=f"PID {os.getpid()}"), OutputLock(out):
            pass
        done = _cli("collect", "--town", "Town05", "--count", "1", "--out", str(out))
        _one_line_error(done, str(out), f"PID {os.getpid()}")
    with OutputLock(out):  # free again once the holder is done (or dead)
        pass


# 4. OS errors and bad values are one line ----------------------------------------------

def test_os_errors_are_one_line(tmp_path: Path) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("x")
    _one_line_error(_cli("collect", "--town", "Town05", "--count", "1",
                         "--out", str(a_file / "sub")), str(a_file))
    _one_line_error(_cli("routes", "generate", "--town", "Town05", "--kind", "tiny",
                         "--count", "1", "-o", str(a_file / "r.xml")), str(a_file))
    _one_line_error(_cli("train", "--data", str(tmp_path), "--out", str(a_file)), "is a file")


def test_a_checkpoint_write_that_fails_is_one_error(tmp_path: Path) -> None:
    # a file size limit makes the write fail as a full disk does (torch: RuntimeError)
    code = (
        "import resource, signal, sys\n"
        "from pathlib import Path\n"
        "import torch\n"
        "from model.checkpoint import save_checkpoint\n"
        "from model.errors import CheckpointError\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 16, 1 << 16))\n"
        "try:\n"
        "    save_checkpoint(Path(sys.argv[1]) / 'c.pt', {'w': torch.zeros(1 << 20)})\n"
        "except CheckpointError as exc:\n"
        "    print('refused:', exc)\n")
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert done.stdout.startswith("refused: cannot write checkpoint"), done.stderr[-2000:]
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no partial file left


@pytest.mark.sumo
def test_a_corrupt_record_is_driven_again_and_rescore_names_it(tmp_path: Path) -> None:
    routes = _routes(tmp_path / "r.xml", ["a"])
    out = tmp_path / "eval"
    assert _cli("evaluate", "--agent", "baseline:constant-throttle", "--routes", str(routes),
                "--out", str(out), *QUIET).returncode == 0
    record = next((out / "records").glob("*.json"))
    record.write_text("{}")
    _one_line_error(_cli("evaluate", "--rescore", "--out", str(out)), record.name, "lacks")
    again = _cli("evaluate", "--agent", "baseline:constant-throttle", "--routes", str(routes),
                 "--out", str(out), *QUIET)
    assert again.returncode == 0, again.stderr[-2000:]
    assert json.loads(record.read_text())["status"] == "ok"


def test_sensor_sizes_are_bounded_before_anything_runs(tmp_path: Path) -> None:
    from model.config import ModelConfig

    _one_line_error(_cli("collect", "--town", "Town05", "--image-px", "100000",
                         "--out", str(tmp_path / "d")), "100000")
    assert not (tmp_path / "d").exists()
    with pytest.raises(ValueError, match="100000"):
        ModelConfig.from_dict({"name": "huge", "sensors": {"camera_px": 100000, "bev_px": 128}})


# 5. expansion bombs ---------------------------------------------------------------------

def test_a_yaml_alias_bomb_is_refused_at_once(tmp_path: Path) -> None:
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)]
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFileError, match="aliases"):
        load_yaml(bomb)
    started = time.monotonic()
    _one_line_error(_cli("study", "--scale", "smoke", "--config", str(bomb),
                         "--out", str(tmp_path / "s")), "aliases")
    assert time.monotonic() - started < 60
    deep = tmp_path / "deep.yaml"
    deep.write_text("a: " + "[" * 200 + "]" * 200 + "\n")
    with pytest.raises(InputFileError, match="deeper"):
        load_yaml(deep)
    towns = tmp_path / "towns.yaml"
    towns.write_text("train_towns: 5\n")
    _one_line_error(_cli("study", "--scale", "smoke", "--config", str(towns),
                         "--out", str(tmp_path / "t")), "train_towns")


def test_an_xml_entity_bomb_is_refused_before_any_parser(tmp_path: Path) -> None:
    decl = ['<!ENTITY e0 "lol">'] + [f'<!ENTITY e{i} "' + f"&e{i - 1};" * 10 + '">'
                                     for i in range(1, 10)]
    bomb = tmp_path / "bomb.osm"
    bomb.write_text('<?xml version="1.0"?>\n<!DOCTYPE osm [\n' + "\n".join(decl)
                    + '\n]>\n<osm version="0.6"><node id="1" lat="0" lon="0">'
                    '<tag k="name" v="&e9;"/></node></osm>\n')
    with pytest.raises(InputFileError, match="entities"):
        refuse_xml_entities(bomb)
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "networks", "import", "--osm", str(bomb),
                           "--name", "Bomb"], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    _one_line_error(done, "entities")
    assert time.monotonic() - started < 60
    routes = tmp_path / "r.xml"
    routes.write_text('<!DOCTYPE routes [<!ENTITY x "1">]><routes/>')
    with pytest.raises(InputFileError):
        from pipeline.routes.leaderboard import read_route_xml

        read_route_xml(routes)


def test_netconvert_has_a_time_limit(tmp_path: Path) -> None:
    net = netgenerate_grid(tmp_path / "grid.net.xml", 1)
    env = os.environ | {"SUMODRIVE_TOOL_TIMEOUT_S": "0.001"}
    done = subprocess.run([sys.executable, "-m", "networks", "import", "--sumo-net", str(net),
                           "--name", "SlowGrid", "--guess-sidewalks"], cwd=REPO,
                          capture_output=True, text=True, timeout=120, env=env)
    _one_line_error(done, "took more than")


# 6. silent corruption -------------------------------------------------------------------

def _dataset(root: Path) -> Path:
    from model.synthetic import write_synthetic_dataset

    return write_synthetic_dataset(root, shards=2, frames=6, camera_px=32, bev_px=32)


def test_a_flipped_shard_is_found_by_verify_training_and_stats(tmp_path: Path) -> None:
    from model.config import SensorResolution
    from model.dataset import DrivingDataset
    from sensors.errors import DatasetError
    from sensors.shards import verify_dataset

    root = _dataset(tmp_path / "d")
    manifest = json.loads((root / "manifest.json").read_text())
    assert all("sha256" in s for s in manifest["shards"])
    assert verify_dataset(root) == []
    shard = root / "shards" / manifest["shards"][0]["file"]
    data = bytearray(shard.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(b ^ 0xFF for b in data[middle:middle + 64])
    shard.write_bytes(bytes(data))
    problems = verify_dataset(root)
    assert len(problems) == 1 and shard.name in problems[0] and "SHA-256" in problems[0]
    done = _cli("dataset", "verify", str(root))
    assert done.returncode == 1 and "1 of 2 shards intact" in done.stdout
    with pytest.raises(DatasetError, match="corrupt"):  # what training opens
        DrivingDataset(root, SensorResolution(camera_px=32, bev_px=32))
    _one_line_error(_cli("dataset", "stats", str(root)), "corrupt")


# 7. the geometry cache cannot run code -------------------------------------------------

class _Planted:
    def __reduce__(self):  # noqa: ANN204
        return (Path.touch, (Path(os.environ["PLANTED_MARKER"]),))


def test_a_planted_or_truncated_geometry_cache_is_rebuilt_not_run(tmp_path: Path) -> None:
    from networks import registry

    net = netgenerate_grid(tmp_path / "grid.net.xml", 1)
    registry.import_town("PlantedGrid", sumo_net=net)
    files = registry.town_files("PlantedGrid")
    reference = registry.load_geometry("PlantedGrid")
    stored = registry._geometry_file(files)
    marker = tmp_path / "ran"
    os.environ["PLANTED_MARKER"] = str(marker)
    try:
        for planted in (pickle.dumps(_Planted()), stored.read_bytes()[:200]):
            stored.write_bytes(planted)
            registry._GEOMETRY.pop("PlantedGrid", None)
            geometry = registry.load_geometry("PlantedGrid")
            assert not marker.exists()
            assert geometry.name == reference.name and len(geometry.lanes) == len(reference.lanes)
            np.testing.assert_array_equal(geometry.lanes[0].centreline,
                                          reference.lanes[0].centreline)
    finally:
        del os.environ["PLANTED_MARKER"]


# 8. bounds, permissions, Ctrl-C ---------------------------------------------------------

def test_keypoint_angles_and_coordinates_are_bounded(tmp_path: Path) -> None:
    from pipeline.routes.leaderboard import read_route_xml

    for second, word in (('x="9" y="5" z="0" yaw="1e308"', "yaw"), ('x="1e300" y="5"', "x")):
        path = tmp_path / "r.xml"
        path.write_text('<routes><route id="a" town="Town05"><waypoint x="0" y="0" z="0"/>'
                        f'<waypoint {second}/></route></routes>')
        with pytest.raises(RouteError, match=f"{word} = 1e\\+30\\d is out of range") as err:
            read_route_xml(path)
        assert len(str(err.value)) < 200  # no 300-digit number


def test_written_files_are_readable_like_any_other(tmp_path: Path) -> None:
    from networks.files import atomic_write_json

    old = os.umask(0o022)
    try:
        atomic_write_json(tmp_path / "m.json", {"a": 1})
    finally:
        os.umask(old)
    root = _dataset(tmp_path / "d")
    for path in (tmp_path / "m.json", root / "manifest.json", *(root / "shards").iterdir()):
        assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~old, path


@pytest.mark.sumo
def test_ctrl_c_records_every_finished_route_before_it_exits(tmp_path: Path) -> None:
    routes = _routes(tmp_path / "r.xml", [f"r{i}" for i in range(6)], kind="short")
    out = tmp_path / "d"
    proc = subprocess.Popen([*CLI, "collect", "--routes", str(routes), "--out", str(out),
                             "--workers", "2", *QUIET], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and len(list((out / "shards").glob("*.npz"))) < 2:
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGINT)
    proc.wait(timeout=120)
    on_disk = {p.name for p in (out / "shards").glob("*.npz")}
    listed = {s["file"] for s in json.loads((out / "manifest.json").read_text())["shards"]}
    assert len(on_disk) >= 2 and on_disk <= listed


# 9. files a run reads name nothing outside its folder, and bad contents are one line ------

def _tiny_config(folder: Path, change: dict | None = None) -> Path:
    """TINY at the synthetic datasets' 32 px, as a model config file."""
    from tests.conftest import TINY

    path = folder / "model.yaml"
    path.write_text(json.dumps(TINY | {"sensors": {"camera_px": 32, "bev_px": 32},
                                       "anchors": 1} | (change or {})))
    return path


def test_a_manifest_shard_that_points_outside_the_dataset_is_refused(tmp_path: Path) -> None:
    from model.config import SensorResolution
    from model.dataset import DrivingDataset
    from sensors.errors import DatasetError

    root = _dataset(tmp_path / "d")
    outside = tmp_path / "outside.npz"
    manifest = json.loads((root / "manifest.json").read_text())
    (root / "shards" / manifest["shards"][0]["file"]).rename(outside)
    for file in ("../../outside.npz", str(outside)):
        manifest["shards"][0]["file"] = file
        (root / "manifest.json").write_text(json.dumps(manifest))
        for command in ("verify", "stats"):
            _one_line_error(_cli("dataset", command, str(root)), "not a shard file")
        with pytest.raises(DatasetError, match="not a shard file"):
            DrivingDataset(root, SensorResolution(camera_px=32, bev_px=32))
    (root / "manifest.json").write_text("[1, 2]")
    _one_line_error(_cli("dataset", "stats", str(root)), "not a JSON object")


def test_a_shard_array_of_the_wrong_shape_or_with_nan_labels_is_one_line(tmp_path: Path) -> None:
    for i, (change, words) in enumerate((
            (lambda a: a.update(waypoints=a["waypoints"][:, 0, 0]), "shape"),
            (lambda a: a["waypoints"].__setitem__((0, 0, 0), np.nan), "NaN"))):
        root = _dataset(tmp_path / f"d{i}")
        manifest = json.loads((root / "manifest.json").read_text())
        entry = manifest["shards"][0]
        path = root / "shards" / entry["file"]
        with np.load(path) as data:
            arrays = {k: data[k].copy() for k in data.files}
        change(arrays)
        np.savez(path, **arrays)
        entry.pop("sha256", None)
        (root / "manifest.json").write_text(json.dumps(manifest))
        _one_line_error(_cli("dataset", "stats", str(root)), entry["file"], words)
        _one_line_error(_cli("train", "--data", str(root), "--out", str(tmp_path / "run"),
                             "--epochs", "1", "--config", str(_tiny_config(tmp_path))), words)
        assert not (tmp_path / "run").exists()


def test_a_record_key_cannot_send_replay_outside_the_evaluation(tmp_path: Path) -> None:
    routes = _routes(tmp_path / "r.xml", ["a"])
    out = tmp_path / "eval"
    assert _cli("evaluate", "--agent", "baseline:constant-throttle", "--routes", str(routes),
                "--out", str(out), "--export-sumo", *QUIET).returncode == 0
    record = next((out / "records").glob("*.json"))
    planted = tmp_path / "elsewhere"
    shutil.copytree(out / "sumo" / record.stem, planted)
    (planted / "replay.py").write_text(f"open({str(tmp_path / 'ran')!r}, 'w')\n")
    data = json.loads(record.read_text())
    record.write_text(json.dumps(data | {"key": "../../elsewhere"}))
    done = _cli("replay", str(out), "--route", "a", "--headless")
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"sumo/{record.stem}" in done.stdout and not (tmp_path / "ran").exists()


def test_study_set_names_cannot_name_files_outside_the_study(tmp_path: Path) -> None:
    config = tmp_path / "study.yaml"
    for key, name in (("val_sets", "../../escape"), ("val_sets", str(tmp_path / "abs")),
                      ("train_sets", "../escape")):
        body = {"val_sets": {name: {"kind": "tiny", "count": 1}}} if key == "val_sets" \
            else {"train_sets": {name: 20}, "middle": name}
        config.write_text(json.dumps(body))
        _one_line_error(_cli("study", "run", "--scale", "smoke", "--config", str(config),
                             "--out", str(tmp_path / "study")), "names files")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study.yaml"]


@pytest.mark.parametrize("command", [
    ["evaluate", "--agent", "expert", "--routes", "r.xml"], ["collect", "--town", "Town05"],
    ["train", "--data", "d"], ["render", "--town", "Town05"],
])
def test_an_empty_out_is_refused(command: list[str]) -> None:
    done = _cli(*command, "--out", "")
    assert done.returncode == 2 and "an empty path is no output folder" in done.stderr


def test_bad_model_configs_are_one_line_before_anything_runs(tmp_path: Path) -> None:
    root = _dataset(tmp_path / "d")
    for change, words in (({"n_head": 0}, "n_head 0 outside"), ({"n_layer": 10 ** 7}, "n_layer"),
                          ({"anchors": 2.5}, "whole number"), ({"num_waypoints": 2}, "must be 4"),
                          ({"head_dims": [2.7, 64]}, "whole number")):
        config = _tiny_config(tmp_path, change)
        _one_line_error(_cli("train", "--data", str(root), "--config", str(config), "--out",
                             str(tmp_path / "run"), "--epochs", "1"), words)
    assert not (tmp_path / "run").exists()


def test_a_folder_no_run_of_the_kind_wrote_is_refused_and_kept(tmp_path: Path) -> None:
    """Nothing already written is lost: evaluate, train and render refuse an --out that
    holds a user's files, and leave them as they were."""
    root = _dataset(tmp_path / "d")
    routes = _routes(tmp_path / "r.xml", ["a"])
    for name, command in (
            ("index.html", ["evaluate", "--agent", "expert", "--routes", str(routes), *QUIET]),
            ("config.yaml", ["train", "--data", str(root), "--epochs", "1",
                             "--config", str(_tiny_config(tmp_path))]),
            ("config.json", ["render", "--town", "Town05", "--seconds", "1"])):
        folder = tmp_path / f"mine-{name}"
        folder.mkdir()
        (folder / name).write_text("my own notes")
        _one_line_error(_cli(*command, "--out", str(folder)), "holds files no", name)
        assert sorted(p.name for p in folder.iterdir() if p.name != ".sumodrive.lock") == [name]
        assert (folder / name).read_text() == "my own notes"


def test_corrupt_run_files_are_one_line(tmp_path: Path) -> None:
    """select's metrics.csv, study advise's frontier.csv and a scenario file nested too
    deep: a line naming the file, never a traceback."""
    run = tmp_path / "run"
    run.mkdir()
    header = "epoch,train_loss,val_loss,val_ds,val_rc,val_is,seconds\n"
    for body, words in (("1,0.5,,,,,1,9\n", "does not fit the header"),
                        ("inf,0.5,,,,,1\n", "not a whole number"), ("1,abc,,,,,1\n", "line 2")):
        (run / "metrics.csv").write_text(header + body)
        _one_line_error(_cli("select", str(run), "--by", "last"), "metrics.csv", words)
    study = tmp_path / "study"
    study.mkdir()
    for text, words in (("a,b\n1,2\n", "lacks kind"),
                        ("kind,routes,seeds,spearman,spearman_p05,spearman_p95,cpu_minutes,"
                         "checkpoints\nshort,1,1,0.5,0.1,0.9,abc,6\n", "holds text")):
        (study / "frontier.csv").write_text(text)
        _one_line_error(_cli("study", "advise", str(study), "--budget-cpu-min", "10"),
                        "frontier.csv", words)
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100000 + "]" * 100000)
    routes = _routes(tmp_path / "r.xml", ["a"])
    _one_line_error(_cli("evaluate", "--agent", "expert", "--routes", str(routes), "--scenarios",
                         str(deep), "--out", str(tmp_path / "eval")), "not JSON", "Recursion")


def test_town_specs_with_absurd_numbers_are_one_line(tmp_path: Path) -> None:
    """A spec whose node lies 1e9 m out (a 970 GiB raster), a NaN node, a billion parked
    cars per km or a building height in words: refused before netconvert runs."""
    good = "name: T\nnodes: {a: [0, 0], b: [200, 0]}\nroads: [{path: [a, b]}]\n"
    spec = tmp_path / "town.yaml"
    for text, words in (
            (good + "furniture: {building_height_m: [tall, 9]}\n", "building_height_m"),
            (good + "furniture: {parked_cars_per_km: 1000000000}\n", "parked_cars_per_km"),
            (good.replace("[200, 0]", "[1000000000, 0]"), "within 20000 m"),
            (good.replace("[200, 0]", "[.nan, 0]"), "within 20000 m")):
        spec.write_text(text)
        done = subprocess.run([sys.executable, "-m", "networks", "build", "--spec", str(spec),
                               "--out", str(tmp_path / "built")], cwd=REPO, capture_output=True,
                              text=True, timeout=120)
        _one_line_error(done, words)
