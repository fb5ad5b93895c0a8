"""Leaderboard arithmetic on hand-computed cases."""

from __future__ import annotations

import math

import pytest

from pipeline.evaluation.criteria import InfractionKind as K
from pipeline.evaluation.scoring import (
    RouteTally,
    format_table,
    infraction_score,
    km_driven,
    off_lane_factor,
    per_km_rates,
    score_route,
    summarize,
    summarize_seeds,
)


def test_infraction_score_is_the_product_of_one_penalty_per_event():
    assert infraction_score({}) == 1.0
    # two vehicle collisions and a red light: 0.6 * 0.6 * 0.7
    assert infraction_score({K.COLLISION_VEHICLE: 2, K.RED_LIGHT: 1}) == pytest.approx(0.252)
    # route failures and off-road carry no IS penalty
    assert infraction_score({K.ROUTE_TIMEOUT: 1, K.OUTSIDE_LANES: 1}) == 1.0
    assert infraction_score({K.COLLISION_PEDESTRIAN: 1, K.COLLISION_STATIC: 1,
                             K.STOP_SIGN: 1}) == pytest.approx(0.5 * 0.65 * 0.8)


def test_off_lane_lowers_is_by_the_share_of_the_completed_distance():
    # Leaderboard 1.0 (statistics_manager + OutsideRouteLanesTest): 42.9 % of a 768 m route
    # done, 243 m of that progress outside the route's lanes, one red light. p = 243 m of
    # the 329.5 m completed = 73.75 %, so IS = 0.7 * 0.2625 and RC stays 42.9.
    tally = RouteTally("a", 0, 768.0, progress_pct=42.9, outside_m=243.0,
                       counts={K.RED_LIGHT: 1})
    s = score_route(tally)
    assert off_lane_factor(243.0, 0.429 * 768.0) == pytest.approx(0.2625, abs=1e-4)
    assert s.route_completion == pytest.approx(42.9)
    assert s.infraction_score == pytest.approx(18.372, abs=1e-3)  # 0.7 * (1 - 243 / 329.47)
    assert s.driving_score == pytest.approx(7.88, abs=0.01)  # the old rule gave 20.52


def test_full_route_with_off_lane_static_collisions_and_a_stop_sign():
    # 100 % progress, 25.09 % of it off-lane, 3 static collisions, 1 stop sign:
    # IS = 0.65^3 * 0.8 * (1 - 0.2509) = 0.164577 (the old rule: RC 74.911, IS 21.970)
    tally = RouteTally("b", 0, 1000.0, progress_pct=100.0, outside_m=250.9,
                       counts={K.COLLISION_STATIC: 3, K.STOP_SIGN: 1})
    s = score_route(tally)
    assert s.route_completion == 100.0
    assert s.infraction_score == pytest.approx(16.458, abs=1e-3)
    assert s.driving_score == pytest.approx(16.458, abs=1e-3)


def test_a_failed_run_counts_as_zero():
    # three routes, the worker died on one: (100 + 100 + 0) / 3, not 100 from the other two
    ok = [RouteTally(r, 0, 300.0, 100.0) for r in ("a", "b")]
    died = RouteTally("c", 0, 0.0, 0.0, failure="failed_worker_died")
    g = summarize([*ok, died])
    assert g["driving_score"] == pytest.approx(200.0 / 3.0)
    assert g["route_completion"] == pytest.approx(200.0 / 3.0)
    assert g["infraction_score"] == 100.0  # nothing was recorded against it
    assert g["failed_runs"] == 1.0
    assert g["km_driven"] == pytest.approx(0.6)
    with pytest.raises(ValueError, match="failed run"):
        RouteTally("d", 0, 100.0, 50.0, failure="failed_agent")


def test_an_agent_that_crashed_mid_drive_keeps_what_it_had():
    """Leaderboard 1.0 scores an "Agent crashed" route from its criteria so far: 60 %
    progress and one vehicle collision give DS 36, and the run still counts as failed."""
    ok = RouteTally("a", 0, 300.0, 100.0)
    crashed = RouteTally("b", 0, 300.0, 60.0, counts={K.COLLISION_VEHICLE: 1},
                         failure="failed_agent", drove=True)
    assert score_route(crashed).driving_score == pytest.approx(36.0)
    g = summarize([ok, crashed])
    assert g["driving_score"] == pytest.approx(68.0)
    assert g["route_completion"] == pytest.approx(80.0)
    assert g["failed_runs"] == 1.0
    assert g["km_driven"] == pytest.approx(0.48)


def test_global_scores_are_means_over_routes_not_products_of_means():
    a = RouteTally("a", 0, 400.0, 100.0, counts={K.RED_LIGHT: 1})  # DS 70
    b = RouteTally("b", 0, 600.0, 50.0)  # DS 50
    g = summarize([a, b])
    assert g["driving_score"] == pytest.approx(60.0)
    assert g["route_completion"] == pytest.approx(75.0)
    assert g["infraction_score"] == pytest.approx(85.0)
    assert g["driving_score"] != pytest.approx(g["route_completion"] * g["infraction_score"] / 100)


def test_per_km_rates_are_pooled_over_the_km_driven():
    a = RouteTally("a", 0, 400.0, 100.0, counts={K.RED_LIGHT: 1, K.COLLISION_VEHICLE: 2})
    b = RouteTally("b", 0, 600.0, 50.0, counts={K.AGENT_BLOCKED: 1})
    assert km_driven([a, b]) == pytest.approx(0.7)  # 0.4 km + 0.5 * 0.6 km
    # off-lane driving does not shorten the km driven
    off = RouteTally("a", 0, 400.0, 100.0, outside_m=100.0)
    assert km_driven([off]) == pytest.approx(0.4)
    rates = per_km_rates([a, b])
    assert rates["red_light"] == pytest.approx(1 / 0.7)
    assert rates["collision_vehicle"] == pytest.approx(2 / 0.7)
    assert rates["agent_blocked"] == pytest.approx(1 / 0.7)
    assert rates["stop_sign"] == 0.0
    assert math.isnan(per_km_rates([RouteTally("c", 0, 100.0, 0.0)])["red_light"])


def test_mean_and_std_over_seeds():
    tallies = [RouteTally("a", 0, 100.0, 100.0), RouteTally("b", 0, 100.0, 50.0),  # DS 75
               RouteTally("a", 1, 100.0, 100.0, counts={K.COLLISION_PEDESTRIAN: 1}),  # 50
               RouteTally("b", 1, 100.0, 50.0)]  # seed 1 DS = (50 + 50) / 2 = 50
    s = summarize_seeds(tallies)
    assert s["seeds"] == [0, 1]
    assert s["per_seed"][0]["driving_score"] == pytest.approx(75.0)
    assert s["per_seed"][1]["driving_score"] == pytest.approx(50.0)
    assert s["mean"]["driving_score"] == pytest.approx(62.5)
    assert s["std"]["driving_score"] == pytest.approx(12.5)
    table = format_table(s, "expert")
    assert "62.5+-12.5" in table and "DS %" in table and "red light" in table


def test_invalid_tallies_are_rejected():
    with pytest.raises(ValueError, match="length"):
        RouteTally("a", 0, 0.0, 10.0)
    with pytest.raises(ValueError, match="progress"):
        RouteTally("a", 0, 10.0, 120.0)
    with pytest.raises(ValueError, match="no routes"):
        summarize([])
