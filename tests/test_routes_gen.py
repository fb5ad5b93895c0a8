"""Route generation on the built-in towns, and the ``routes`` CLI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from networks import registry
from networks.routing.plan import RoadOption
from networks.routing.planner import plan_route
from pipeline.routes.generate import (
    LONG_MIN_M,
    SHORT_RANGE_M,
    TINY_MAX_M,
    generate_routes,
    maneuver_spans,
)
from pipeline.routes.leaderboard import load_routes, write_routes
from tests.conftest import CARLA_MAPS, CARLA_ROUTES, REPO, needs_shared

KINDS = ("tiny", "short", "long")


@pytest.mark.parametrize("town", registry.builtin_towns())
def test_generated_routes_plan_to_their_end_in_every_builtin_town(town: str) -> None:
    for kind in KINDS:
        specs = generate_routes(town, kind, 4, seed=3)
        assert len(specs) == 4, (town, kind)
        assert len({s.route_id for s in specs}) == 4
        for spec in specs:
            route = plan_route(spec)
            assert np.linalg.norm(route.points[-1] - spec.keypoints[-1]) < 1.0
            n = len(maneuver_spans(route))
            if kind == "tiny":
                assert n == 1 and route.length_m < TINY_MAX_M
            elif kind == "short":
                assert n >= 2 and SHORT_RANGE_M[0] <= route.length_m <= SHORT_RANGE_M[1]
            else:
                assert route.length_m > LONG_MIN_M


def test_a_count_above_what_the_town_holds_ends_early(monkeypatch: pytest.MonkeyPatch) -> None:
    from pipeline.routes import generate as route_gen

    monkeypatch.setattr(route_gen, "STALE_CANDIDATES", 100)
    drawn: list = []
    candidates = route_gen._candidates

    def counted(*args):  # noqa: ANN002, ANN202
        for route in candidates(*args):
            drawn.append(route)
            yield route

    monkeypatch.setattr(route_gen, "_candidates", counted)
    every = generate_routes("Town01", "tiny", 100_000, seed=0)  # budget: 4 million tries
    assert 0 < len(every) < 1000
    # the search gave up exactly 100 candidates after the last one that brought a route
    seen, last_new = set(), -1
    for i, route in enumerate(drawn):
        key = route_gen._dedupe_key(route)
        if key not in seen and route_gen.classify(route) is route_gen.RouteKind.TINY:
            seen.add(key)
            last_new = i
    assert len(seen) == len(every)
    assert len(drawn) - 1 - last_new == 100


@pytest.mark.parametrize(("town", "kind", "count"), [("Town05", "tiny", 80),
                                                      ("Town03", "short", 30)])
def test_the_early_stop_leaves_reachable_counts_alone(monkeypatch: pytest.MonkeyPatch,
                                                       town: str, kind: str, count: int) -> None:
    from pipeline.routes import generate as route_gen

    default = generate_routes(town, kind, count, seed=2)
    monkeypatch.setattr(route_gen, "STALE_CANDIDATES", 10**9)  # never stop early
    unbounded = generate_routes(town, kind, count, seed=2)
    assert [s.keypoints.tolist() for s in default] == [s.keypoints.tolist() for s in unbounded]


def test_same_seed_same_routes_and_no_duplicates(tmp_path: Path) -> None:
    a = generate_routes("Town05", "tiny", 30, seed=11)
    b = generate_routes("Town05", "tiny", 30, seed=11)
    c = generate_routes("Town05", "tiny", 30, seed=12)
    assert [s.keypoints.tolist() for s in a] == [s.keypoints.tolist() for s in b]
    assert [s.keypoints.tolist() for s in a] != [s.keypoints.tolist() for s in c]
    ends = {tuple(np.round(s.keypoints, 1).ravel()) for s in a}
    assert len(ends) == len(a)
    # through a route file and back, the same dense route
    path = tmp_path / "t.xml"
    write_routes(path, a)
    for spec, back in zip(a, load_routes(path), strict=True):
        np.testing.assert_allclose(back.keypoints, spec.keypoints, atol=1e-9)
        assert plan_route(back).edges == plan_route(spec).edges


def test_tiny_routes_start_before_the_manoeuvre() -> None:
    for spec in generate_routes("Town05", "tiny", 10, seed=0):
        route = plan_route(spec)
        (lo, _, command), = maneuver_spans(route)
        assert command in (RoadOption.LEFT, RoadOption.RIGHT, RoadOption.STRAIGHT)
        assert route.s_m[lo] > 3.0  # follow-lane approach before the command


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pipeline", "routes", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=300)


def test_cli_bad_file_one_line_no_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.xml"
    bad.write_text("<routes>\n<route id='3' town='Town05'><waypoint x='0' y='0'/></route>\n"
                   "<route id='4' town='Town05'><waypoint x='0' y='0'/></route>\n</routes>")
    proc = _cli("validate", str(bad))
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    # validate names every bad route, not only the first one
    assert f"{bad}:2: route '3' (Town05): needs at least 2 waypoints" in proc.stdout
    assert f"{bad}:3: route '4' (Town05): needs at least 2 waypoints" in proc.stdout
    assert "0 ok, 2 bad" in proc.stdout
    # stats counts what planned, names each route that did not and exits non-zero
    stats = _cli("stats", str(bad))
    assert stats.returncode == 1 and "Traceback" not in stats.stderr
    assert f"{bad}:3: route '4' (Town05): needs at least 2 waypoints" in stats.stderr
    assert "0 routes planned (2 failed)" in stats.stdout


def test_cli_validate_names_each_bad_route(tmp_path: Path) -> None:
    good = generate_routes("Town05", "tiny", 2, seed=0)
    path = tmp_path / "mix.xml"
    write_routes(path, good)
    text = path.read_text().replace('town="Town05"', 'town="Nowhere"', 1)
    path.write_text(text)
    proc = _cli("validate", str(path))
    assert proc.returncode == 1, proc.stderr
    assert "unknown town 'Nowhere'" in proc.stdout and "1 ok, 1 bad" in proc.stdout


def test_cli_town_plans_every_route_on_that_town(tmp_path: Path) -> None:
    path = tmp_path / "elsewhere.xml"
    write_routes(path, generate_routes("Town05", "tiny", 2, seed=0))
    path.write_text(path.read_text().replace('town="Town05"', 'town="Nowhere"'))
    assert _cli("validate", str(path)).returncode == 1  # the file's own town is unknown
    proc = _cli("validate", "--town", "Town05", str(path))
    assert proc.returncode == 0 and "2 ok, 0 bad" in proc.stdout, proc.stdout + proc.stderr
    two = _cli("validate", "--town", "Town05", "Town03", str(path))
    assert two.returncode == 2 and "Traceback" not in two.stderr


def test_cli_generate_stats_show(tmp_path: Path) -> None:
    out = tmp_path / "short.xml"
    proc = _cli("generate", "--town", "Town05", "--kind", "short", "--count", "3", "--seed",
                "2", "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert len(load_routes(out)) == 3
    stats = _cli("stats", str(out))
    assert stats.returncode == 0 and "3 routes" in stats.stdout and "left" in stats.stdout
    png = tmp_path / "short.png"
    show = _cli("show", str(out), "-o", str(png))
    assert show.returncode == 0 and png.stat().st_size > 10_000


def test_cli_route_files_after_town_count_as_files(tmp_path: Path) -> None:
    """--town takes every value after it: route files among them are read as FILE, so
    either order works; with none, or two for show, a one-line error."""
    path = tmp_path / "r.xml"
    write_routes(path, generate_routes("Town05", "tiny", 2, seed=0))
    proc = _cli("validate", "--town", "Town05", str(path))
    assert proc.returncode == 0 and f"{path}: 2 ok, 0 bad" in proc.stdout
    for args in (("validate", "--town", "Town05"),
                 ("show", "--town", "Town05", str(path), str(path), "-o", str(tmp_path / "x"))):
        proc = _cli(*args)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
        assert "route file" in proc.stderr and "Traceback" not in proc.stderr


@needs_shared
def test_cli_validate_carla_file_off_road_waypoint() -> None:
    proc = _cli("validate", str(CARLA_ROUTES / "routes_town04_long.xml"), "--town",
                str(CARLA_MAPS / "Town04.net.xml"))
    assert proc.returncode == 1
    assert "route '35' (Town04): waypoint 30" in proc.stdout and "off the road" in proc.stdout
    assert "19 ok, 1 bad" in proc.stdout


def test_a_keypoint_on_the_oncoming_lane_is_warned_of_as_a_detour(tmp_path) -> None:
    """The last keypoint of a 33 m route moved onto the oncoming lane and turned with it:
    the planner must go round the block (405 m) to reach it, which validate warns of."""
    import dataclasses

    from pipeline.routes.report import detour_warning

    spec = generate_routes("Town05", "tiny", 1, 4)[0]
    keys, yaw = spec.keypoints.copy(), spec.keypoint_yaw
    keys[-1] += 3.5 * np.array([-np.sin(yaw[-1]), np.cos(yaw[-1])])
    wrong = dataclasses.replace(spec, keypoints=keys, keypoint_yaw=yaw + [0.0, np.pi],
                                route_id="wrong_side")
    assert detour_warning(plan_route(spec)) is None
    assert "planned 405 m for keypoints 33 m apart" in detour_warning(plan_route(wrong))
    write_routes(tmp_path / "r.xml", [spec, wrong])
    done = subprocess.run([sys.executable, "-m", "pipeline", "routes", "validate",
                           str(tmp_path / "r.xml")], capture_output=True, text=True, cwd=REPO)
    assert done.returncode == 0  # a warning, not an error: CARLA drives such routes too
    assert "warning: route wrong_side: planned 405 m" in done.stdout
