"""Route XML: reading, writing, CARLA <-> world conversion and clear errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from networks.errors import RouteError
from networks.routing.plan import RouteSpec
from pipeline.routes.leaderboard import (
    RouteRecord,
    load_routes,
    net_offset_of,
    read_route_xml,
    write_route_xml,
    write_routes,
)
from tests.conftest import CARLA_MAPS, CARLA_ROUTES, needs_shared

SAMPLE = """<?xml version='1.0' encoding='UTF-8'?>
<routes>
  <route id="0" town="Town01">
    <waypoint x="-5.010025" y="70.409996" z="0.0" pitch="0.0" roll="0.0" yaw="180.000099"/>
    <waypoint x="94.989975" y="170.409996" z="0.0" pitch="0.0" roll="0.0" yaw="90.0"/>
  </route>
  <route id="7" town="Town02">
    <weather cloudiness="10" precipitation="0"/>
    <waypoint x="1.5" y="2.5" z="0.3" pitch="360.0" roll="0.0" yaw="-90.0"/>
    <waypoint x="11.5" y="2.5" z="0.3" pitch="0.0" roll="0.0" yaw="0.0"/>
  </route>
</routes>
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "r.xml"
    path.write_text(text)
    return path


def test_read_sample_values_and_lines(tmp_path: Path) -> None:
    records = read_route_xml(_write(tmp_path, SAMPLE))
    assert [(r.route_id, r.town, r.line) for r in records] == [
        ("0", "Town01", 3), ("7", "Town02", 7)]
    assert records[0].waypoints[0].tolist() == [-5.010025, 70.409996, 0.0, 0.0, 0.0, 180.000099]
    assert records[1].weather == {"cloudiness": "10", "precipitation": "0"}
    assert records[0].weather is None


def test_record_round_trip_is_bit_exact(tmp_path: Path) -> None:
    records = read_route_xml(_write(tmp_path, SAMPLE))
    out = tmp_path / "out.xml"
    write_route_xml(out, records)
    again = read_route_xml(out)
    assert len(again) == len(records) and all(
        a.route_id == b.route_id and a.town == b.town and a.weather == b.weather
        and np.array_equal(a.waypoints, b.waypoints) for a, b in zip(again, records, strict=True))


def test_carla_to_world_uses_net_offset(tmp_path: Path) -> None:
    nets = {"Town01": tmp_path / "a.net.xml", "Town02": tmp_path / "b.net.xml"}
    nets["Town01"].write_text('<net><location netOffset="0.06,328.61" convBoundary="0,0,1,1"/>')
    nets["Town02"].write_text('<net><location netOffset="5.46,304.56"/></net>')
    specs = load_routes(_write(tmp_path, SAMPLE), nets)
    # hand-computed: x + 0.06, -y + 328.61; CARLA yaw 180 deg clockwise -> -pi (wrapped)
    np.testing.assert_allclose(specs[0].keypoints[0], [-4.950025, 258.200004], atol=1e-9)
    assert math.isclose(abs(specs[0].keypoint_yaw[0]), math.pi, abs_tol=1e-5)
    # CARLA yaw 90 (clockwise, facing +y_carla = south) -> world yaw -pi/2
    assert math.isclose(specs[0].keypoint_yaw[1], -math.pi / 2, abs_tol=1e-9)
    np.testing.assert_allclose(specs[1].keypoints[1], [16.96, 302.06], atol=1e-9)
    # world -> file -> world keeps the keypoints to 1e-9 m
    out = tmp_path / "w.xml"
    write_routes(out, specs, nets)
    back = load_routes(out, nets)
    for a, b in zip(specs, back, strict=True):
        np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-9)
        np.testing.assert_allclose(np.cos(a.keypoint_yaw), np.cos(b.keypoint_yaw), atol=1e-9)


@pytest.mark.parametrize(("text", "needle"), [
    ("<routes><route id='1' town='T'><waypoint x='1' y='2'/></route></routes>",
     "route '1': needs at least 2 waypoints"),
    ("<routes><route id='1'><waypoint x='1' y='2'/></route></routes>", "'id' and 'town'"),
    ("<routes><route id='1' town='T'><waypoint x='a' y='2'/><waypoint x='1' y='2'/>"
     "</route></routes>", "waypoint 0 has a non-numeric"),
    ("<routes><route id='1' town='T'>", "not valid XML"),
    ("<foo/>", "expected <routes>"),
    ("<routes/>", "no <route> elements"),
])
def test_bad_files_name_the_problem(tmp_path: Path, text: str, needle: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(RouteError, match=None) as info:
        read_route_xml(path)
    assert needle in str(info.value) and str(path) in str(info.value)


def test_bad_route_names_its_line(tmp_path: Path) -> None:
    bad = SAMPLE.replace('<waypoint x="11.5" y="2.5" z="0.3" pitch="0.0" roll="0.0" yaw="0.0"/>',
                         "")
    with pytest.raises(RouteError, match=r"r.xml:7: route '7'"):
        read_route_xml(_write(tmp_path, bad))


def test_unknown_town_in_explicit_map(tmp_path: Path) -> None:
    net = tmp_path / "a.net.xml"
    net.write_text('<net><location netOffset="0.06,328.61"/></net>')
    with pytest.raises(RouteError, match="unknown town 'Town02'"):
        load_routes(_write(tmp_path, SAMPLE), {"Town01": net})
    with pytest.raises(RouteError, match="cannot read net file"):
        load_routes(_write(tmp_path, SAMPLE), {"Town01": tmp_path / "missing", "Town02": net})


def test_spec_without_file_writes(tmp_path: Path) -> None:
    net = tmp_path / "n.net.xml"
    net.write_text('<net><location netOffset="10.0,20.0"/></net>')
    spec = RouteSpec("a", "X", np.array([[10.0, 20.0], [15.0, 20.0]]), np.array([0.0, 0.5]))
    write_routes(tmp_path / "s.xml", [spec], {"X": net})
    rec: RouteRecord = read_route_xml(tmp_path / "s.xml")[0]
    np.testing.assert_allclose(rec.waypoints[:, :2], [[0.0, 0.0], [5.0, 0.0]], atol=1e-12)
    assert rec.waypoints[1, 5] == pytest.approx(-math.degrees(0.5))


@needs_shared
def test_all_carla_route_files_read() -> None:
    counts = {p.name: len(read_route_xml(p)) for p in sorted(CARLA_ROUTES.glob("*.xml"))}
    assert counts["routes_town01_tiny.xml"] == 292 and counts["routes_town01_long.xml"] == 10
    assert net_offset_of(str(CARLA_MAPS / "Town01.net.xml")) == (0.06, 328.61)
