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
    lb2_infraction_score,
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


def test_lb2_score_is_additive():
    # 1 / (1 + 0.7 * 2 + 0.4) = 1 / 2.8
    assert lb2_infraction_score({K.COLLISION_VEHICLE: 2, K.RED_LIGHT: 1}) == pytest.approx(1 / 2.8)
    assert lb2_infraction_score({K.COLLISION_PEDESTRIAN: 1}) == pytest.approx(0.5)


def test_route_ds_is_rc_times_is_with_rc_reduced_by_the_outside_share():
    tally = RouteTally("a", 0, 500.0, progress_pct=80.0, outside_share=0.1,
                       counts={K.COLLISION_VEHICLE: 1})
    s = score_route(tally)
    assert s.route_completion == pytest.approx(72.0)  # 80 * (1 - 0.1)
    assert s.infraction_score == pytest.approx(60.0)
    assert s.driving_score == pytest.approx(43.2)  # 72 * 0.6
    assert s.lb2_infraction_score == pytest.approx(100 / 1.7)
    assert s.lb2_driving_score == pytest.approx(72 / 1.7)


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
