"""Route-set statistics, validation and drawing (the ``routes`` CLI's library side).

Statistics follow the paper's Tab. 1/2: number of routes, length, and the share of the
driven distance per high-level command (follow lane incl. lane changes, straight, left,
right) over the planned dense routes.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from networks.errors import RouteError
from networks.registry import town_net_path
from networks.routing.plan import DenseRoute, RoadOption, RouteSpec
from networks.routing.planner import plan_route
from networks.routing.road_graph import OFFROAD_M, road_graph
from pipeline.routes.leaderboard import BadRoute, RouteRecord, parse_route_xml, record_to_spec

SHARE_GROUPS = {  # Tab. 1 columns
    "follow lane": (RoadOption.LANEFOLLOW, RoadOption.CHANGELANELEFT, RoadOption.CHANGELANERIGHT),
    "straight": (RoadOption.STRAIGHT,),
    "left": (RoadOption.LEFT,),
    "right": (RoadOption.RIGHT,),
}

Nets = Mapping[str, str | os.PathLike[str]]


@dataclass(frozen=True, slots=True)
class RouteProblem:
    """Why one route of a file is bad."""

    route_id: str
    town: str
    line: int
    reason: str


@dataclass(frozen=True, slots=True)
class RouteStats:
    """count, lengths_m (N,) [m] and command shares [%] of the driven distance."""

    count: int
    lengths_m: np.ndarray
    shares_pct: Mapping[str, float]


def resolve_net(town: str, nets: Nets | None) -> str:
    """Net file of a town: the explicit map first, then the town registry."""
    if nets is not None and town in nets:
        return str(nets[town])
    return town_net_path(town)


def id_problems(path: str | os.PathLike[str]) -> list[RouteProblem]:
    """Route ids that cannot name files as they are (collection and evaluation name shards,
    records and pictures after them through :func:`networks.files.safe_file_stem`), and ids
    whose file names would clash on a case-insensitive file system."""
    from networks.files import safe_file_stem

    problems: list[RouteProblem] = []
    seen: dict[str, str] = {}
    for record in parse_route_xml(path)[0]:  # the routes that parse; plan_file names the rest
        stem = safe_file_stem(record.route_id)
        if stem != record.route_id:
            problems.append(RouteProblem(record.route_id, record.town, record.line,
                                         f"id is not a safe file name; files use {stem!r}"))
        other = seen.setdefault(stem.lower(), record.route_id)
        if other != record.route_id:
            problems.append(RouteProblem(record.route_id, record.town, record.line,
                                         f"id names the same files as route {other!r}"))
    return problems


def plan_file(path: str | os.PathLike[str], nets: Nets | None = None,
              max_snap_m: float = OFFROAD_M) -> tuple[list[DenseRoute], list[RouteProblem]]:
    """Plan every route of a file; returns the planned routes and the problems."""
    from networks.errors import NetworkError
    records, bad = parse_route_xml(path)
    planned: list[DenseRoute] = []
    problems = [RouteProblem(b.route_id, b.town, b.line, _reason(str(b.error), path, b))
                for b in bad]
    for record in records:
        try:
            planned.append(_plan_record(record, nets, max_snap_m))
        except (RouteError, NetworkError) as exc:
            reason = str(exc).removeprefix(f"route {record.route_id!r} ({record.town}): ")
            problems.append(RouteProblem(record.route_id, record.town, record.line, reason))
    problems.sort(key=lambda p: p.line)
    return planned, problems


def _reason(message: str, path: str | os.PathLike[str], bad: BadRoute) -> str:
    """A parse error's message without the file, line and route it names (the caller
    prints those)."""
    message = message.removeprefix(f"{path}:{bad.line}: ")
    return message.removeprefix(f"route {bad.route_id!r}: ")


def _plan_record(record: RouteRecord, nets: Nets | None, max_snap_m: float) -> DenseRoute:
    net = resolve_net(record.town, nets)
    graph = road_graph(net)
    spec = record_to_spec(record, graph.net_offset)
    return plan_route(spec, graph, max_snap_m=max_snap_m)


DETOUR_FACTOR = 3.0  # a planned route this many times its keypoints' straight path ...
DETOUR_MIN_M = 100.0  # ... and this much longer is likely a keypoint facing the wrong way


def detour_warning(route: DenseRoute) -> str | None:
    """A line when the planned route is far longer than its keypoints call for (a keypoint
    whose yaw points against the lane sends the planner round the block), else None."""
    keys = np.asarray(route.spec.keypoints, float)
    straight = float(np.sum(np.hypot(*np.diff(keys, axis=0).T))) if len(keys) > 1 else 0.0
    if route.length_m > DETOUR_FACTOR * straight + DETOUR_MIN_M:
        return (f"route {route.spec.route_id}: planned {route.length_m:.0f} m for keypoints "
                f"{straight:.0f} m apart: a keypoint may lie on or face the oncoming lane "
                "(the route loops round to match it)")
    return None


def route_stats(routes: Sequence[DenseRoute]) -> RouteStats:
    lengths = np.array([r.length_m for r in routes], dtype=np.float64)
    metres = dict.fromkeys(SHARE_GROUPS, 0.0)
    for route in routes:
        seg = np.diff(route.s_m)
        cmd = route.commands[:-1]
        for name, options in SHARE_GROUPS.items():
            metres[name] += float(seg[np.isin(cmd, [int(o) for o in options])].sum())
    total = sum(metres.values()) or 1.0
    return RouteStats(len(routes), lengths, {k: 100.0 * v / total for k, v in metres.items()})


def format_stats(name: str, stats: RouteStats, problems: int) -> str:
    if stats.count == 0:
        return f"{name}: 0 routes planned ({problems} failed)"
    lengths = stats.lengths_m
    shares = "  ".join(f"{k} {v:.1f}%" for k, v in stats.shares_pct.items())
    failed = f" ({problems} failed to plan)" if problems else ""
    return (f"{name}: {stats.count} routes{failed}, length min {lengths.min():.0f} m, "
            f"mean {lengths.mean():.0f} m, max {lengths.max():.0f} m, "
            f"total {lengths.sum() / 1000:.2f} km\n  {shares}")


LEGEND_ROUTES = 30  # routes named in a panel's legend


def draw_routes(routes: Sequence[DenseRoute], nets: Nets | None, out: str | os.PathLike[str],
                title: str = "") -> None:
    """One panel per town: drivable lanes in grey, each route coloured, start o, end x,
    and a legend naming each route's colour (the first LEGEND_ROUTES of a town)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from networks.render import save_figure

    towns = sorted({r.spec.town for r in routes})
    if not towns:
        raise RouteError("no planned routes to draw")
    fig, axes = plt.subplots(1, len(towns), figsize=(8 * len(towns), 8), squeeze=False)
    cmap = plt.get_cmap("tab20")
    for ax, town in zip(axes[0], towns, strict=True):
        graph = road_graph(resolve_net(town, nets))
        segs = np.stack([graph.segment_starts, graph.segment_ends], axis=1)
        ax.add_collection(LineCollection(list(segs), colors="0.75", linewidths=0.6))
        mine = [r for r in routes if r.spec.town == town]
        for i, route in enumerate(mine):
            colour = cmap(i % 20)
            label = route.spec.route_id if i < LEGEND_ROUTES else None
            ax.plot(route.points[:, 0], route.points[:, 1], color=colour, lw=1.6, alpha=0.85,
                    label=label)
            ax.plot(*route.points[0], "o", color=colour, ms=5)
            ax.plot(*route.points[-1], "x", color=colour, ms=7, mew=2)
        ax.plot([], [], "o", color="0.3", ms=5, label="start")
        ax.plot([], [], "x", color="0.3", ms=7, mew=2, label="end")
        more = len(mine) - LEGEND_ROUTES
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                  title=f"+{more} more (colours repeat every 20)" if more > 0 else None,
                  title_fontsize=7)
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_title(f"{town}: {len(mine)} routes {title}".strip())
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    fig.tight_layout()
    save_figure(fig, Path(out), 110)


def specs_of(routes: Sequence[DenseRoute]) -> list[RouteSpec]:
    return [r.spec for r in routes]
