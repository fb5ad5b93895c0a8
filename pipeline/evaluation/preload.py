"""What a route process needs, loaded once by the fork server that route processes are
forked from (:func:`pipeline.backends.route_context`).

A spawned route process imports the bridge, the sensors, SUMO's libraries and matplotlib
and starts numba (about 1.9 s of CPU in all) before it drives its first tick, and then
builds what it needs of its town: the geometry, the road graph to plan on and the
sensors' static scene (about 0.7 s for Town05). A route process forked from a server
that did all that once starts warm, and the town's arrays are the same physical pages
in every route process (copy on write: nobody writes them), so 8 of them side by side
hold one copy in memory, not 8. The towns are those the group that started the server
named in ROUTE_TOWNS_ENV; a route in another town builds its own.

Nothing here opens a simulation or starts a thread: a process is forked safely only
while it has one (OpenCV is kept to one thread before it draws).
"""

from __future__ import annotations

import logging
import os

import cv2

import networks.render  # noqa: F401 - matplotlib on Agg, pyplot: the route pictures
import networks.routing.planner  # noqa: F401
import pipeline.evaluation.lockstep  # noqa: F401 - and evaluation.batch, run_task's module
import pipeline.evaluation.render  # noqa: F401
import pipeline.rollout  # noqa: F401
import sensors.camera  # noqa: F401
import sensors.rig  # noqa: F401
import sumo_bridge.session  # noqa: F401
from networks.errors import SumodriveError
from networks.registry import load_geometry, town_net_path
from networks.routing.road_graph import road_graph
from pipeline.backends import ROUTE_TOWNS_ENV
from sensors import camera_kernels, lidar_kernels
from sensors.scene import static_scene

log = logging.getLogger(__name__)


def load_towns(towns: str) -> None:
    """Geometry, road graph and static scene of each town in ``towns`` (comma-separated)
    into this process's caches; a town that does not load is left to the route (which
    then reports why)."""
    cv2.setNumThreads(1)  # no thread pool in a process that forks
    for town in filter(None, towns.split(",")):
        try:
            static_scene(load_geometry(town))
            road_graph(town_net_path(town))
        except (SumodriveError, OSError) as exc:
            log.debug("fork server: town %s not preloaded: %s", town, exc)


lidar_kernels.warm_up()
camera_kernels.warm_up()
load_towns(os.environ.get(ROUTE_TOWNS_ENV, ""))
