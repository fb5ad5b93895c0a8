"""Leaderboard 1.0 scores as pure functions over tables of penalties.

Per route (``statistics_manager.py`` of the Leaderboard 1.0 branch): RC is the route
progress [%]; IS is the product of one penalty factor per infraction, times
(1 - p / 100) where p is the off-lane distance as a percentage of the route distance
*completed* (scenario_runner's OutsideRouteLanesTest); DS = RC * IS. RC is not reduced by
off-lane driving. A run that failed before it drove (worker died, agent that could not be
set up, route that failed to plan) counts as RC 0 and DS 0, with IS 100 (no infraction
was recorded); one whose agent raised mid-drive is scored with what it had by then, as
the Leaderboard's evaluator scores an "Agent crashed" route. Both count as failed runs.

Globally: each score the mean over ALL route runs, failed ones included (so the global DS
is not global RC * global IS). Infractions per km are pooled: all events / all km driven,
km driven = sum over routes of progress x route length (as Leaderboard 2.x; Leaderboard 1.0
sums per-route rates instead). Over several simulation seeds: mean and standard deviation
of the per-seed figures, as the paper's Tab. 5. All scores in percent. No file I/O here.

Leaderboard 2.x multiplies IS by the same five factors and the same off-lane factor, plus
scenario timeout (0.7), yield to emergency vehicle (0.7) and a minimum-speed factor; none
of those three is measured here, so on what we measure its IS is the Leaderboard 1.0 IS and
no separate LB 2.x figure is reported.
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
# The per-km columns of the paper's Tab. 5, in its order, with the table's header (short,
# so that the table fits a terminal: the paper's "route deviation", "agent blocked", ...).
RATE_COLUMNS: tuple[tuple[InfractionKind, str], ...] = (
    (K.ROUTE_DEVIATION, "deviation"), (K.AGENT_BLOCKED, "blocked"),
    (K.ROUTE_TIMEOUT, "timeout"), (K.OUTSIDE_LANES, "off-road"),
    (K.COLLISION_PEDESTRIAN, "coll. ped."), (K.COLLISION_VEHICLE, "coll. veh."),
    (K.COLLISION_STATIC, "coll. stat."), (K.RED_LIGHT, "red light"), (K.STOP_SIGN, "stop sign"),
)
SCORE_NAMES = ("driving_score", "route_completion", "infraction_score")
PER_KM_DEFINITION = ("pooled: all events / all km driven, km = sum of route progress x route "
                     "length (Leaderboard 2.x); Leaderboard 1.0 sums per-route rates instead")


@dataclass(frozen=True, slots=True)
class RouteTally:
    """What scoring needs of one route run: length_m [m] of the planned route;
    progress_pct [%] route progress; outside_m [m] of route progress made outside the
    route's lanes; counts of events per kind. ``failure`` names why a run failed (its
    status, e.g. "failed_worker_died"). A failed run with no drive has no progress or
    events and scores RC 0, DS 0, and its length may be unknown (0); one whose agent
    crashed mid-drive (``drove``) keeps what it had by then."""

    route_id: str
    seed: int
    length_m: float
    progress_pct: float
    outside_m: float = 0.0
    counts: Mapping[InfractionKind, int] = field(default_factory=dict)
    failure: str | None = None
    drove: bool = False  # whether a failed run drove before it failed

    def __post_init__(self) -> None:
        if self.failure is not None and not self.drove:
            if self.progress_pct != 0.0 or self.outside_m != 0.0 or self.counts:
                raise ValueError(f"route {self.route_id}: a failed run has no progress or events")
            return
        if self.length_m <= 0.0:
            raise ValueError(f"route {self.route_id}: length {self.length_m} m must be positive")
        if not 0.0 <= self.progress_pct <= 100.0 or self.outside_m < 0.0:
            raise ValueError(f"route {self.route_id}: progress {self.progress_pct} % or "
                             f"off-lane distance {self.outside_m} m out of range")

    @property
    def completed_m(self) -> float:
        """Route distance completed [m]."""
        return self.progress_pct / 100.0 * self.length_m


@dataclass(frozen=True, slots=True)
class RouteScore:
    """Scores of one route [%]."""

    route_completion: float
    infraction_score: float
    driving_score: float


def infraction_score(counts: Mapping[InfractionKind, int],
                     penalties: Mapping[InfractionKind, float] = PENALTIES) -> float:
    """Product of penalty ** count over penalised kinds, in [0, 1] (off-lane not included)."""
    return math.prod(penalties[k] ** n for k, n in counts.items() if k in penalties)


def off_lane_factor(outside_m: float, completed_m: float) -> float:
    """Leaderboard 1.0's IS factor for off-lane driving: 1 - p / 100, p the off-lane metres
    as a percentage of the completed route distance (1 when nothing was completed)."""
    if outside_m <= 0.0 or completed_m <= 0.0:
        return 1.0
    return max(0.0, 1.0 - outside_m / completed_m)


def score_route(tally: RouteTally) -> RouteScore:
    """RC, IS and DS = RC * IS of one route run, in %."""
    rc = tally.progress_pct
    is1 = infraction_score(tally.counts) * off_lane_factor(tally.outside_m, tally.completed_m)
    return RouteScore(rc, 100.0 * is1, max(rc * is1, 0.0))


def km_driven(tallies: Sequence[RouteTally]) -> float:
    """Kilometres driven: sum over routes of progress / 100 * route length / 1000, not
    reduced by off-lane driving. (The 2021 bundled leaderboard code forgot the / 100 and so
    under-reported per-km rates a hundredfold.)"""
    return sum(t.completed_m for t in tallies) / 1000.0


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
    """Global scores of one set of route runs: each score the mean over all of them, failed
    runs included [%], the per-km rates, km driven, total event counts and how many runs
    failed."""
    if not tallies:
        raise ValueError("no routes to score")
    scores = [score_route(t) for t in tallies]
    out = {name: float(np.mean([getattr(s, name) for s in scores])) for name in SCORE_NAMES}
    out["km_driven"] = km_driven(tallies)
    out["routes"] = float(len(tallies))
    out["failed_runs"] = float(sum(t.failure is not None for t in tallies))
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
    per km) as 'mean +- std' over seeds, and the failed runs, as fixed-width text."""
    mean, std = summary["mean"], summary["std"]
    columns = [("DS %", "driving_score"), ("RC %", "route_completion")]
    columns += [(title, f"{kind.value}_per_km") for kind, title in RATE_COLUMNS[:4]]
    columns += [("IS %", "infraction_score")]
    columns += [(title, f"{kind.value}_per_km") for kind, title in RATE_COLUMNS[4:]]
    cells = [f"{mean[key]:.1f}+-{std[key]:.1f}" for _, key in columns]
    columns += [("failed", "failed_runs")]
    cells += [f"{sum(s['failed_runs'] for s in summary['per_seed'].values()):.0f}"]
    widths = [max(len(title), len(cell)) for (title, _), cell in zip(columns, cells, strict=True)]
    head = " | ".join(t.rjust(w) for (t, _), w in zip(columns, widths, strict=True))
    row = " | ".join(c.rjust(w) for c, w in zip(cells, widths, strict=True))
    lw = max(len(label), len("set"))
    return (f"{'set'.ljust(lw)} | {head}\n{'-' * (lw + 3 + len(head))}\n"
            f"{label.ljust(lw)} | {row}\n(rates: events per km driven, pooled; "
            f"{len(summary['seeds'])} seed(s); mean +- std over seeds; failed: runs that did "
            f"not drive, each counted as DS 0, RC 0, and runs whose agent crashed mid-drive "
            f"or after it, scored on what they drove)")
