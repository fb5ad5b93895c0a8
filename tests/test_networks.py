"""networks: geometry derived from small hand-made specs, checked against hand-computed facts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from networks.builder import build_town
from networks.errors import SpecError
from networks.geometry import JunctionKind, MarkingKind, PropKind
from networks.geometry_build import build_geometry
from networks.polylines import band_polygon, cut_polyline, offset_polyline, signed_area
from networks.spec import load_spec


def _build(tmp_path: Path, spec: dict) -> tuple:
    path = tmp_path / f"{spec['name']}.yaml"
    path.write_text(yaml.safe_dump(spec))
    net, poly = build_town(path, tmp_path)
    return build_geometry(spec["name"], net, poly), net, poly


def test_offset_and_band_of_a_straight_line() -> None:
    line = np.array([[0.0, 0.0], [10.0, 0.0]])
    np.testing.assert_allclose(offset_polyline(line, 2.0), [[0, 2], [10, 2]])
    band = band_polygon(line, 4.0)
    assert signed_area(band) == pytest.approx(40.0)  # 10 m x 4 m, counter-clockwise
    np.testing.assert_allclose(cut_polyline(line, 2.0, 5.0), [[2, 0], [5, 0]])


def test_straight_road_lanes_markings_and_speed(tmp_path: Path) -> None:
    """Two-way road east-west, 2 lanes of 3.5 m each way plus a 2 m sidewalk each side.

    netconvert spreads each direction to the right of the node line: eastbound lanes lie
    south of y=0: lane 2 (inner) centre -1.75, lane 1 -5.25, sidewalk (index 0) -8.0.
    """
    geometry, _, _ = _build(tmp_path, {
        "name": "Straight",
        "nodes": {"a": [0, 0], "b": [200, 0]},
        "roads": [{"path": ["a", "b"], "lanes": 2, "lane_width_m": 3.5, "sidewalk_m": 2.0,
                   "speed_kmh": 50}],
    })
    east = {lane.index: lane for lane in geometry.lanes if lane.edge_id == "a-b"}
    assert sorted(east) == [1, 2]  # index 0 is the sidewalk, not a car lane
    assert np.median(east[2].centreline[:, 1]) == pytest.approx(-1.75, abs=0.01)
    assert np.median(east[1].centreline[:, 1]) == pytest.approx(-5.25, abs=0.01)
    assert east[1].speed_mps == pytest.approx(50 / 3.6, abs=0.01)
    assert east[1].width_m == pytest.approx(3.5)
    ys = {kind: sorted(round(float(np.median(m.polyline[:, 1])), 2)
                       for m in geometry.markings if m.kind == kind) for kind in MarkingKind}
    assert ys[MarkingKind.DASHED] == [-3.5, 3.5]  # between same-direction lanes
    assert ys[MarkingKind.SOLID] == [-7.0, 0.0, 7.0]  # two kerbs, one centre line
    assert ys[MarkingKind.STOP] == []  # dead ends have no stop line
    assert {j.kind for j in geometry.junctions} == {JunctionKind.DEAD_END}
    walk_ys = sorted(round(float(s[:, 1].mean()), 2) for s in geometry.sidewalks)
    assert walk_ys == [-8.0, 0.0, 0.0, 8.0]  # a sidewalk each side, a walking area at each end


def _cross_spec(centre_type: str, minor_speed: float = 40) -> dict:
    """Four arms of 150 m around a centre junction; east-west is the faster major road."""
    return {
        "name": "Cross",
        "nodes": {"c": [0, 0, centre_type], "e": [150, 0], "w": [-150, 0], "n": [0, 150],
                  "s": [0, -150]},
        "roads": [{"path": ["w", "c", "e"], "speed_kmh": 50},
                  {"path": ["s", "c", "n"], "speed_kmh": minor_speed}],
    }


def test_traffic_light_links_stop_lines_and_heads(tmp_path: Path) -> None:
    geometry, _, _ = _build(tmp_path, _cross_spec("traffic_light"))
    centre = next(j for j in geometry.junctions if j.id == "c")
    assert centre.kind == JunctionKind.TRAFFIC_LIGHT
    links = geometry.signal_links
    assert {link.from_lane for link in links} == {"w-c_1", "e-c_1", "n-c_1", "s-c_1"}
    assert [(k.tls_id, k.link_index) for k in links] == sorted((k.tls_id, k.link_index)
                                                              for k in links)
    lanes = {lane.id: lane for lane in geometry.lanes}
    for link in links:
        lane = lanes[link.from_lane]
        end, d = lane.centreline[-1], lane.centreline[-1] - lane.centreline[-2]
        d /= np.linalg.norm(d)
        width = np.linalg.norm(link.stop_line[1] - link.stop_line[0])
        assert width == pytest.approx(lane.width_m, abs=1e-6)
        assert abs(np.dot(link.stop_line[1] - link.stop_line[0], d)) < 1e-6  # perpendicular
        np.testing.assert_allclose(link.stop_line.mean(axis=0), end, atol=1e-6)
        rel = link.head_position[:2] - end
        right = np.array([d[1], -d[0]])
        assert np.dot(rel, right) == pytest.approx(0.5 * lane.width_m + 0.5, abs=1e-6)
        assert link.head_position[2] == pytest.approx(5.0)
        assert link.via_lane.startswith(":c_")
    stops = [m for m in geometry.markings if m.kind == MarkingKind.STOP]
    assert len(stops) == 4  # one per entering single-lane approach
    assert len(geometry.crossings) == 4  # one per arm, guessed at the urban junction
    assert geometry.stop_zones == ()


def test_allway_stop_has_a_zone_on_every_approach(tmp_path: Path) -> None:
    geometry, _, poly = _build(tmp_path, _cross_spec("allway_stop"))
    zones = geometry.stop_zones
    assert sorted(z.lane_id for z in zones) == ["e-c_1", "n-c_1", "s-c_1", "w-c_1"]
    for zone in zones:
        assert zone.junction_id == "c"
        assert abs(signed_area(zone.polygon)) == pytest.approx(4.0 * 3.3, rel=0.02)
    signs = [p for p in geometry.props if p.kind == PropKind.STOP_SIGN]
    assert len(signs) == 4
    assert poly.read_text().count('type="prop.stop_sign"') == 4


def test_priority_stop_zones_only_on_the_minor_road(tmp_path: Path) -> None:
    geometry, _, _ = _build(tmp_path, _cross_spec("priority_stop", minor_speed=30))
    assert sorted(z.lane_id for z in geometry.stop_zones) == ["n-c_1", "s-c_1"]


def test_buildings_and_props_keep_off_roads(tmp_path: Path) -> None:
    from matplotlib.path import Path as MplPath

    geometry, _, _ = _build(tmp_path, _cross_spec("traffic_light"))
    assert len(geometry.buildings) > 4
    points = np.concatenate([lane.centreline for lane in geometry.lanes]
                            + list(geometry.sidewalks))
    for b in geometry.buildings:
        assert not MplPath(b.outline).contains_points(points).any()
        assert signed_area(b.outline) > 0  # counter-clockwise
        assert b.height_m > 0
    props = np.array([p.position for p in geometry.props])
    assert len(props) > 10
    for lane in geometry.lanes:  # no pole, tree, car or sign stands in a car lane
        assert not MplPath(band_polygon(lane.centreline, lane.width_m)).contains_points(
            props).any(), lane.id


@pytest.mark.parametrize(("spec", "needle"), [
    ({"name": "X", "roads": [{"path": ["a", "b"]}]}, "unknown node 'a'"),
    ({"name": "X", "nodes": {"a": [0, 0], "b": [1, 1]},
      "roads": [{"path": ["a", "b"], "lanes": 9}]}, "lanes must be 1..6"),
    ({"name": "X", "nodes": {"a": [0, 0, "roundabout"]}}, "unknown junction type"),
    ({"name": "X", "bogus": 1}, "unknown keys"),
    ({"name": "X", "nodes": {"a": [0, 0]}}, "no roads"),
])
def test_bad_specs_raise_spec_error(tmp_path: Path, spec: dict, needle: str) -> None:
    path = tmp_path / "X.yaml"
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(SpecError, match=needle):
        load_spec(path)
