"""Generate, inspect, validate and draw route files.

Route files are CARLA Leaderboard XML in CARLA coordinates. --town takes a town name
(built-in or imported, see python -m networks list) or a path to a SUMO .net.xml file,
whose town name is the file name without .net.xml.
"""

from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

from tqdm import tqdm

from networks.errors import RouteError
from networks.routing.road_graph import CARLA_SNAP_M, OFFROAD_M
from pipeline.commands import seed


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("routes", help="generate, inspect, validate and draw route files",
                            description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    rsub = parser.add_subparsers(dest="routes_command", metavar="ACTION", required=True)

    gen = rsub.add_parser("generate", help="author routes around traffic-light junctions "
                          "(paper Sec. 4.2)",
                          description="Sample start and end points at the corners of a "
                          "100 m x 100 m square around traffic-light junctions, plan the "
                          "route between them, keep those of the asked kind and drop repeats "
                          "(paper Sec. 4.2). Same arguments, same routes.")
    gen.add_argument("--town", nargs="+", required=True, metavar="TOWN",
                     help="one or more towns (names or .net.xml paths); one file for all")
    gen.add_argument("--kind", choices=("tiny", "short", "long"), required=True,
                     help="tiny: one junction, < 100 m; short: >= 2 junctions, 300-500 m; "
                     "long: > 1000 m")
    gen.add_argument("--count", type=int, default=20, help="routes per town (default 20)")
    gen.add_argument("--seed", type=seed, default=0, help="sampling seed (default 0)")
    gen.add_argument("-o", "--output", type=Path, required=True, help="route file to write")
    gen.set_defaults(handler=_generate)

    for name, helptext, fn in (
        ("stats", "count, length and manoeuvre shares (paper Tab. 1/2)", _stats),
        ("validate", "plan every route; name each bad one and why; exit 1 if any", _validate),
        ("show", "draw the routes on their town map", _show),
    ):
        p = rsub.add_parser(name, help=helptext, description=helptext)
        p.add_argument("files", nargs="*", type=Path, metavar="FILE",
                       help="route file(s), CARLA Leaderboard XML" + (
                           " (one)" if name == "show" else ""))
        p.add_argument("--town", nargs="+", default=[], metavar="TOWN",
                       help="net files for the towns the files name, or one town name to "
                       "plan every route on instead (as evaluate --town, e.g. a CARLA map "
                       "imported under another name); route files given after it count as FILE")
        p.add_argument("--carla-snap", action="store_true",
                       help="snap keypoints to the nearest lane at any distance, like CARLA's "
                       f"get_waypoint (default: off the road beyond {OFFROAD_M:g} m)")
        if name == "show":
            p.add_argument("-o", "--output", type=Path, required=True, help="PNG to write")
        p.set_defaults(handler=fn)


class _AnyTown(Mapping[str, str]):
    """{any town: one net}: plan every route on the town --town names."""

    def __init__(self, net: str) -> None:
        self.net = net

    def __getitem__(self, town: str) -> str:
        return self.net

    def __contains__(self, town: object) -> bool:
        return True

    def __iter__(self) -> Iterator[str]:
        return iter(())

    def __len__(self) -> int:
        return 0


def _is_net_file(value: str) -> bool:
    """Whether a --town value names a net file (NAME.net.xml or NAME.xml), not a town."""
    return Path(value).suffix == ".xml"


def _nets(towns: list[str]) -> dict[str, str]:
    """{town name: net path} for the --town values that are net files."""
    out = {}
    for value in towns:
        path = Path(value)
        if _is_net_file(value):
            if not path.is_file():
                raise RouteError(f"net file not found: {path}")
            out[path.name.removesuffix(".xml").removesuffix(".net")] = str(path)
    return out


def _generate(args: argparse.Namespace) -> int:
    from pipeline.routes.generate import generate_routes
    from pipeline.routes.leaderboard import write_routes

    if args.count < 1:
        raise RouteError(f"--count must be >= 1, got {args.count}")
    nets = _nets(args.town)
    names = [Path(t).name.removesuffix(".xml").removesuffix(".net") if t.endswith(".xml") else t
             for t in args.town]
    specs = []
    for i, town in enumerate(tqdm(names, desc="towns", unit="town", disable=len(names) < 2)):
        found = generate_routes(town, args.kind, args.count, args.seed + 7919 * i, nets.get(town))
        if len(found) < args.count:
            print(f"{town}: found {len(found)} of {args.count} {args.kind} routes (no more "
                  "distinct ones turned up)", file=sys.stderr)
        specs.extend(found)
    if not specs:
        raise RouteError(f"no {args.kind} routes found in {', '.join(names)}")
    write_routes(args.output, specs, {n: nets[n] for n in nets} if nets else None)
    print(f"wrote {len(specs)} {args.kind} routes to {args.output}")
    return 0


def _route_files(args: argparse.Namespace, most: int | None = None) -> None:
    """Move the route files that --town took (it takes every value after it) to FILE, and
    check that there are some (at most ``most``)."""
    args.files += [Path(v) for v in args.town if _is_route_file(v)]
    args.town = [v for v in args.town if not _is_route_file(v)]
    if not args.files:
        raise RouteError("give a route file (CARLA Leaderboard XML)")
    if most is not None and len(args.files) > most:
        raise RouteError(f"give one route file, got {len(args.files)}")


def _is_route_file(value: str) -> bool:
    """Whether ``value`` names an XML file whose root element is <routes>."""
    path = Path(value)
    if path.suffix != ".xml" or value.endswith(".net.xml") or not path.is_file():
        return False
    try:
        return next(ET.iterparse(path, events=("start",)))[1].tag == "routes"
    except (ET.ParseError, StopIteration, OSError):
        return False


def _plan_files(args: argparse.Namespace):  # noqa: ANN202
    from pipeline.routes.report import plan_file

    _route_files(args, most=1 if args.routes_command == "show" else None)
    nets: Mapping[str, str] | None = _nets(args.town) or None
    names = [t for t in args.town if not _is_net_file(t)]
    if len(names) > 1:
        raise RouteError(f"--town takes one town to plan every route on, got {', '.join(names)}")
    if names:  # as evaluate --town: every route on this town, whichever its file names
        from networks.registry import town_net_path

        nets = _AnyTown(town_net_path(names[0]))
    snap = CARLA_SNAP_M if args.carla_snap else OFFROAD_M
    for path in tqdm(args.files, desc="files", unit="file", disable=len(args.files) < 2):
        planned, problems = plan_file(path, nets, snap)
        yield path, planned, problems, nets


def _stats(args: argparse.Namespace) -> int:
    from pipeline.routes.report import format_stats, route_stats

    failed = 0
    for path, planned, problems, _ in _plan_files(args):
        _name_problems(path, problems, sys.stderr)
        print(format_stats(str(path), route_stats(planned), len(problems)))
        failed += len(problems)
    return 1 if failed else 0


def _name_problems(path: Path, problems: Sequence[Any], stream: TextIO) -> None:
    """One line per route that did not plan: where it is in the file and why."""
    for p in problems:
        print(f"{path}:{p.line}: route {p.route_id!r} ({p.town}): {p.reason}", file=stream)


def _validate(args: argparse.Namespace) -> int:
    from pipeline.routes.report import detour_warning, id_problems

    bad = 0
    for path, planned, problems, _ in _plan_files(args):
        named = id_problems(path)
        _name_problems(path, [*named, *problems], sys.stdout)
        for route in planned:
            warning = detour_warning(route)
            if warning:
                print(f"{path}: warning: {warning}")
        unsafe = f", {len(named)} unsafe ids" if named else ""
        print(f"{path}: {len(planned)} ok, {len(problems)} bad{unsafe}")
        bad += len(problems) + len(named)
    return 1 if bad else 0


def _show(args: argparse.Namespace) -> int:
    from networks.render import image_path
    from pipeline.routes.report import draw_routes

    args.output = image_path(args.output)
    for path, planned, problems, nets in _plan_files(args):
        _name_problems(path, problems, sys.stderr)
        draw_routes(planned, nets, args.output, title=f"({path.name})")
        skipped = f", {len(problems)} failed to plan" if problems else ""
        print(f"drew {len(planned)} routes to {args.output}{skipped}")
    return 0
