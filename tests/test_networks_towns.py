"""networks: built-in towns meet their counts, builds are deterministic and cached,
real CARLA maps import, and the CLI reports user errors as one line."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import networks.registry as registry
from networks.builder import build_town
from networks.errors import UnknownTownError
from networks.geometry import JunctionKind, PropKind
from networks.polylines import signed_area
from networks.stats import town_stats
from tests.conftest import CARLA_MAPS, REPO, needs_shared, netgenerate_grid

BUILTIN = ["Town01", "Town02", "Town03", "Town04", "Town05", "Town06", "Town07", "Town10"]
MIN_KM = {"Town04": 8.0, "Town06": 8.0}  # highway towns (issue 2); others 3 km


def test_builtin_towns_are_listed() -> None:
    assert registry.builtin_towns() == BUILTIN


@pytest.mark.parametrize("name", BUILTIN)
def test_builtin_town_meets_its_counts(name: str) -> None:
    s = town_stats(name)
    assert s.road_km >= MIN_KM.get(name, 3.0)
    if name != "Town07":  # the rural town is exempt from the 8-signal rule
        assert s.junctions[JunctionKind.TRAFFIC_LIGHT] >= 8
    assert s.junctions[JunctionKind.ALLWAY_STOP] + s.junctions[JunctionKind.PRIORITY_STOP] >= 2
    assert s.crossings >= 10 and s.sidewalks >= 20
    assert s.buildings >= 50 and s.props >= 100
    kinds = {p.kind for p in registry.load_geometry(name).props}
    assert kinds == set(PropKind)  # poles, parked cars, trees, stop signs, signal poles
    assert s.strongly_connected == 1.0  # every car edge reaches every other


def test_geometry_reloads_from_its_store_without_building(monkeypatch) -> None:
    built = registry.load_geometry("Town05")
    registry._GEOMETRY.clear()

    def no_build(*args, **kwargs):
        raise AssertionError("the geometry was built again instead of read from its store")

    monkeypatch.setattr(registry, "build_geometry", no_build)
    geometry = registry.load_geometry("Town05")
    assert geometry.name == "Town05" and len(geometry.signal_links) > 50
    assert [lane.id for lane in geometry.lanes] == [lane.id for lane in built.lanes]
    assert registry.load_geometry("Town05") is geometry  # in-memory cache


def test_building_twice_gives_identical_bytes(tmp_path: Path) -> None:
    spec = registry.SPEC_DIR / "Town01.yaml"
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    net_a, poly_a = build_town(spec, a)
    net_b, poly_b = build_town(spec, b)
    assert net_a.read_bytes() == net_b.read_bytes()
    assert poly_a.read_bytes() == poly_b.read_bytes()


def test_spec_change_triggers_rebuild(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    specs, cache = tmp_path / "specs", tmp_path / "cache"
    specs.mkdir()
    monkeypatch.setattr(registry, "SPEC_DIR", specs)
    monkeypatch.setenv("SUMODRIVE_CACHE", str(cache))
    text = "name: Tiny\nnodes: {a: [0, 0], b: [300, 0]}\nroads: [{path: [a, b], speed_kmh: 30}]\n"
    (specs / "Tiny.yaml").write_text(text)
    first = registry.town_files("Tiny")
    mtime = first.net_path.stat().st_mtime_ns
    assert registry.town_files("Tiny").net_path == first.net_path  # unchanged: cached
    assert first.net_path.stat().st_mtime_ns == mtime
    assert 'speed="8.33"' in first.net_path.read_text()  # 30 km/h
    (specs / "Tiny.yaml").write_text(text.replace("30", "50"))
    second = registry.town_files("Tiny")
    assert second.net_path != first.net_path
    assert 'speed="13.89"' in second.net_path.read_text()  # 50 km/h
    assert not first.net_path.exists()  # the stale build is pruned


def test_unknown_town_lists_known_ones() -> None:
    with pytest.raises(UnknownTownError, match="Town05"):
        registry.town_files("Town99")


@needs_shared
def test_import_carla_sumo_net() -> None:
    files = registry.import_town("CarlaT01", sumo_net=CARLA_MAPS / "Town01.net.xml")
    assert files.source == "sumo-net" and "CarlaT01" in registry.list_towns()
    assert Path(os.environ["SUMODRIVE_HOME"]) in files.net_path.parents
    geometry = registry.load_geometry("CarlaT01")
    assert list(geometry.net_offset) == [0.06, 328.61]  # <location netOffset> of the file
    tls = [j for j in geometry.junctions if j.kind == JunctionKind.TRAFFIC_LIGHT]
    assert len(tls) >= 5 and len(geometry.signal_links) > 0
    assert geometry.sidewalks == ()  # the CARLA nets have none (shared/carla/README.md)


def test_a_stored_geometry_names_the_net_where_the_town_is_now(tmp_path, monkeypatch):
    """The geometry store is keyed by the net's content, so the same net imported in
    another home shares a stored geometry; it must name that home's net (the expert reads
    the net's link states through it), not the one it was first built from."""
    net = tmp_path / "grid.net.xml"
    netgenerate_grid(net, 1)
    monkeypatch.setenv("SUMODRIVE_HOME", str(tmp_path / "first"))
    registry.import_town("MovedGrid", sumo_net=net)
    first = registry.load_geometry("MovedGrid")
    monkeypatch.setenv("SUMODRIVE_HOME", str(tmp_path / "second"))
    registry._GEOMETRY.clear()  # a new process
    files = registry.import_town("MovedGrid", sumo_net=net)
    again = registry.load_geometry("MovedGrid")
    assert first.net_path != again.net_path == str(files.net_path)
    assert Path(again.net_path).is_file()


@needs_shared
def test_import_carla_opendrive_with_sidewalks() -> None:
    files = registry.import_town("XodrT01", opendrive=CARLA_MAPS / "Town01.xodr",
                                 guess_sidewalks=True)
    assert files.source == "opendrive"
    geometry = registry.load_geometry("XodrT01")
    assert len(geometry.lanes) > 100
    assert len(geometry.sidewalks) > 20 and len(geometry.crossings) > 10


TINY_OSM = """<?xml version="1.0" encoding="UTF-8"?>
<osm version="0.6" generator="sumodrive test">
  <bounds minlat="48.0000" minlon="11.0000" maxlat="48.0040" maxlon="11.0060"/>
  <node id="1" lat="48.0020" lon="11.0000"/><node id="2" lat="48.0020" lon="11.0030"/>
  <node id="3" lat="48.0020" lon="11.0060"/><node id="4" lat="48.0000" lon="11.0030"/>
  <node id="5" lat="48.0040" lon="11.0030"/>
  <node id="11" lat="48.0025" lon="11.0035"/><node id="12" lat="48.0025" lon="11.0045"/>
  <node id="13" lat="48.0032" lon="11.0045"/><node id="14" lat="48.0032" lon="11.0035"/>
  <way id="100"><nd ref="1"/><nd ref="2"/><nd ref="3"/><tag k="highway" v="residential"/></way>
  <way id="101"><nd ref="4"/><nd ref="2"/><nd ref="5"/><tag k="highway" v="secondary"/></way>
  <way id="200"><nd ref="11"/><nd ref="12"/><nd ref="13"/><nd ref="14"/><nd ref="11"/>
    <tag k="building" v="yes"/><tag k="building:levels" v="4"/></way>
</osm>
"""


def test_import_osm_with_building(tmp_path: Path) -> None:
    """A 450 m OSM crossroads with one 4-storey building (about 75 m x 78 m)."""
    osm = tmp_path / "tiny.osm"
    osm.write_text(TINY_OSM)
    registry.import_town("TinyOsm", osm=osm, guess_sidewalks=True)
    geometry = registry.load_geometry("TinyOsm")
    assert len(geometry.sidewalks) > 0 and len(geometry.lanes) > 4
    (building,) = geometry.buildings
    assert building.height_m == pytest.approx(4 * 3.0)  # building:levels x storey height
    assert abs(signed_area(building.outline)) == pytest.approx(74.6 * 77.8, rel=0.03)


def _cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "networks", *args], capture_output=True,
                          text=True, cwd=REPO, env={**os.environ, **(env or {})}, timeout=120)


def _assert_one_line_error(proc: subprocess.CompletedProcess[str], needle: str) -> None:
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr


def test_cli_unknown_town() -> None:
    _assert_one_line_error(_cli("show", "NoSuchTown", "-o", "/tmp/x.png"), "unknown town")


def test_cli_show_checks_its_output_and_window(tmp_path: Path) -> None:
    _assert_one_line_error(_cli("show", "Town01", "-o", str(tmp_path)), "is a directory")
    _assert_one_line_error(_cli("show", "Town01", "--around", "99999", "0", "-o",
                                str(tmp_path / "m.png")), "misses Town01")
    _assert_one_line_error(_cli("show", "Town01", "--around", "0", "0", "--radius", "-5",
                                "-o", str(tmp_path / "m.png")), "--radius must be positive")
    assert not list(tmp_path.iterdir())  # nothing drawn for bad input
    proc = _cli("show", "Town01", "-o", str(tmp_path / "map"))  # matplotlib adds .png
    assert proc.returncode == 0 and proc.stdout.strip() == str(tmp_path / "map.png")
    assert (tmp_path / "map.png").stat().st_size > 10_000


def test_cli_missing_and_corrupt_net(tmp_path: Path) -> None:
    _assert_one_line_error(_cli("import", "--sumo-net", str(tmp_path / "no.net.xml"),
                                "--name", "Gone"), "not found")
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge id='x'>")
    _assert_one_line_error(_cli("import", "--sumo-net", str(bad), "--name", "Bad"), "corrupt")


def test_cli_corrupted_user_town(tmp_path: Path) -> None:
    home = {"SUMODRIVE_HOME": str(tmp_path)}
    net = tmp_path / "ok.net.xml"
    build_town(registry.SPEC_DIR / "Town02.yaml", tmp_path)
    (tmp_path / "Town02.net.xml").rename(net)
    assert _cli("import", "--sumo-net", str(net), "--name", "Mine", env=home).returncode == 0
    (tmp_path / "towns" / "Mine" / "Mine.net.xml").write_text("garbage <")
    _assert_one_line_error(_cli("show", "Mine", "-o", str(tmp_path / "m.png"), env=home),
                           "corrupt net file")


def test_cli_bad_spec(tmp_path: Path) -> None:
    spec = tmp_path / "Bad.yaml"
    spec.write_text("name: Bad\nroads:\n  - {path: [a, b]}\n")
    _assert_one_line_error(_cli("build", "--spec", str(spec), "--out", str(tmp_path)),
                           "unknown node 'a'")


def test_cli_list_and_show(tmp_path: Path) -> None:
    proc = _cli("list")
    assert proc.returncode == 0, proc.stderr
    rows = {line.split()[0]: line.split() for line in proc.stdout.splitlines()[1:]}
    assert set(BUILTIN) <= set(rows) and rows["Town05"][-1] == "built-in"
    out = tmp_path / "map.png"
    assert _cli("show", "Town03", "-o", str(out)).returncode == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 50_000


def _sumo_tool(name: str) -> Path:
    import sumo  # the eclipse-sumo wheel ships SUMO's python tools

    return Path(sumo.SUMO_HOME) / "tools" / name


@pytest.mark.sumo
@pytest.mark.parametrize("name", BUILTIN)
def test_town_runs_traffic_and_pedestrians_in_sumo(name: str, tmp_path: Path) -> None:
    """120 s of SUMO (the binary, not libsumo) with a vehicle and a walker every 2 s:
    every route is routable, nothing jams, teleports or errors."""
    files = registry.town_files(name)
    trips, walks = tmp_path / "trips.xml", tmp_path / "walks.xml"
    common = [sys.executable, str(_sumo_tool("randomTrips.py")), "-n", str(files.net_path),
              "-e", "120", "-p", "2"]
    subprocess.run([*common, "-o", str(trips), "--seed", "1", "--validate"], check=True,
                   capture_output=True, timeout=120, cwd=tmp_path)  # --validate writes here
    subprocess.run([*common, "-o", str(walks), "--seed", "2", "--pedestrians",
                    "--prefix", "walker"], check=True, capture_output=True, timeout=120,
                   cwd=tmp_path)
    proc = subprocess.run(
        ["sumo", "-n", str(files.net_path), "-a", str(files.poly_path),
         "-r", f"{trips},{walks}", "--end", "300", "--no-step-log", "--time-to-teleport",
         "300", "--duration-log.statistics"],
        capture_output=True, text=True, timeout=300)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-2000:]
    for bad in ("Error", "Teleporting", "jammed", "collision"):
        assert bad not in log, log[-2000:]
    assert "Inserted: 60" in log  # all 60 vehicles got onto the network
