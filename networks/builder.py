"""Built-in town builder: spec -> plain nodes/edges XML -> netconvert -> net + polygons.

Deterministic: the plain XML is written in spec order with fixed float formatting,
netconvert runs with fixed options and no randomness, the generated header comment (dates,
temporary paths) is stripped from the net, and furniture uses the spec's seed.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

from networks import netconvert
from networks.furniture import write_furniture
from networks.spec import TownSpec, load_spec

BUILDER_VERSION = "5"  # bump when the builder's output changes for an unchanged spec
KMH_TO_MPS = 1.0 / 3.6
TLS_CYCLE_S = 60  # urban fixed-time cycle (typical 60-90 s, HCM)
JUNCTION_RADIUS_M = 6.0  # kerb radius at urban corners
NETCONVERT_OPTIONS = (
    "--offset.disable-normalization", "true",
    "--no-turnarounds.except-deadend", "true",
    "--crossings.guess", "true",
    "--walkingareas", "true",
    "--tls.default-type", "static",
    "--tls.cycle.time", str(TLS_CYCLE_S),
    "--default.junctions.radius", str(JUNCTION_RADIUS_M),
    "--junctions.corner-detail", "5",
    "--roundabouts.guess", "true",
    # Untyped junctions become priority junctions (major road by edge priority), never
    # right-before-left: CARLA has none, and SUMO's 4-way right-before-left gridlocks.
    "--junctions.right-before-left.speed-threshold", "0",
    "--no-warnings", "true",
)
_HEADER_COMMENT = re.compile(r"<!--.*?-->\s*", re.DOTALL)


def _fmt(v: float) -> str:
    return f"{v:.2f}"


def _nodes_xml(spec: TownSpec) -> ET.Element:
    root = ET.Element("nodes")
    for n in spec.nodes.values():
        attrib = {"id": n.id, "x": _fmt(n.x), "y": _fmt(n.y)}
        if n.type is not None:
            attrib["type"] = n.type
        ET.SubElement(root, "node", attrib)
    return root


def _edges_xml(spec: TownSpec) -> ET.Element:
    root = ET.Element("edges")
    for r in spec.roads:
        s = r.style
        attrib = {
            "id": r.edge_id, "from": r.src, "to": r.dst, "numLanes": str(s.lanes),
            "speed": _fmt(s.speed_kmh * KMH_TO_MPS), "width": _fmt(s.lane_width_m),
            "priority": str(int(s.speed_kmh // 10) + s.lanes),
        }
        if s.sidewalk_m > 0.0:
            attrib["sidewalkWidth"] = _fmt(s.sidewalk_m)
        else:
            attrib["disallow"] = "pedestrian bicycle"
        if r.shape:
            a, b = spec.nodes[r.src], spec.nodes[r.dst]
            coords = [(a.x, a.y), *r.shape, (b.x, b.y)]
            attrib["shape"] = " ".join(f"{_fmt(x)},{_fmt(y)}" for x, y in coords)
        ET.SubElement(root, "edge", attrib)
    return root


def _write(root: ET.Element, path: Path) -> None:
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="UTF-8", xml_declaration=True)


def strip_header(net_path: Path) -> None:
    """Drop netconvert's leading comment (date, input paths) so equal inputs give equal bytes."""
    text = net_path.read_text()
    head, sep, rest = text.partition("<net ")
    net_path.write_text(_HEADER_COMMENT.sub("", head) + sep + rest)


def build_town(spec_path: Path, out_dir: Path) -> tuple[Path, Path]:
    """Build a spec into ``out_dir/NAME.net.xml`` and ``out_dir/NAME.poly.xml``."""
    spec = load_spec(spec_path)
    name = spec_path.stem
    nodes, edges = out_dir / f"{name}.nod.xml", out_dir / f"{name}.edg.xml"
    net, poly = out_dir / f"{name}.net.xml", out_dir / f"{name}.poly.xml"
    _write(_nodes_xml(spec), nodes)
    _write(_edges_xml(spec), edges)
    args = ["--node-files", str(nodes), "--edge-files", str(edges), *NETCONVERT_OPTIONS,
            "-o", str(net)]
    netconvert.run("netconvert", args, f"spec {spec_path.name}")
    strip_header(net)
    write_furniture(spec, net, poly)
    return net, poly
