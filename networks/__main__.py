"""``python -m networks``: list, build, show and import towns.

Errors a user can cause (unknown town, missing or corrupt file, bad spec) print one line
on stderr and exit with status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from networks.errors import SumodriveError, one_line
from networks.geometry import JunctionKind

_KIND_ABBREV = {JunctionKind.TRAFFIC_LIGHT: "tls", JunctionKind.ALLWAY_STOP: "allstop",
                JunctionKind.PRIORITY_STOP: "stop", JunctionKind.PRIORITY: "prio",
                JunctionKind.DEAD_END: "dead"}


def _list(args: argparse.Namespace) -> int:
    from networks.registry import list_towns
    from networks.stats import town_stats

    head = ["town", "km", "lanes", *_KIND_ABBREV.values(), "crossings", "buildings", "props",
            "source"]
    rows = []
    for name in tqdm(list_towns(), desc="towns", leave=False, disable=None):
        s = town_stats(name)
        rows.append([s.name, f"{s.road_km:.1f}", str(s.lanes),
                     *(str(s.junctions[k]) for k in _KIND_ABBREV), str(s.crossings),
                     str(s.buildings), str(s.props), s.source])
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    for row in [head, *rows]:
        print("  ".join(c.ljust(w) if i in (0, len(head) - 1) else c.rjust(w)
                        for i, (c, w) in enumerate(zip(row, widths, strict=True))).rstrip())
    return 0


def _build(args: argparse.Namespace) -> int:
    from networks.registry import builtin_towns, load_geometry, town_files

    if args.spec:
        from networks.builder import build_town

        out = Path(args.out or ".")
        out.mkdir(parents=True, exist_ok=True)
        print("\n".join(str(p) for p in build_town(Path(args.spec), out)))
        return 0
    if not args.all and not args.name:
        raise ValueError("give a town NAME, --all or --spec FILE")
    names = builtin_towns() if args.all else [args.name]
    for name in tqdm(names, desc="building", disable=None):
        files = town_files(name)
        load_geometry(name)
        print(f"{name}: {files.net_path}")
    return 0


def _show(args: argparse.Namespace) -> int:
    from networks.registry import load_geometry
    from networks.render import image_path, render_map

    output = image_path(args.output)
    window = None
    if args.around is not None:
        if args.radius <= 0:
            raise ValueError(f"--radius must be positive, got {args.radius:g}")
        x, y = args.around
        window = (x - args.radius, y - args.radius, x + args.radius, y + args.radius)
    geometry = load_geometry(args.name)
    if window is not None:
        xmin, ymin, xmax, ymax = geometry.bounds
        if window[2] < xmin or window[0] > xmax or window[3] < ymin or window[1] > ymax:
            raise ValueError(f"--around {args.around[0]:g} {args.around[1]:g} (radius "
                             f"{args.radius:g} m) misses {args.name}: x {xmin:.0f}..{xmax:.0f}, "
                             f"y {ymin:.0f}..{ymax:.0f} m")
    out = render_map(geometry, output, window=window)
    print(out)
    return 0


def _import(args: argparse.Namespace) -> int:
    from networks.registry import import_town, load_geometry

    files = import_town(args.name, opendrive=args.opendrive, sumo_net=args.sumo_net,
                        osm=args.osm, guess_sidewalks=args.guess_sidewalks)
    g = load_geometry(args.name)
    print(f"imported {files.name} ({files.source}): {len(g.lanes)} lanes, "
          f"{len(g.junctions)} junctions, {len(g.sidewalks)} sidewalk areas -> {files.net_path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m networks",
        description="Built-in SUMO towns (built from YAML specs) and user-imported maps.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    p = sub.add_parser("list", help="table of every town: km of road, lanes, junctions by "
                       "type (tls, all-way stop, priority stop, priority, dead end), crossings, "
                       "buildings, props, source",
                       description="One row per built-in and imported town: km of road, "
                       "lanes, junctions by type (traffic light, all-way stop, priority stop, "
                       "priority, dead end), crossings, buildings, props and where it comes "
                       "from. Builds built-in towns that are not cached yet.")
    p.set_defaults(handler=_list)
    p = sub.add_parser("build", help="build (or verify the cache of) built-in towns",
                       description="Build a built-in town's SUMO net from its YAML spec "
                       "with netconvert into the cache (SUMODRIVE_CACHE), or every one with "
                       "--all; a cached town whose spec did not change is kept. --spec "
                       "builds a spec file of your own into --out.")
    p.add_argument("name", nargs="?", help="town to build")
    p.add_argument("--all", action="store_true", help="build every built-in town")
    p.add_argument("--spec", metavar="F.yaml", help="build your own town spec instead "
                   "(format: networks/spec.py) into --out")
    p.add_argument("--out", metavar="DIR", help="output folder for --spec (default .)")
    p.set_defaults(handler=_build)
    p = sub.add_parser("show", help="draw a town's map to a PNG",
                       description="Draw a town's map to a PNG: roads, sidewalks, "
                       "crossings, junctions coloured by type, lane markings, buildings and "
                       "props; --around X Y draws a window of the town.")
    p.add_argument("name", help="town name (see `list`)")
    p.add_argument("-o", "--output", default="map.png", help="PNG path (default map.png)")
    p.add_argument("--around", nargs=2, type=float, metavar=("X", "Y"),
                   help="draw only a square window centred here [m, world frame]")
    p.add_argument("--radius", type=float, default=60.0,
                   help="half-size of the --around window [m] (default 60)")
    p.set_defaults(handler=_show)
    p = sub.add_parser("import", help="register a user town from OpenDRIVE, a SUMO net or OSM",
                       description="Register a map of your own as a town under --name "
                       "(in SUMODRIVE_HOME): an OpenDRIVE or OSM file goes through netconvert, "
                       "a SUMO net is checked and copied. Route files keep CARLA coordinates; "
                       "evaluate --town NAME runs them on it.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--opendrive", metavar="F.xodr", help="OpenDRIVE map")
    src.add_argument("--sumo-net", metavar="F.net.xml", help="SUMO network")
    src.add_argument("--osm", metavar="F.osm", help="OpenStreetMap extract")
    p.add_argument("--name", required=True, help="name to register the town under")
    p.add_argument("--guess-sidewalks", action="store_true",
                   help="add pedestrian infrastructure: an OpenDRIVE map's own sidewalk "
                   "lanes are imported, missing sidewalks, crossings and walking areas are "
                   "guessed by netconvert")
    p.set_defaults(handler=_import)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args))
    except (SumodriveError, ValueError, OSError) as exc:
        print(f"error: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
