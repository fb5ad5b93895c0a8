"""Build a :class:`~networks.geometry.MapGeometry` from a SUMO net and its polygon file.

The net is read with ElementTree in one pass (sumolib's object graph costs seconds on the
larger towns and drops attributes we need, e.g. connection states). Everything derived
here is pure geometry: markings, stop lines, signal-head positions and stop zones.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from networks.errors import NetFileError
from networks.frames import sumo_angle_to_yaw
from networks.geometry import (
    Building,
    FloatArray,
    Junction,
    JunctionKind,
    Lane,
    MapGeometry,
    Marking,
    MarkingKind,
    Prop,
    PropKind,
    SignalLink,
    StopZone,
)
from networks.polylines import (
    band_polygon,
    counter_clockwise,
    cross_segment,
    cut_polyline,
    end_direction,
    offset_polyline,
    parse_shape,
    polyline_length,
)

SUMO_DEFAULT_LANE_WIDTH_M = 3.2  # SUMO's default when a lane has no width attribute
SIGNAL_HEAD_HEIGHT_M = 5.0  # typical mast-arm signal head height (MUTCD 4D.15: 4.6-7.6 m)
SIGNAL_HEAD_KERB_OFFSET_M = 0.5  # the pole stands just beyond the right kerb
STOP_ZONE_LENGTH_M = 4.0  # CARLA stop-sign trigger volumes are a few metres long
BUILDING_DEFAULT_HEIGHT_M = 10.0  # when a footprint carries no height param
STOREY_HEIGHT_M = 3.0  # OSM building:levels -> height (typical storey, CTBUH)
DEAD_END_HALF_SIZE_M = 1.0  # square outline for junctions SUMO gives no shape

_JUNCTION_KINDS = {
    "traffic_light": JunctionKind.TRAFFIC_LIGHT,
    "traffic_light_unregulated": JunctionKind.TRAFFIC_LIGHT,
    "traffic_light_right_on_red": JunctionKind.TRAFFIC_LIGHT,
    "allway_stop": JunctionKind.ALLWAY_STOP,
    "priority_stop": JunctionKind.PRIORITY_STOP,
    "dead_end": JunctionKind.DEAD_END,
}
_SKIPPED_JUNCTION_TYPES = {"internal", "district"}
_PEDESTRIAN_CLASSES = {"pedestrian", "wheelchair"}
# Default prop sizes (l, w, h) [m] when a POI has no size params.
_PROP_SIZES = {
    PropKind.POLE: (0.3, 0.3, 6.0),
    PropKind.PARKED_CAR: (4.5, 1.9, 1.5),
    PropKind.TREE: (1.5, 1.5, 6.0),
    PropKind.STOP_SIGN: (0.2, 0.8, 2.2),
    PropKind.TRAFFIC_LIGHT_POLE: (0.3, 0.3, 5.5),
}


@dataclass(frozen=True, slots=True)
class _RawLane:
    """A lane as read from the net, before classification."""

    id: str
    edge_id: str
    function: str
    index: int
    shape: FloatArray
    width_m: float
    speed_mps: float
    length_m: float
    allow: frozenset[str] | None
    disallow: frozenset[str]

    def allows(self, vclass: str) -> bool:
        if self.allow is not None:
            return vclass in self.allow or "all" in self.allow
        return vclass not in self.disallow and "all" not in self.disallow

    @property
    def car_lane(self) -> bool:
        return self.function in ("", "normal", "internal") and self.allows("passenger")

    @property
    def pedestrian_only(self) -> bool:
        return self.allow is not None and bool(self.allow) and self.allow <= _PEDESTRIAN_CLASSES


@dataclass(slots=True)
class _RawNet:
    """The parts of a net file the geometry needs."""

    net_offset: FloatArray
    bounds: FloatArray
    lanes: dict[str, _RawLane] = field(default_factory=dict)
    edge_ends: dict[str, tuple[str, str]] = field(default_factory=dict)
    junctions: list[ET.Element] = field(default_factory=list)
    connections: list[dict[str, str]] = field(default_factory=list)


def _classes(text: str | None) -> frozenset[str] | None:
    return None if text is None else frozenset(text.split())


def _read_lane(lane: ET.Element, edge_id: str, function: str) -> _RawLane:
    return _RawLane(
        id=lane.attrib["id"],
        edge_id=edge_id,
        function=function,
        index=int(lane.attrib.get("index", 0)),
        shape=parse_shape(lane.attrib.get("shape", "")),
        width_m=float(lane.attrib.get("width", SUMO_DEFAULT_LANE_WIDTH_M)),
        speed_mps=float(lane.attrib.get("speed", 13.89)),
        length_m=float(lane.attrib.get("length", 0.0)),
        allow=_classes(lane.attrib.get("allow")),
        disallow=_classes(lane.attrib.get("disallow")) or frozenset(),
    )


def read_net(net_path: Path) -> _RawNet:
    """Parse a SUMO net file; raises :class:`NetFileError` when missing or malformed."""
    if not net_path.is_file():
        raise NetFileError(f"net file not found: {net_path}")
    try:
        root = ET.parse(net_path).getroot()
    except ET.ParseError as exc:
        raise NetFileError(f"corrupt net file {net_path}: {exc}") from None
    loc = root.find("location")
    if root.tag != "net" or loc is None:
        raise NetFileError(f"{net_path} is not a SUMO net (no <net>/<location>)")
    offset = np.array([float(v) for v in loc.attrib["netOffset"].split(",")])
    bounds = np.array([float(v) for v in loc.attrib["convBoundary"].split(",")])
    net = _RawNet(net_offset=offset, bounds=bounds)
    for edge in root.iter("edge"):
        eid, function = edge.attrib["id"], edge.attrib.get("function", "")
        if "from" in edge.attrib:
            net.edge_ends[eid] = (edge.attrib["from"], edge.attrib["to"])
        for lane in edge.iter("lane"):
            raw = _read_lane(lane, eid, function)
            net.lanes[raw.id] = raw
    net.junctions = list(root.iter("junction"))
    net.connections = [dict(c.attrib) for c in root.iter("connection")]
    if not net.lanes:
        raise NetFileError(f"{net_path} has no lanes")
    return net


def _neighbours(net: _RawNet) -> dict[str, set[str]]:
    """Junction id -> the other junctions it shares a (non-internal) edge with."""
    out: dict[str, set[str]] = {}
    for eid, (frm, to) in net.edge_ends.items():
        if not eid.startswith(":") and frm != to:
            out.setdefault(frm, set()).add(to)
            out.setdefault(to, set()).add(frm)
    return out


def _junctions(net: _RawNet) -> tuple[Junction, ...]:
    """Junctions with their kinds; a node reached from one neighbour only (SUMO types it
    'priority' when it has a turnaround) counts as a dead end."""
    neighbours = _neighbours(net)
    out = []
    for j in net.junctions:
        jtype = j.attrib.get("type", "priority")
        if jtype in _SKIPPED_JUNCTION_TYPES:
            continue
        centre = np.array([float(j.attrib["x"]), float(j.attrib["y"])])
        poly = parse_shape(j.attrib.get("shape", ""))
        if len(poly) < 3:
            h = DEAD_END_HALF_SIZE_M
            poly = centre + np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
        kind = _JUNCTION_KINDS.get(jtype, JunctionKind.PRIORITY)
        if kind == JunctionKind.PRIORITY and len(neighbours.get(j.attrib["id"], ())) <= 1:
            kind = JunctionKind.DEAD_END
        out.append(Junction(j.attrib["id"], kind, counter_clockwise(poly), centre))
    return tuple(out)


def _car_lanes(net: _RawNet) -> tuple[Lane, ...]:
    return tuple(
        Lane(
            id=r.id,
            edge_id=r.edge_id,
            index=r.index,
            centreline=r.shape,
            width_m=r.width_m,
            speed_mps=r.speed_mps,
            length_m=r.length_m,
            internal=r.function == "internal",
        )
        for r in net.lanes.values()
        if r.car_lane and len(r.shape) >= 2
    )


def _pedestrian_areas(net: _RawNet) -> tuple[tuple[FloatArray, ...], tuple[FloatArray, ...]]:
    """Sidewalk polygons (sidewalk lanes + walkingareas) and crossing polygons."""
    sidewalks, crossings = [], []
    for r in net.lanes.values():
        if len(r.shape) < 2:
            continue
        if r.function == "walkingarea":
            if len(r.shape) >= 3:
                sidewalks.append(counter_clockwise(r.shape))
        elif r.function == "crossing":
            crossings.append(band_polygon(r.shape, r.width_m))
        elif r.function in ("", "normal") and r.pedestrian_only:
            sidewalks.append(band_polygon(r.shape, r.width_m))
    return tuple(sidewalks), tuple(crossings)


def _edge_car_lanes(net: _RawNet) -> dict[str, list[_RawLane]]:
    """Normal edges -> their car lanes sorted right (index 0) to left."""
    by_edge: dict[str, list[_RawLane]] = {}
    for r in net.lanes.values():
        if r.function in ("", "normal") and r.car_lane and len(r.shape) >= 2:
            by_edge.setdefault(r.edge_id, []).append(r)
    return {e: sorted(ls, key=lambda r: r.index) for e, ls in by_edge.items()}


def _lane_markings(net: _RawNet, edge_lanes: dict[str, list[_RawLane]]) -> list[Marking]:
    """Solid kerb and centre lines, dashed lines between same-direction lanes."""
    ends_to_edge = {ends: e for e, ends in net.edge_ends.items() if e in edge_lanes}
    out = []
    for eid, lanes in edge_lanes.items():
        right = lanes[0]
        out.append(Marking(MarkingKind.SOLID, offset_polyline(right.shape, -0.5 * right.width_m)))
        for lane in lanes[:-1]:
            out.append(Marking(MarkingKind.DASHED, offset_polyline(lane.shape, 0.5 * lane.width_m)))
        frm, to = net.edge_ends.get(eid, ("", ""))
        opposite = ends_to_edge.get((to, frm))
        if opposite is not None and opposite < eid:
            continue  # the shared centre line is drawn once, by the opposite edge
        left = lanes[-1]
        out.append(Marking(MarkingKind.SOLID, offset_polyline(left.shape, 0.5 * left.width_m)))
    return out


def _stop_line(lane: _RawLane) -> FloatArray:
    return cross_segment(lane.shape[-1], end_direction(lane.shape), lane.width_m)


def _stopping_lanes(
    net: _RawNet, junctions: tuple[Junction, ...], edge_lanes: dict[str, list[_RawLane]]
) -> tuple[list[tuple[_RawLane, Junction]], list[tuple[_RawLane, Junction]]]:
    """(lanes with a stop line, lanes with a stop sign), each with the junction entered.

    Traffic lights and all-way stops: every entering car lane. Priority-stop junctions:
    the minor approaches, i.e. lanes with a connection of state 's'.
    """
    by_id = {j.id: j for j in junctions}
    stop_state_lanes = {
        f"{c['from']}_{c['fromLane']}" for c in net.connections if c.get("state") == "s"
    }
    lined, signed = [], []
    for eid, lanes in edge_lanes.items():
        junction = by_id.get(net.edge_ends.get(eid, ("", ""))[1])
        if junction is None:
            continue
        for lane in lanes:
            if junction.kind in (JunctionKind.TRAFFIC_LIGHT, JunctionKind.ALLWAY_STOP):
                lined.append((lane, junction))
            if junction.kind == JunctionKind.ALLWAY_STOP or (
                junction.kind == JunctionKind.PRIORITY_STOP and lane.id in stop_state_lanes
            ):
                signed.append((lane, junction))
                if junction.kind == JunctionKind.PRIORITY_STOP:
                    lined.append((lane, junction))
    return lined, signed


def _stop_zone(lane: _RawLane, junction: Junction) -> StopZone:
    length = polyline_length(lane.shape)
    piece = cut_polyline(lane.shape, length - STOP_ZONE_LENGTH_M, length)
    return StopZone(lane.id, junction.id, _stop_line(lane), band_polygon(piece, lane.width_m))


def _signal_links(net: _RawNet, edge_lanes: dict[str, list[_RawLane]]) -> tuple[SignalLink, ...]:
    """Car connections controlled by a traffic light, ordered by (tls id, link index)."""
    out = []
    for c in net.connections:
        if "tl" not in c or c["from"] not in edge_lanes:
            continue
        lane = net.lanes.get(f"{c['from']}_{c['fromLane']}")
        if lane is None or not lane.car_lane:
            continue
        kerb_lane = edge_lanes[c["from"]][0]
        d = end_direction(kerb_lane.shape)
        right = np.array([d[1], -d[0]])
        reach = 0.5 * kerb_lane.width_m + SIGNAL_HEAD_KERB_OFFSET_M
        head_xy = kerb_lane.shape[-1] + right * reach
        out.append(
            SignalLink(
                tls_id=c["tl"],
                link_index=int(c["linkIndex"]),
                from_lane=lane.id,
                via_lane=c.get("via", ""),
                to_lane=f"{c['to']}_{c['toLane']}",
                stop_line=_stop_line(lane),
                head_position=np.array([head_xy[0], head_xy[1], SIGNAL_HEAD_HEIGHT_M]),
            )
        )
    return tuple(sorted(out, key=lambda s: (s.tls_id, s.link_index)))


def _params(el: ET.Element) -> dict[str, str]:
    return {p.attrib["key"]: p.attrib.get("value", "") for p in el.iter("param")}


def _leading_float(text: str) -> float | None:
    try:
        return float(text.strip().split()[0])
    except (ValueError, IndexError):
        return None


def _height(params: dict[str, str]) -> float:
    """Building height [m]: param ``height`` (ours and OSM's, "12 m" allowed), else OSM
    ``building:levels`` storeys, else a default."""
    height = _leading_float(params.get("height", ""))
    if height is not None and height > 0:
        return height
    levels = _leading_float(params.get("building:levels", ""))
    if levels is not None and levels > 0:
        return levels * STOREY_HEIGHT_M
    return BUILDING_DEFAULT_HEIGHT_M


def read_polygons(poly_path: Path | None) -> tuple[tuple[Building, ...], tuple[Prop, ...]]:
    """Buildings (polys of type ``building*``) and props (POIs of type ``prop.<kind>``)."""
    if poly_path is None or not poly_path.is_file():
        return (), ()
    try:
        root = ET.parse(poly_path).getroot()
    except ET.ParseError as exc:
        raise NetFileError(f"corrupt polygon file {poly_path}: {exc}") from None
    buildings = []
    for poly in root.iter("poly"):
        if not poly.attrib.get("type", "").startswith("building"):
            continue
        outline = parse_shape(poly.attrib.get("shape", ""))
        if len(outline) >= 3:
            buildings.append(Building(counter_clockwise(outline), _height(_params(poly))))
    props = []
    for poi in root.iter("poi"):
        ptype = poi.attrib.get("type", "")
        if not ptype.startswith("prop."):
            continue
        kind = PropKind[ptype.removeprefix("prop.").upper()]
        params, default = _params(poi), _PROP_SIZES[kind]
        size = np.array([float(params.get(k, d)) for k, d in zip(("length", "width", "height"),
                                                                 default, strict=True)])
        yaw = sumo_angle_to_yaw(float(poi.attrib.get("angle", 0.0)))
        pos = np.array([float(poi.attrib["x"]), float(poi.attrib["y"])])
        props.append(Prop(kind, pos, yaw, size))
    return tuple(buildings), tuple(props)


def build_geometry(name: str, net_path: Path, poly_path: Path | None) -> MapGeometry:
    """Read a net (+ optional polygon file) and derive the whole static map geometry."""
    net = read_net(net_path)
    junctions = _junctions(net)
    edge_lanes = _edge_car_lanes(net)
    sidewalks, crossings = _pedestrian_areas(net)
    markings = _lane_markings(net, edge_lanes)
    lined, signed = _stopping_lanes(net, junctions, edge_lanes)
    markings += [Marking(MarkingKind.STOP, _stop_line(lane)) for lane, _ in lined]
    buildings, props = read_polygons(poly_path)
    return MapGeometry(
        name=name,
        net_path=str(net_path),
        bounds=net.bounds,
        net_offset=net.net_offset,
        lanes=_car_lanes(net),
        junctions=junctions,
        sidewalks=sidewalks,
        crossings=crossings,
        markings=tuple(markings),
        buildings=buildings,
        props=props,
        signal_links=_signal_links(net, edge_lanes),
        stop_zones=tuple(_stop_zone(lane, j) for lane, j in signed),
    )
