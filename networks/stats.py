"""Summary figures of a town (``python -m networks list``) and its car connectivity."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from networks.geometry import JunctionKind
from networks.geometry_build import _RawNet, read_net
from networks.graph import component_labels
from networks.registry import load_geometry, town_files


@dataclass(frozen=True, slots=True)
class TownStats:
    """road_km: centreline length of car roads (a two-way road counts once) [km];
    lanes: car lanes outside junctions; junctions: count per kind; strongly_connected:
    fraction of car edges inside the largest strongly connected component."""

    name: str
    source: str
    road_km: float
    lanes: int
    junctions: dict[JunctionKind, int]
    crossings: int
    sidewalks: int
    buildings: int
    props: int
    strongly_connected: float


def _car_edges(net: _RawNet) -> dict[str, float]:
    """Normal edges with a car lane -> their length [m]."""
    out: dict[str, float] = {}
    for lane in net.lanes.values():
        if lane.function in ("", "normal") and lane.car_lane:
            out[lane.edge_id] = max(out.get(lane.edge_id, 0.0), lane.length_m)
    return out


def road_km(net: _RawNet) -> float:
    """Centreline road length [km]; of a pair of opposite edges only one is counted."""
    edges = _car_edges(net)
    ends = {net.edge_ends[e]: e for e in edges if e in net.edge_ends}
    total = 0.0
    for eid, length in edges.items():
        frm, to = net.edge_ends.get(eid, ("", ""))
        twin = ends.get((to, frm))
        if twin is None or eid < twin:
            total += length
    return total / 1000.0


def largest_scc_fraction(net: _RawNet) -> float:
    """Fraction of car edges in the largest strongly connected component (Kosaraju)."""
    edges = sorted(_car_edges(net))
    succ: dict[str, set[str]] = {e: set() for e in edges}
    for c in net.connections:
        a, b = c["from"], c["to"]
        if a in succ and b in succ:
            succ[a].add(b)
    comp = component_labels(succ)
    sizes = Counter(comp.values())
    return max(sizes.values()) / len(edges) if edges else 0.0


def town_stats(name: str) -> TownStats:
    """Figures of one town (builds it if needed)."""
    files = town_files(name)
    net = read_net(files.net_path)
    geometry = load_geometry(name)
    kinds = Counter(j.kind for j in geometry.junctions)
    return TownStats(
        name=name,
        source=files.source,
        road_km=road_km(net),
        lanes=sum(not lane.internal for lane in geometry.lanes),
        junctions={k: kinds.get(k, 0) for k in JunctionKind},
        crossings=len(geometry.crossings),
        sidewalks=len(geometry.sidewalks),
        buildings=len(geometry.buildings),
        props=len(geometry.props),
        strongly_connected=largest_scc_fraction(net),
    )
