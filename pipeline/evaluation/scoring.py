"""Leaderboard scores as pure functions over tables of penalties.

Per route: RC (route completion, reduced by the share driven outside lanes), IS (product of
one penalty factor per infraction), DS = RC * IS. Globally: each the mean over routes (so the
global DS is not global RC * global IS); infractions per km pooled over the km driven. Over
several simulation seeds: mean and standard deviation of the per-seed figures, as the paper's
Tab. 5. All scores in percent. No file I/O here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from pipeline.evaluation.criteria import InfractionKind

K = InfractionKind

# Leaderboard 1.0 PENALTY_VALUE_DICT: the IS factor of one event of each kind.
PENALTIES: Mapping[InfractionKind, float] = MappingProxyType({
    K.COLLISION_PEDESTRIAN: 0.50, K.COLLISION_VEHICLE: 0.60, K.COLLISION_STATIC: 0.65,
    K.RED_LIGHT: 0.70, K.STOP_SIGN: 0.80,
})
# Leaderboard 2.x additive variant: IS = 1 / (1 + sum of weights of all events).
LB2_WEIGHTS: Mapping[InfractionKind, float] = MappingProxyType({
    K.COLLISION_PEDESTRIAN: 1.0, K.COLLISION_VEHICLE: 0.7, K.COLLISION_STATIC: 0.6,
    K.RED_LIGHT: 0.4, K.STOP_SIGN: 0.25,
})
# The per-km columns of the paper's Tab. 5, in its order, with the table's header.
RATE_COLUMNS: tuple[tuple[InfractionKind, str], ...] = (
    (K.ROUTE_DEVIATION, "route deviation"), (K.AGENT_BLOCKED, "agent blocked"),
    (K.ROUTE_TIMEOUT, "route timeout"), (K.OUTSIDE_LANES, "off-road driving"),
    (K.COLLISION_PEDESTRIAN, "coll. pedestrians"), (K.COLLISION_VEHICLE, "coll. vehicles"),
    (K.COLLISION_STATIC, "coll. static"), (K.RED_LIGHT, "red light"), (K.STOP_SIGN, "stop sign"),
)
SCORE_NAMES = ("driving_score", "route_completion", "infraction_score",
               "lb2_infraction_score", "lb2_driving_score")


@dataclass(frozen=True, slots=True)
class RouteTally:
    """What scoring needs of one driven route: length_m [m]; progress_pct [%] completion
    before the outside-lanes reduction; outside_share [0, 1] of the route length driven
    outside lanes; counts of events per kind."""

    route_id: str
    seed: int
    length_m: float
    progress_pct: float
    outside_share: float = 0.0
    counts: Mapping[InfractionKind, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.length_m <= 0.0:
            raise ValueError(f"route {self.route_id}: length {self.length_m} m must be positive")
        if not 0.0 <= self.progress_pct <= 100.0 or not 0.0 <= self.outside_share <= 1.0:
            raise ValueError(f"route {self.route_id}: progress {self.progress_pct} % or "
                             f"outside share {self.outside_share} out of range")


@dataclass(frozen=True, slots=True)
class RouteScore:
    """Scores of one route [%]."""

    route_completion: float
    infraction_score: float
    driving_score: float
    lb2_infraction_score: float
    lb2_driving_score: float


def infraction_score(counts: Mapping[InfractionKind, int],
                     penalties: Mapping[InfractionKind, float] = PENALTIES) -> float:
    """Leaderboard 1.0 IS in [0, 1]: the product of penalty ** count over penalised kinds."""
    return math.prod(penalties[k] ** n for k, n in counts.items() if k in penalties)


def lb2_infraction_score(counts: Mapping[InfractionKind, int],
                         weights: Mapping[InfractionKind, float] = LB2_WEIGHTS) -> float:
    """Leaderboard 2.x additive IS in (0, 1]: 1 / (1 + sum of weight * count)."""
    return 1.0 / (1.0 + sum(weights[k] * n for k, n in counts.items() if k in weights))


def route_completion(progress_pct: float, outside_share: float) -> float:
    """RC [%]: the completed share, minus the share of the route driven outside lanes
    (Leaderboard 1.0 multiplies RC by 1 - outside percentage / 100)."""
    return progress_pct * (1.0 - outside_share)


def score_route(tally: RouteTally) -> RouteScore:
    """RC, IS, DS = RC * IS and the LB 2.x pair of one route, in %."""
    rc = route_completion(tally.progress_pct, tally.outside_share)
    is1 = infraction_score(tally.counts)
    is2 = lb2_infraction_score(tally.counts)
    return RouteScore(rc, 100.0 * is1, rc * is1, 100.0 * is2, rc * is2)


def km_driven(tallies: Sequence[RouteTally]) -> float:
    """Kilometres driven: sum over routes of RC / 100 * route length / 1000. (The 2021 bundled
    leaderboard code forgot the / 100 and so under-reported per-km rates a hundredfold.)"""
    return sum(score_route(t).route_completion / 100.0 * t.length_m for t in tallies) / 1000.0


def per_km_rates(tallies: Sequence[RouteTally]) -> dict[str, float]:
    """Events per km driven, pooled over routes, for every Tab. 5 column; NaN when no
    distance was driven."""
    km = km_driven(tallies)
    rates = {}
    for kind, _ in RATE_COLUMNS:
        events = sum(t.counts.get(kind, 0) for t in tallies)
        rates[kind.value] = events / km if km > 0.0 else math.nan
    return rates


def summarize(tallies: Sequence[RouteTally]) -> dict[str, float]:
    """Global scores of one set of routes: each score the mean over routes [%], the per-km
    rates, km driven and total event counts."""
    if not tallies:
        raise ValueError("no routes to score")
    scores = [score_route(t) for t in tallies]
    out = {name: float(np.mean([getattr(s, name) for s in scores])) for name in SCORE_NAMES}
    out["km_driven"] = km_driven(tallies)
    out["routes"] = float(len(tallies))
    for kind, rate in per_km_rates(tallies).items():
        out[f"{kind}_per_km"] = rate
    for kind in InfractionKind:
        out[f"{kind.value}_count"] = float(sum(t.counts.get(kind, 0) for t in tallies))
    return out


def summarize_seeds(tallies: Sequence[RouteTally]) -> dict[str, Any]:
    """Per-seed global figures, and their mean and standard deviation (numpy's, ddof = 0)
    over seeds: ``{"seeds": [...], "per_seed": {seed: {...}}, "mean": {...}, "std": {...}}``."""
    seeds = sorted({t.seed for t in tallies})
    per_seed = {s: summarize([t for t in tallies if t.seed == s]) for s in seeds}
    keys = list(per_seed[seeds[0]])
    mean = {k: float(np.mean([per_seed[s][k] for s in seeds])) for k in keys}
    std = {k: float(np.std([per_seed[s][k] for s in seeds])) for k in keys}
    return {"seeds": seeds, "per_seed": per_seed, "mean": mean, "std": std}


def format_table(summary: Mapping[str, Any], label: str = "agent") -> str:
    """The paper's Tab. 5 row (DS, RC, route failures and off-road per km, IS, infractions
    per km) as 'mean +- std' over seeds, plus the LB 2.x IS, as fixed-width text."""
    mean, std = summary["mean"], summary["std"]
    columns = [("DS %", "driving_score"), ("RC %", "route_completion")]
    columns += [(title, f"{kind.value}_per_km") for kind, title in RATE_COLUMNS[:4]]
    columns += [("IS %", "infraction_score")]
    columns += [(title, f"{kind.value}_per_km") for kind, title in RATE_COLUMNS[4:]]
    columns += [("LB2 IS %", "lb2_infraction_score")]
    cells = [f"{mean[key]:.1f}+-{std[key]:.1f}" for _, key in columns]
    widths = [max(len(title), len(cell)) for (title, _), cell in zip(columns, cells, strict=True)]
    head = " | ".join(t.rjust(w) for (t, _), w in zip(columns, widths, strict=True))
    row = " | ".join(c.rjust(w) for c, w in zip(cells, widths, strict=True))
    lw = max(len(label), len("set"))
    return (f"{'set'.ljust(lw)} | {head}\n{'-' * (lw + 3 + len(head))}\n"
            f"{label.ljust(lw)} | {row}\n(rates: events per km driven; "
            f"{len(summary['seeds'])} seed(s); mean +- std over seeds)")
