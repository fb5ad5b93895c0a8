"""Evaluation files without a simulation: summary from records, the route PNG, the sumo-gui
scene export (constructed records and outcomes with hand-computed scores)."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from pipeline.errors import PipelineError
from pipeline.evaluation.criteria import InfractionEvent, InfractionKind
from pipeline.evaluation.files import build_summary, write_summary
from pipeline.evaluation.monitor import RouteOutcome
from pipeline.evaluation.render import render_route_png
from pipeline.evaluation.replay import export_scene
from tests.test_criteria import make_geometry, make_route


def _event(kind: InfractionKind, x: float, **fields) -> dict:
    return InfractionEvent(kind, 10, 0.5, (x, -1.6), **fields).to_dict()


def _record(route_id: str, seed: int, progress: float, events=(), status="ok") -> dict:
    base = {"key": f"{route_id}__seed{seed}", "route_id": route_id, "town": "T", "seed": seed,
            "status": status, "error": None if status == "ok" else "RouteError: bad"}
    if status != "ok":
        return base
    return base | {"length_m": 500.0, "progress_pct": progress, "outside_share": 0.0,
                   "end_reason": "completed", "events": list(events), "sim_time_s": 1.0,
                   "wall_s": 1.0}


def test_summary_means_routes_per_seed_then_seeds_and_counts_failed_routes(tmp_path):
    records = [
        _record("a", 0, 100.0, [_event(InfractionKind.COLLISION_VEHICLE, 5.0)]),  # DS 60
        _record("b", 0, 50.0),  # DS 50 -> seed 0: 55
        _record("a", 1, 100.0),  # DS 100
        _record("b", 1, 100.0, [_event(InfractionKind.RED_LIGHT, 7.0)]),  # DS 70
        _record("c", 1, 0.0, status="failed_planning"),  # DS 0 -> seed 1: 170 / 3
    ]
    summary = write_summary(tmp_path, {"agent": "expert"}, records)
    assert summary["driving_score"] == pytest.approx((55.0 + 170.0 / 3.0) / 2.0)
    assert summary["driving_score_std"] == pytest.approx((170.0 / 3.0 - 55.0) / 2.0)
    assert summary["route_completion"] == pytest.approx((75.0 + 200.0 / 3.0) / 2.0)
    assert summary["routes_ok"] == 4 and summary["routes_total"] == 5
    assert summary["routes_failed"][0]["status"] == "failed_planning"
    assert summary["failed_runs"]["count"] == 1
    assert summary["failed_runs"]["by_status"] == {"failed_planning": 1}
    assert "pooled" in summary["per_km_definition"]
    table = summary["table"].splitlines()
    assert table[0].rstrip().endswith("failed") and table[2].rstrip().endswith("1")
    assert max(len(line) for line in table[:3]) <= 170  # the paper's columns, in a terminal
    # seed 0 drove 0.5 + 0.25 km with one vehicle collision, seed 1 drove 1.0 km
    assert summary["per_seed"]["0"]["collision_vehicle_per_km"] == pytest.approx(1 / 0.75)
    assert summary["per_km"]["red_light"] == pytest.approx(0.5)  # mean of 0 and 1 per km
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["driving_score"] == pytest.approx(summary["driving_score"])
    rows = list(csv.DictReader((tmp_path / "summary.csv").open()))
    assert [r["seed"] for r in rows] == ["0", "1", "mean", "std"]
    assert float(rows[2]["driving_score"]) == pytest.approx(summary["driving_score"])
    route_rows = list(csv.DictReader((tmp_path / "routes.csv").open()))
    assert len(route_rows) == 5 and route_rows[4]["status"] == "failed_planning"


def test_a_batch_where_every_route_failed_is_an_error():
    with pytest.raises(PipelineError, match="all 1 evaluated routes failed"):
        build_summary({}, [_record("c", 0, 0.0, status="failed_simulation")])


def _outcome() -> RouteOutcome:
    xs = np.arange(0.0, 80.0, 0.5)
    path = np.stack([xs, np.where((xs > 40) & (xs < 50), -6.0, -1.6)], axis=1)
    events = (InfractionEvent(InfractionKind.COLLISION_STATIC, 3, 1.0, (30.0, -1.6), "prop:0"),
              InfractionEvent(InfractionKind.OUTSIDE_LANES, 5, 2.0, (41.0, -6.0),
                              distance_m=10.0, share=0.05, message='10 m "outside" <lanes>'))
    return RouteOutcome("r0", 200.0, 40.0, 0.05, events, "", len(path), 8.0, path,
                        (xs > 40) & (xs < 50))


def test_route_png_is_written(tmp_path):
    png = tmp_path / "routes" / "r0.png"
    render_route_png(make_geometry(building=True), make_route(), _outcome(), png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert not list(png.parent.glob("*.tmp*"))


def test_sumo_scene_export_is_relocatable_xml_with_route_path_and_events(tmp_path):
    net = tmp_path / "town.net.xml"
    net.write_text("<net/>")
    cfg = export_scene(tmp_path / "scene", net, None, make_route(), _outcome())
    root = ET.parse(cfg).getroot()
    assert root.find("input/net-file").get("value") == "net.net.xml"  # copied beside it
    assert (tmp_path / "scene" / "net.net.xml").read_text() == "<net/>"
    add = ET.parse(tmp_path / "scene" / "evaluation.add.xml").getroot()
    assert {p.get("id") for p in add.iter("poly")} == {"planned_route", "driven_path"}
    pois = list(add.iter("poi"))
    assert [p.get("type") for p in pois] == ["collision_static", "outside_lanes"]
    assert pois[1].find("param").get("value") == '10 m "outside" <lanes>'
    route = ET.parse(tmp_path / "scene" / "replay.rou.xml").getroot()
    assert route.find("route").get("edges") == "E0"
    assert (tmp_path / "scene" / "replay.py").is_file()


def test_the_closing_line_counts_failed_runs_by_how_they_are_scored() -> None:
    """A run that did not drive has no end_reason; one whose agent crashed mid-drive ends
    agent_crashed; one whose agent failed in destroy keeps the end its drive had. Before,
    a run that did not drive was counted as one that failed after its drive."""
    from pipeline.commands.evaluate import failure_breakdown

    rows = [{"status": "ok", "end_reason": "completed"},
            {"status": "failed_planning", "end_reason": None},
            {"status": "failed_agent", "end_reason": "agent_crashed"},
            {"status": "failed_agent", "end_reason": "completed"},
            {"status": "failed_agent", "end_reason": None}]
    assert failure_breakdown(rows) == (
        " (4 failed: 2 that did not drive, each counted as DS 0; 1 whose agent crashed "
        "mid-drive, as far as it got; 1 whose agent failed once its drive was over, scored "
        "on the whole drive)")
    assert failure_breakdown(rows[:1]) == ""
