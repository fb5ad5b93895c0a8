"""What a route process needs, loaded once by the fork server that route processes are
forked from (:func:`pipeline.backends.route_context`).

A spawned route process imports the bridge, the sensors, SUMO's libraries and matplotlib
and starts numba (about 1.9 s of CPU in all) before it drives its first tick; a route
process forked from a server that did all that once starts warm. Nothing here opens a
simulation or starts a thread: a process is forked safely only while it has one.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # as pipeline.evaluation.render: no display

import matplotlib.pyplot  # noqa: E402,F401

import networks.routing.planner  # noqa: E402,F401
import pipeline.evaluation.batch  # noqa: E402,F401
import pipeline.evaluation.lockstep  # noqa: E402,F401
import pipeline.evaluation.render  # noqa: E402,F401
import pipeline.rollout  # noqa: E402,F401
import sensors.camera  # noqa: E402,F401
import sensors.rig  # noqa: E402,F401
import sumo_bridge.session  # noqa: E402,F401
from sensors import lidar_kernels  # noqa: E402

lidar_kernels.warm_up()
