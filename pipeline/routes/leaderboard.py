"""CARLA Leaderboard route files: read, write, and convert to and from sumodrive routes.

Format (CARLA Leaderboard 1.0, TransFuser ``leaderboard/data``)::

    <routes>
      <route id="0" town="Town01">
        <weather cloudiness=".." .../>            (optional, kept as attributes)
        <waypoint x=".." y=".." z=".." pitch=".." roll=".." yaw=".."/>
        ...
      </route>
    </routes>

Rule: route files always hold CARLA coordinates (left-handed, y south, yaw degrees
clockwise), also for our built-in towns. They are converted at this boundary with the
town net's ``netOffset`` (:func:`networks.frames.carla_to_world`), so a
:class:`networks.routing.plan.RouteSpec` is always in the world frame.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from networks.errors import RouteError
from networks.files import atomic_write_bytes, refuse_xml_entities
from networks.frames import carla_to_world, world_to_carla
from networks.registry import town_net_path
from networks.routing.plan import RouteSpec

FloatArray = npt.NDArray[np.float64]

WAYPOINT_FIELDS = ("x", "y", "z", "pitch", "roll", "yaw")  # CARLA Leaderboard attribute order
MAX_COORDINATE_M = 1.0e5  # 100 km from the map origin: far beyond any CARLA or OSM town
MAX_ANGLE_DEG = 720.0  # CARLA writes yaw in [-180, 360]; more is a corrupt file
WAYPOINT_LIMITS = {"x": MAX_COORDINATE_M, "y": MAX_COORDINATE_M, "z": MAX_COORDINATE_M,
                   "pitch": MAX_ANGLE_DEG, "roll": MAX_ANGLE_DEG, "yaw": MAX_ANGLE_DEG}
NET_OFFSET_HEAD_BYTES = 1 << 16  # <location> sits at the top of a SUMO net file

NetOffsetFn = Callable[[str], tuple[float, float]]


@dataclass(frozen=True, slots=True, eq=False)
class RouteRecord:
    """One ``<route>`` as the file states it, in CARLA coordinates.

    waypoints (K, 6) float64: x, y, z [m], pitch, roll, yaw [deg] (CARLA frame);
    weather: attributes of an optional ``<weather/>`` element; line: 1-based line of the
    ``<route>`` tag in its file (0 when not read from a file).
    """

    route_id: str
    town: str
    waypoints: FloatArray
    weather: Mapping[str, str] | None = None
    line: int = 0


def read_route_xml(path: str | os.PathLike[str]) -> list[RouteRecord]:
    """Parse a route file. Raises RouteError naming file, route id and line on bad input."""
    records, bad = parse_route_xml(path)
    if bad:
        raise bad[0].error
    return records


@dataclass(frozen=True, slots=True)
class BadRoute:
    """A <route> element that does not parse: its id and town as written, its line and
    the RouteError that names the problem."""

    route_id: str
    town: str
    line: int
    error: RouteError


def parse_route_xml(path: str | os.PathLike[str]) -> tuple[list[RouteRecord], list[BadRoute]]:
    """Parse a route file, every route on its own: the routes that parse, and those that do
    not with why (so that a checker can name all of them). RouteError when the file itself
    is unreadable, not XML, not a route file or holds no routes."""
    path = Path(path)
    if not path.is_file():
        raise RouteError(f"{path}: route file not found")
    refuse_xml_entities(path)
    lines = _route_tag_lines(path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise RouteError(f"{path}: not valid XML ({exc})") from None
    if root.tag != "routes":
        raise RouteError(f"{path}: root element is <{root.tag}>, expected <routes>")
    records, bad = [], []
    seen: set[tuple[str, str]] = set()
    elements = list(root.iter("route"))
    for i, elem in enumerate(elements):
        line = lines[i] if i < len(lines) else 0
        route_id, town = elem.get("id") or "", elem.get("town") or ""
        try:
            record = _parse_route(path, elem, line)
            if (record.town, record.route_id) in seen:
                raise RouteError(f"{path}:{line}: duplicate route id {record.route_id!r}")
        except RouteError as exc:
            bad.append(BadRoute(route_id, town, line, exc))
            continue
        seen.add((record.town, record.route_id))
        records.append(record)
    if not elements:
        raise RouteError(f"{path}: no <route> elements")
    return records, bad


def _route_tag_lines(path: Path) -> list[int]:
    """1-based line numbers of every ``<route`` start tag (ElementTree keeps none)."""
    pattern = re.compile(r"<route[\s>/]")
    with path.open("r", encoding="utf-8", errors="replace") as fh:
        return [n for n, text in enumerate(fh, start=1) for _ in pattern.finditer(text)]


def _parse_route(path: Path, elem: ET.Element, line: int) -> RouteRecord:
    where = f"{path}:{line}"
    route_id = elem.get("id")
    town = elem.get("town")
    if not route_id or not town:
        raise RouteError(f"{where}: <route> needs a non-empty 'id' and 'town'")
    where = f"{where}: route {route_id!r}"
    if elem.find(".//route") is not None:
        raise RouteError(f"{where}: holds another <route> (routes do not nest)")
    rows = []
    for k, wp in enumerate(elem.findall("waypoint")):
        try:
            rows.append([float(wp.get(name, "0.0")) for name in WAYPOINT_FIELDS])
        except ValueError:
            raise RouteError(f"{where}: waypoint {k} has a non-numeric attribute") from None
        if wp.get("x") is None or wp.get("y") is None:
            raise RouteError(f"{where}: waypoint {k} lacks x or y")
    if len(rows) < 2:
        raise RouteError(f"{where}: needs at least 2 waypoints, has {len(rows)}")
    waypoints = np.asarray(rows, dtype=np.float64)
    if not np.all(np.isfinite(waypoints)):
        raise RouteError(f"{where}: waypoint with a non-finite coordinate")
    limits = np.array([WAYPOINT_LIMITS[name] for name in WAYPOINT_FIELDS])
    bad = np.argwhere(np.abs(waypoints) > limits)
    if len(bad):
        k, f = (int(v) for v in bad[0])
        name = WAYPOINT_FIELDS[f]
        raise RouteError(f"{where}: waypoint {k} {name} = {waypoints[k, f]:.6g} is out of range "
                         f"(|{name}| <= {limits[f]:g} {'m' if f < 3 else 'deg'})")
    weather_elem = elem.find("weather")
    weather = dict(weather_elem.attrib) if weather_elem is not None else None
    return RouteRecord(route_id, town, waypoints, weather, line)


def write_route_xml(path: str | os.PathLike[str], records: Iterable[RouteRecord]) -> None:
    """Write records as a Leaderboard route file (floats written with ``repr``, so reading
    the file back gives the same float64 values). Written atomically."""
    root = ET.Element("routes")
    for record in records:
        route = ET.SubElement(root, "route", {"id": record.route_id, "town": record.town})
        if record.weather is not None:
            ET.SubElement(route, "weather", dict(record.weather))
        for row in np.asarray(record.waypoints, dtype=np.float64):
            ET.SubElement(route, "waypoint", {
                name: repr(float(v)) for name, v in zip(WAYPOINT_FIELDS, row, strict=True)
            })
    ET.indent(root, space="  ")
    path = Path(path)
    if path.is_dir():
        raise RouteError(f"{path} is a directory, not a route file")
    atomic_write_bytes(path, lambda handle: ET.ElementTree(root).write(
        handle, encoding="UTF-8", xml_declaration=True))


def record_to_spec(record: RouteRecord, net_offset: tuple[float, float]) -> RouteSpec:
    """CARLA-frame record to a world-frame :class:`RouteSpec` (keypoints (K, 2) [m])."""
    converted = [carla_to_world(x, y, yaw, net_offset)
                 for x, y, yaw in record.waypoints[:, [0, 1, 5]]]
    arr = np.asarray(converted, dtype=np.float64).reshape(-1, 3)
    return RouteSpec(record.route_id, record.town, arr[:, :2].copy(), arr[:, 2].copy())


def spec_to_record(spec: RouteSpec, net_offset: tuple[float, float]) -> RouteRecord:
    """World-frame spec to a CARLA-frame record (z, pitch, roll = 0)."""
    rows = []
    for (x, y), yaw in zip(spec.keypoints, spec.keypoint_yaw, strict=True):
        xc, yc, yaw_deg = world_to_carla(float(x), float(y), float(yaw), net_offset)
        rows.append([xc, yc, 0.0, 0.0, 0.0, yaw_deg])
    return RouteRecord(spec.route_id, spec.town, np.asarray(rows, dtype=np.float64))


@functools.lru_cache(maxsize=64)
def net_offset_of(net_path: str) -> tuple[float, float]:
    """The ``netOffset`` of a SUMO net file's ``<location>`` element (read from its head)."""
    match = re.search(r'netOffset="([-0-9.eE+]+),([-0-9.eE+]+)"', _location_of(net_path))
    if match is None:
        raise RouteError(f"{net_path}: no <location netOffset=...> in the net file")
    return float(match.group(1)), float(match.group(2))


def georeference_of(net_path: str) -> tuple[float, float]:
    """The GPS reference (lat_0, lon_0) [deg] of a net's ``projParameter``, which netconvert
    keeps from an OpenDRIVE file's geoReference; (0, 0) where it names none, as CARLA's own
    towns have it (the Leaderboard converts the route and the GNSS around it)."""
    location = _location_of(net_path)
    refs = []
    for key in ("lat_0", "lon_0"):
        match = re.search(r'projParameter="[^"]*\+' + key + r"=([-0-9.eE+]+)", location)
        refs.append(float(match.group(1)) if match else 0.0)
    return refs[0], refs[1]


def _location_of(net_path: str) -> str:
    """The ``<location .../>`` element in the head of a SUMO net file ("" if none)."""
    try:
        with open(net_path, "rb") as fh:
            head = fh.read(NET_OFFSET_HEAD_BYTES).decode("utf-8", errors="replace")
    except OSError as exc:
        raise RouteError(f"{net_path}: cannot read net file ({exc.strerror})") from None
    match = re.search(r"<location[^>]*>", head)
    return match.group(0) if match else ""


def offsets_from(nets: Mapping[str, str | os.PathLike[str]] | None) -> NetOffsetFn:
    """A town -> netOffset function: from an explicit {town: net path} map when given,
    else through the town registry."""
    if nets is not None:
        def from_map(town: str) -> tuple[float, float]:
            if town not in nets:
                raise RouteError(f"unknown town {town!r} (known here: {', '.join(sorted(nets))})")
            return net_offset_of(str(nets[town]))
        return from_map
    return lambda town: net_offset_of(town_net_path(town))


def load_routes(
    path: str | os.PathLike[str], nets: Mapping[str, str | os.PathLike[str]] | None = None
) -> list[RouteSpec]:
    """Read a route file into world-frame specs. ``nets`` maps town names to net files;
    without it towns are resolved through ``networks.registry``."""
    offset_of = offsets_from(nets)
    return [record_to_spec(r, offset_of(r.town)) for r in read_route_xml(path)]


def write_routes(
    path: str | os.PathLike[str],
    specs: Sequence[RouteSpec],
    nets: Mapping[str, str | os.PathLike[str]] | None = None,
) -> None:
    """Write world-frame specs as a CARLA-coordinate route file (towns may differ)."""
    offset_of = offsets_from(nets)
    write_route_xml(path, [spec_to_record(s, offset_of(s.town)) for s in specs])


def load_specs(routes: Path, town: str | None) -> list[RouteSpec]:
    """Route specs of a route file; ``town`` (None: each route's own) replaces every
    route's town, and its net's netOffset converts the file's CARLA coordinates (a CARLA
    route file driven on an imported CARLA town)."""
    if not routes.is_file():
        raise FileNotFoundError(f"route file {routes} not found")
    if town is None:
        specs = load_routes(routes)
    else:
        net = town_net_path(town)
        specs = [dataclasses.replace(s, town=town) for s in load_routes(
            routes, {r.town: net for r in read_route_xml(routes)})]
    if not specs:
        raise RouteError(f"{routes}: no routes")
    return specs
