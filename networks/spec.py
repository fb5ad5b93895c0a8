"""Town spec: a compact YAML description of a town, expanded into nodes and roads.

A spec has these top-level keys (all but ``name`` optional)::

    name: Town05
    seed: 5                      # furniture (buildings, props) randomness
    defaults: {lanes: 2, speed_kmh: 40, sidewalk_m: 2.5, lane_width_m: 3.3}
    nodes: {a: [x, y], b: [x, y, traffic_light]}       # id: [x, y, type?]
    grids: [{prefix: g, xs: [..], ys: [..], type: traffic_light, omit: [[i, j]],
             skip: [[i, j, i2, j2]], <road options>}]
    rings: [{prefix: r, centre: [x, y], radii: [rx, ry], points: 12,
             squareness: 4, oneway: ccw|cw|no, <road options>}]
    roundabouts: [{id: rb, centre: [x, y], radius: 22, arms: [node, ..], <road options>}]
    roads: [{path: [a, b, c], oneway: false, curve_m: 0, <road options>}]
    junctions: {traffic_light: [ids], allway_stop: [..], priority_stop: [..], priority: [..]}
    furniture: {building_height_m: [8, 30], building_depth_m: [10, 18], frontage_m: [12, 28],
                setback_m: 5, building_gap_m: [2, 8],
                parked_cars_per_km: 20, trees_per_km: 30, pole_spacing_m: 35}

Road options: ``lanes`` (per direction), ``speed_kmh``, ``sidewalk_m`` (0: none, and no
pedestrians), ``lane_width_m``. Two-way unless ``oneway``. Node ids use letters, digits
and ``_``. Grid node ids are ``{prefix}{i}_{j}`` (i along xs, j along ys); ring node ids
``{prefix}{k}``; roundabout ring nodes ``{id}{k}``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from networks.errors import SpecError
from networks.files import load_yaml

JUNCTION_TYPES = ("traffic_light", "allway_stop", "priority_stop", "priority",
                  "right_before_left")
ROAD_OPTIONS = ("lanes", "speed_kmh", "sidewalk_m", "lane_width_m")
RING_ARC_POINTS = 6  # intermediate shape points per ring / roundabout edge
CURVE_POINTS = 15  # intermediate shape points of a bent road (curve_m)
_NODE_ID = re.compile(r"^[A-Za-z0-9_]+$")
_TOP_KEYS = {"name", "seed", "defaults", "nodes", "grids", "rings", "roundabouts", "roads",
             "junctions", "furniture", "description"}


@dataclass(frozen=True, slots=True)
class RoadStyle:
    """Cross-section of a road: lanes per direction, limit [km/h], sidewalk and lane widths [m]."""

    lanes: int = 1
    speed_kmh: float = 40.0
    sidewalk_m: float = 2.0
    lane_width_m: float = 3.3

    def __post_init__(self) -> None:
        if not 1 <= self.lanes <= 6:
            raise SpecError(f"lanes must be 1..6, got {self.lanes}")
        if not 5.0 <= self.speed_kmh <= 130.0:
            raise SpecError(f"speed_kmh must be 5..130, got {self.speed_kmh}")
        if not (self.sidewalk_m == 0.0 or 1.0 <= self.sidewalk_m <= 6.0):
            raise SpecError(f"sidewalk_m must be 0 or 1..6, got {self.sidewalk_m}")
        if not 2.5 <= self.lane_width_m <= 4.5:
            raise SpecError(f"lane_width_m must be 2.5..4.5, got {self.lane_width_m}")


@dataclass(frozen=True, slots=True)
class NodeSpec:
    """A junction position [m] in the world frame and its SUMO type (None: netconvert's)."""

    id: str
    x: float
    y: float
    type: str | None = None


@dataclass(frozen=True, slots=True)
class RoadSpec:
    """One directed SUMO edge; ``shape`` (K, 2) [m] inner points between the end nodes."""

    src: str
    dst: str
    style: RoadStyle
    shape: tuple[tuple[float, float], ...] = ()

    @property
    def edge_id(self) -> str:
        return f"{self.src}-{self.dst}"


# ours: what the furniture's numbers may be (a building 1e9 m tall or a billion parked
# cars per km would only exhaust the memory)
FURNITURE_BOUNDS = {"building_height_m": (1.0, 500.0), "building_depth_m": (1.0, 500.0),
                    "frontage_m": (1.0, 500.0), "setback_m": (0.0, 100.0),
                    "building_gap_m": (0.0, 500.0), "parked_cars_per_km": (0.0, 200.0),
                    "trees_per_km": (0.0, 500.0), "pole_spacing_m": (1.0, 10000.0)}
MAX_COORDINATE_M = 20000.0  # ours: nodes within 20 km of the origin (CARLA's towns: < 1 km)


@dataclass(frozen=True, slots=True)
class Furniture:
    """How buildings and props are generated (ranges are [low, high] uniform draws)."""

    building_height_m: tuple[float, float] = (8.0, 25.0)
    building_depth_m: tuple[float, float] = (10.0, 18.0)
    frontage_m: tuple[float, float] = (12.0, 28.0)
    setback_m: float = 5.0
    building_gap_m: tuple[float, float] = (2.0, 8.0)
    parked_cars_per_km: float = 15.0
    trees_per_km: float = 25.0
    pole_spacing_m: float = 35.0

    def __post_init__(self) -> None:
        for name, (low, high) in FURNITURE_BOUNDS.items():
            value = getattr(self, name)
            for v in value if isinstance(value, tuple) else (value,):
                if isinstance(v, bool) or not isinstance(v, int | float) or not low <= v <= high:
                    raise SpecError(f"furniture {name}: {value!r} must be numbers in "
                                    f"{low:g}..{high:g}")
            if isinstance(value, tuple) and (len(value) != 2 or value[0] > value[1]):
                raise SpecError(f"furniture {name}: {value!r} must be [low, high]")


@dataclass(frozen=True, slots=True)
class TownSpec:
    """A whole expanded town spec."""

    name: str
    seed: int
    nodes: dict[str, NodeSpec]
    roads: tuple[RoadSpec, ...]
    furniture: Furniture


def _style(base: RoadStyle, raw: dict[str, Any], where: str) -> RoadStyle:
    opts = {k: raw[k] for k in ROAD_OPTIONS if k in raw}
    try:
        return replace(base, **opts)
    except TypeError as exc:
        raise SpecError(f"{where}: {exc}") from None


def _xy(value: Any, where: str) -> tuple[float, float]:
    if not (isinstance(value, list | tuple) and len(value) == 2):
        raise SpecError(f"{where}: expected [x, y], got {value!r}")
    return float(value[0]), float(value[1])


class _Builder:
    """Accumulates nodes and directed roads while the spec sections are expanded."""

    def __init__(self, defaults: RoadStyle) -> None:
        self.defaults = defaults
        self.nodes: dict[str, NodeSpec] = {}
        self.roads: dict[str, RoadSpec] = {}

    def node(self, nid: str, x: float, y: float, jtype: str | None = None) -> None:
        if not _NODE_ID.match(nid):
            raise SpecError(f"bad node id {nid!r}: use letters, digits and '_'")
        if nid in self.nodes:
            raise SpecError(f"node {nid!r} defined twice")
        if jtype is not None and jtype not in JUNCTION_TYPES:
            raise SpecError(f"node {nid!r}: unknown junction type {jtype!r}")
        if not (abs(x) <= MAX_COORDINATE_M and abs(y) <= MAX_COORDINATE_M):  # nan too
            raise SpecError(f"node {nid!r} at ({x:g}, {y:g}): coordinates must lie within "
                            f"{MAX_COORDINATE_M:g} m of the origin")
        self.nodes[nid] = NodeSpec(nid, x, y, jtype)

    def road(self, src: str, dst: str, style: RoadStyle, shape: list[tuple[float, float]],
             oneway: bool) -> None:
        for nid in (src, dst):
            if nid not in self.nodes:
                raise SpecError(f"road {src}->{dst}: unknown node {nid!r}")
        if src == dst:
            raise SpecError(f"road {src}->{dst}: a road needs two different nodes")
        pairs = [(src, dst, shape)] + ([] if oneway else [(dst, src, shape[::-1])])
        for a, b, pts in pairs:
            road = RoadSpec(a, b, style, tuple(pts))
            if road.edge_id in self.roads:
                raise SpecError(f"road {a}->{b} defined twice")
            self.roads[road.edge_id] = road

    def position(self, nid: str) -> tuple[float, float]:
        if nid not in self.nodes:
            raise SpecError(f"unknown node {nid!r}")
        n = self.nodes[nid]
        return n.x, n.y


def _expand_nodes(b: _Builder, raw: dict[str, Any]) -> None:
    for nid, value in (raw or {}).items():
        if not (isinstance(value, list) and len(value) in (2, 3)):
            raise SpecError(f"node {nid!r}: expected [x, y] or [x, y, type]")
        b.node(str(nid), float(value[0]), float(value[1]), value[2] if len(value) == 3 else None)


def _expand_grid(b: _Builder, raw: dict[str, Any]) -> None:
    """Nodes at every (x, y) except ``omit`` [[i, j]]; roads between grid neighbours except
    the ``skip`` pairs [[i, j, i2, j2]]."""
    prefix, xs, ys = raw.get("prefix", "g"), raw.get("xs"), raw.get("ys")
    if not (isinstance(xs, list) and isinstance(ys, list) and len(xs) >= 2 and len(ys) >= 2):
        raise SpecError(f"grid {prefix!r}: xs and ys need at least two values each")
    style = _style(b.defaults, raw, f"grid {prefix}")
    omit = {tuple(ij) for ij in raw.get("omit", [])}
    skip = {frozenset([(q[0], q[1]), (q[2], q[3])]) for q in raw.get("skip", [])}
    for i, x in enumerate(xs):
        for j, y in enumerate(ys):
            if (i, j) not in omit:
                b.node(f"{prefix}{i}_{j}", float(x), float(y), raw.get("type"))
    for i in range(len(xs)):
        for j in range(len(ys)):
            for i2, j2 in ((i + 1, j), (i, j + 1)):
                if (i2 >= len(xs) or j2 >= len(ys) or {(i, j), (i2, j2)} & omit
                        or frozenset([(i, j), (i2, j2)]) in skip):
                    continue
                b.road(f"{prefix}{i}_{j}", f"{prefix}{i2}_{j2}", style, [], False)


def _superellipse(cx: float, cy: float, rx: float, ry: float, p: float, theta: float
                  ) -> tuple[float, float]:
    c, s = math.cos(theta), math.sin(theta)
    return (cx + rx * math.copysign(abs(c) ** (2.0 / p), c),
            cy + ry * math.copysign(abs(s) ** (2.0 / p), s))


def _expand_ring(b: _Builder, raw: dict[str, Any]) -> None:
    prefix = raw.get("prefix", "r")
    cx, cy = _xy(raw.get("centre"), f"ring {prefix} centre")
    rx, ry = _xy(raw.get("radii"), f"ring {prefix} radii")
    n, p = int(raw.get("points", 12)), float(raw.get("squareness", 2.0))
    start = math.radians(float(raw.get("start_deg", 0.0)))
    oneway = str(raw.get("oneway", "no"))
    if n < 3 or oneway not in ("ccw", "cw", "no"):
        raise SpecError(f"ring {prefix}: points >= 3 and oneway in ccw|cw|no")
    style = _style(b.defaults, raw, f"ring {prefix}")
    angles = [start + 2.0 * math.pi * k / n for k in range(n)]
    for k, th in enumerate(angles):
        b.node(f"{prefix}{k}", *_superellipse(cx, cy, rx, ry, p, th), raw.get("type"))
    for k in range(n):
        a0, a1 = angles[k], angles[k] + 2.0 * math.pi / n
        arc = [_superellipse(cx, cy, rx, ry, p, a0 + (a1 - a0) * t / (RING_ARC_POINTS + 1))
               for t in range(1, RING_ARC_POINTS + 1)]
        src, dst = f"{prefix}{k}", f"{prefix}{(k + 1) % n}"
        if oneway == "cw":
            b.road(dst, src, style, arc[::-1], True)
        else:
            b.road(src, dst, style, arc, oneway == "ccw")


def _expand_roundabout(b: _Builder, raw: dict[str, Any]) -> None:
    rid = raw.get("id", "rb")
    cx, cy = _xy(raw.get("centre"), f"roundabout {rid} centre")
    radius, arms = float(raw.get("radius", 20.0)), list(raw.get("arms", []))
    if len(arms) < 3 or radius < 8.0:
        raise SpecError(f"roundabout {rid}: needs >= 3 arms and radius >= 8 m")
    angles = sorted((math.atan2(b.position(a)[1] - cy, b.position(a)[0] - cx), a) for a in arms)
    ring_style = _style(replace(b.defaults, lanes=1, speed_kmh=25.0), raw, f"roundabout {rid}")
    arm_style = _style(b.defaults, raw.get("arm", {}), f"roundabout {rid} arm")
    for k, (th, arm) in enumerate(angles):
        b.node(f"{rid}{k}", cx + radius * math.cos(th), cy + radius * math.sin(th))
        b.road(f"{rid}{k}", arm, arm_style, [], False)
    for k, (th, _) in enumerate(angles):
        nxt = angles[(k + 1) % len(angles)][0] + (2.0 * math.pi if k + 1 == len(angles) else 0)
        arc = [(cx + radius * math.cos(th + (nxt - th) * t / (RING_ARC_POINTS + 1)),
                cy + radius * math.sin(th + (nxt - th) * t / (RING_ARC_POINTS + 1)))
               for t in range(1, RING_ARC_POINTS + 1)]
        b.road(f"{rid}{k}", f"{rid}{(k + 1) % len(angles)}", ring_style, arc, True)


def _curve(a: tuple[float, float], c: tuple[float, float], amp: float
           ) -> list[tuple[float, float]]:
    """Inner points of a sine bend of amplitude ``amp`` [m] between two nodes."""
    if amp == 0.0:
        return []
    dx, dy = c[0] - a[0], c[1] - a[1]
    norm = math.hypot(dx, dy)
    nx, ny = -dy / norm, dx / norm
    ts = [t / (CURVE_POINTS + 1) for t in range(1, CURVE_POINTS + 1)]
    return [(a[0] + dx * t + nx * amp * math.sin(math.pi * t),
             a[1] + dy * t + ny * amp * math.sin(math.pi * t)) for t in ts]


def _expand_road(b: _Builder, raw: dict[str, Any]) -> None:
    path = raw.get("path")
    if not (isinstance(path, list) and len(path) >= 2):
        raise SpecError(f"road needs a path of >= 2 nodes, got {path!r}")
    style = _style(b.defaults, raw, f"road {path}")
    amp, oneway = float(raw.get("curve_m", 0.0)), bool(raw.get("oneway", False))
    for src, dst in zip(path[:-1], path[1:], strict=True):
        b.road(str(src), str(dst), style, _curve(b.position(src), b.position(dst), amp), oneway)


def _apply_junctions(b: _Builder, raw: dict[str, Any]) -> None:
    for jtype, ids in (raw or {}).items():
        if jtype not in JUNCTION_TYPES:
            raise SpecError(f"unknown junction type {jtype!r}; use one of {JUNCTION_TYPES}")
        for nid in ids:
            if nid not in b.nodes:
                raise SpecError(f"junctions.{jtype}: unknown node {nid!r}")
            b.nodes[nid] = replace(b.nodes[nid], type=jtype)


def _furniture(raw: dict[str, Any]) -> Furniture:
    try:
        fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v
                                  for k, v in (raw or {}).items()}
        return Furniture(**fields)
    except TypeError as exc:
        raise SpecError(f"furniture: {exc}") from None


def parse_spec(raw: Any, where: str) -> TownSpec:
    """Expand a loaded YAML mapping into a :class:`TownSpec`; raises :class:`SpecError`."""
    if not isinstance(raw, dict) or "name" not in raw:
        raise SpecError(f"{where}: a town spec is a mapping with at least 'name'")
    unknown = set(raw) - _TOP_KEYS
    if unknown:
        raise SpecError(f"{where}: unknown keys {sorted(unknown)}")
    b = _Builder(_style(RoadStyle(), raw.get("defaults") or {}, "defaults"))
    _expand_nodes(b, raw.get("nodes") or {})
    for section, fn in (("grids", _expand_grid), ("rings", _expand_ring),
                        ("roundabouts", _expand_roundabout), ("roads", _expand_road)):
        for item in raw.get(section) or []:
            if not isinstance(item, dict):
                raise SpecError(f"{where}: each entry of {section} must be a mapping")
            fn(b, item)
    _apply_junctions(b, raw.get("junctions") or {})
    if not b.roads:
        raise SpecError(f"{where}: the town has no roads")
    return TownSpec(str(raw["name"]), int(raw.get("seed", 0)), b.nodes,
                    tuple(b.roads.values()), _furniture(raw.get("furniture") or {}))


def load_spec(path: Path) -> TownSpec:
    """Read and expand a spec file; malformed YAML or content raises :class:`SpecError`."""
    try:
        raw = load_yaml(path)
    except ValueError as exc:
        raise SpecError(str(exc)) from None
    except OSError as exc:
        raise SpecError(f"cannot read spec {path}: {exc}") from None
    try:
        return parse_spec(raw, path.name)
    except SpecError as exc:
        if str(exc).startswith(path.name):
            raise
        raise SpecError(f"{path.name}: {exc}") from None
    except (TypeError, ValueError, KeyError, IndexError) as exc:
        raise SpecError(f"{path.name}: {exc}") from None
