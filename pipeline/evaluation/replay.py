"""Faithful replays: a self-contained folder that shows a scored drive in sumo-gui with every
vehicle and walker where it was.

``evaluate --export-sumo`` writes, per run, OUT/sumo/KEY/ with the town's net (copied),
SUMO's floating-car-data trace of every actor every 0.1 s (``fcd.xml.gz``, written by the
simulation that was scored), the planned route, the driven path and each infraction as
shapes, a ``scene.sumocfg`` with relative paths, and ``replay.py``: a standalone script
(it needs only SUMO's ``traci``, from the eclipse-sumo / traci packages or SUMO_HOME/tools)
that starts sumo-gui and moves every actor of the trace to its place at each step. The
folder can be moved or sent; ``python -m pipeline replay OUT --route ID`` opens it (and
drives the run again to make it when the evaluation was run without --export-sumo).
"""

from __future__ import annotations

import gzip
import html
import math
import shutil
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt

from networks.routing.plan import DenseRoute
from pipeline.evaluation.monitor import RouteOutcome
from sumo_bridge.session import EGO_ID, FCD_PERIOD_S
from sumo_bridge.traffic import VEHICLE_TYPES, WALKER_TYPE

FloatArray = npt.NDArray[np.float64]
FCD_FILE = "fcd.xml.gz"
SCENE_FILE = "scene.sumocfg"
SCRIPT_FILE = "replay.py"

REPLAY_SCRIPT = '''"""Replay a sumodrive drive in sumo-gui: each vehicle (and walker, drawn as
a red point) of fcd.xml.gz moved to where it was, step by step (0.1 s). Needs SUMO's traci
(pip install eclipse-sumo traci, or SUMO_HOME/tools on PYTHONPATH).

    python replay.py            # sumo-gui, in real time
    python replay.py --headless --check   # sumo without a window; prints how far the
                                          # replayed ego lies from the trace
"""

import argparse
import gzip
import math
import os
import sys
import xml.etree.ElementTree as ET

HERE = os.path.dirname(os.path.abspath(__file__))
if "SUMO_HOME" in os.environ:
    sys.path.append(os.path.join(os.environ["SUMO_HOME"], "tools"))
import traci  # noqa: E402

KNOWN_TYPES = set(open(os.path.join(HERE, "types.txt")).read().split())


def frames(path):
    """(time, [(tag, id, x, y, angle, type, edge)]) per timestep of the trace."""
    actors, time = [], None
    for event, elem in ET.iterparse(gzip.open(path), events=("start", "end")):
        if event == "start" and elem.tag == "timestep":
            actors, time = [], float(elem.get("time"))
        elif event == "end" and elem.tag in ("vehicle", "person"):
            edge = elem.get("edge") or (elem.get("lane") or "").rsplit("_", 1)[0]
            actors.append((elem.tag, elem.get("id"), float(elem.get("x")),
                           float(elem.get("y")), float(elem.get("angle")), elem.get("type"),
                           edge))
        elif event == "end" and elem.tag == "timestep":
            yield time, actors
            elem.clear()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--headless", action="store_true", help="sumo instead of sumo-gui")
    parser.add_argument("--check", action="store_true",
                        help="print the largest distance of the replayed ego from the trace")
    parser.add_argument("--delay", type=int, default=100, help="sumo-gui delay per step [ms]")
    args = parser.parse_args()
    binary = "sumo" if args.headless else "sumo-gui"
    command = [binary, "-c", os.path.join(HERE, "scene.sumocfg"), "--no-warnings", "true",
               "--no-step-log", "true"]
    if not args.headless:
        command += ["--start", "--delay", str(args.delay)]
    traci.start(command)
    present = {"vehicle": set(), "person": set()}
    worst = 0.0
    for time, actors in frames(os.path.join(HERE, "fcd.xml.gz")):
        while traci.simulation.getTime() < time - 1e-6:
            traci.simulationStep()
        seen = {"vehicle": set(), "person": set()}
        for tag, actor, x, y, angle, kind, edge in actors:
            if actor == "@EGO@.shadow":  # the bridge's stand-in for an ego over a lane line
                continue
            seen[tag].add(actor)
            if tag == "vehicle":
                if actor not in present["vehicle"]:
                    traci.vehicle.add(actor, "replay", typeID=kind if kind in KNOWN_TYPES
                                      else "DEFAULT_VEHTYPE", departLane="best")
                traci.vehicle.moveToXY(actor, "", -1, x, y, angle, keepRoute=2)
            else:  # a walker is a point of interest: SUMO cannot hold a person anywhere
                if actor not in present["person"]:
                    traci.poi.add(actor, x, y, (220, 40, 40, 255), poiType="walker",
                                  layer=20, width=0.9, height=0.9)
                else:
                    traci.poi.setPosition(actor, x, y)
        for gone in present["vehicle"] - seen["vehicle"]:
            if gone in traci.vehicle.getIDList():
                traci.vehicle.remove(gone)
        for gone in present["person"] - seen["person"]:
            traci.poi.remove(gone)
        present = seen
        traci.simulationStep()
        if args.check:
            for tag, actor, x, y, angle, kind, edge in actors:
                if tag == "vehicle" and actor == "@EGO@" and actor in traci.vehicle.getIDList():
                    px, py = traci.vehicle.getPosition(actor)
                    worst = max(worst, math.hypot(px - x, py - y))
    traci.close()
    if args.check:
        print(f"replayed ego within {worst:.3f} m of the trace")


if __name__ == "__main__":
    main()
'''


def _type_xml() -> str:
    lines = [f'  <vType id="{t.type_id}" length="{t.length_m}" width="{t.width_m}" '
             f'height="{t.height_m}" vClass="{t.vclass}"/>' for t in VEHICLE_TYPES]
    lines.append(f'  <vType id="{WALKER_TYPE.type_id}" length="{WALKER_TYPE.length_m}" '
                 f'width="{WALKER_TYPE.width_m}" vClass="pedestrian"/>')
    return "\n".join(lines)


def export_scene(out_dir: Path, net_path: Path, poly_path: Path | None, route: DenseRoute,
                 outcome: RouteOutcome) -> Path:
    """Complete the replay folder beside the run's trace (OUT_DIR/fcd.xml.gz, written while
    the run drove): the net and polygons copied, the route, the driven path and the
    infractions as shapes, scene.sumocfg with relative paths and replay.py. Returns the
    .sumocfg path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(net_path, out_dir / "net.net.xml")
    additional = []
    if poly_path is not None and poly_path.is_file():
        shutil.copyfile(poly_path, out_dir / "town.poly.xml")
        additional.append("town.poly.xml")
    (out_dir / "replay.rou.xml").write_text(
        f"<routes>\n{_type_xml()}\n  <route id=\"replay\" edges=\"{route.edges[0]}\"/>\n"
        "</routes>\n")
    (out_dir / "types.txt").write_text(
        "\n".join([*(t.type_id for t in VEHICLE_TYPES), WALKER_TYPE.type_id]) + "\n")
    shapes = [_poly_xml("planned_route", route.points, "0,0,1", 2.0)]
    if len(outcome.path) >= 2:
        shapes.append(_poly_xml("driven_path", outcome.path[::5], "0,0.6,0", 1.5))
    for i, event in enumerate(outcome.events):
        x, y = event.position
        shapes.append(f'  <poi id="{i:03d}_{event.kind.value}" type="{event.kind.value}" '
                      f'x="{x:.2f}" y="{y:.2f}" color="1,0,1" layer="10">\n'
                      f'    <param key="message" value="{html.escape(event.message)}"/>\n'
                      f'    <param key="time_s" value="{event.time_s:.2f}"/>\n  </poi>')
    (out_dir / "evaluation.add.xml").write_text(
        "<additional>\n" + "\n".join(shapes) + "\n</additional>\n")
    additional.append("evaluation.add.xml")
    begin = first_time(out_dir / FCD_FILE) if (out_dir / FCD_FILE).is_file() else 0.0
    cfg = out_dir / SCENE_FILE
    cfg.write_text(
        "<configuration>\n  <input>\n"
        '    <net-file value="net.net.xml"/>\n'
        '    <route-files value="replay.rou.xml"/>\n'
        f'    <additional-files value="{",".join(additional)}"/>\n'
        f'  </input>\n  <time>\n    <begin value="{begin:.2f}"/>\n'
        f'    <step-length value="{FCD_PERIOD_S}"/>\n  </time>\n'
        '  <processing>\n    <collision.action value="none"/>\n'
        '    <time-to-teleport value="-1"/>\n  </processing>\n</configuration>\n')
    (out_dir / SCRIPT_FILE).write_text(REPLAY_SCRIPT.replace("@EGO@", EGO_ID))
    return cfg


def _poly_xml(poly_id: str, points: FloatArray, colour: str, width: float) -> str:
    shape = " ".join(f"{x:.2f},{y:.2f}" for x, y in points)
    return (f'  <poly id="{poly_id}" type="{poly_id}" color="{colour}" fill="0" '
            f'lineWidth="{width}" layer="9" shape="{shape}"/>')


def _timesteps(path: Path) -> Iterator[ET.Element]:
    with gzip.open(path) as fh:
        for _, elem in ET.iterparse(fh, events=("end",)):
            if elem.tag == "timestep":
                yield elem
                elem.clear()


def first_time(path: Path) -> float:
    for step in _timesteps(path):
        return float(step.get("time", 0.0))
    return 0.0


def ego_trace(path: Path, length_m: float) -> tuple[FloatArray, FloatArray]:
    """The ego's footprint centre (T, 2) [m] and the times (T,) [s] of an FCD trace (SUMO
    reports the front bumper; the centre lies half the ego's length behind it)."""
    times, centres = [], []
    for step in _timesteps(path):
        for vehicle in step.iter("vehicle"):
            if vehicle.get("id") == EGO_ID:
                heading = math.radians(90.0 - float(vehicle.get("angle", 0.0)))
                x, y = float(vehicle.get("x", 0.0)), float(vehicle.get("y", 0.0))
                centres.append((x - 0.5 * length_m * math.cos(heading),
                                y - 0.5 * length_m * math.sin(heading)))
                times.append(float(step.get("time", 0.0)))
    return np.asarray(times, np.float64), np.asarray(centres, np.float64).reshape(-1, 2)
