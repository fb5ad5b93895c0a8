"""Per-route artefacts of an evaluation: a top-down PNG of the driven path with every
infraction marked, an optional camera + BEV video, and a .sumocfg of the scene for sumo-gui.

Pure functions of (geometry, route, outcome); matplotlib with the Agg backend, no display.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from networks.geometry import MapGeometry, MarkingKind
from networks.routing.plan import DenseRoute
from pipeline.evaluation.criteria import InfractionEvent, InfractionKind
from pipeline.evaluation.monitor import RouteOutcome
from sumo_bridge.snapshot import Control, Snapshot

FloatArray = npt.NDArray[np.float64]

MARGIN_M = 15.0  # map shown around the route and the driven path
EVENT_STYLE: dict[InfractionKind, tuple[str, str]] = {  # marker, colour
    InfractionKind.COLLISION_PEDESTRIAN: ("X", "#d62728"),
    InfractionKind.COLLISION_VEHICLE: ("X", "#ff7f0e"),
    InfractionKind.COLLISION_STATIC: ("X", "#8c564b"),
    InfractionKind.RED_LIGHT: ("o", "#e31a1c"),
    InfractionKind.STOP_SIGN: ("s", "#9467bd"),
    InfractionKind.OUTSIDE_LANES: ("D", "#e377c2"),
    InfractionKind.ROUTE_DEVIATION: ("*", "#000000"),
    InfractionKind.AGENT_BLOCKED: ("P", "#7f7f7f"),
    InfractionKind.ROUTE_TIMEOUT: ("v", "#17becf"),
}
ACTOR_COLOURS = {"vehicle": "#ff7f0e", "pedestrian": "#d62728", "bicycle": "#9467bd",
                 "static": "#8c564b"}
MAX_INSETS = 4  # infractions drawn up close, each with the actors around the ego then
INSET_HALF_M = 15.0
ROUTE_BAND_M = 3.0  # the planned route is drawn as a band this wide under the driven path


def _view_box(route: DenseRoute, path: FloatArray) -> tuple[float, float, float, float]:
    pts = np.concatenate([route.points, path.reshape(-1, 2)])
    lo, hi = pts.min(axis=0) - MARGIN_M, pts.max(axis=0) + MARGIN_M
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _draw_map(ax, geometry: MapGeometry, box: tuple[float, float, float, float],
              m_to_pt: float) -> None:
    """Buildings, sidewalks, lanes (drawn at their width; m_to_pt points per metre),
    junctions, lane markings (dashed between lanes of one direction, solid edges and
    centre lines, stop lines) and the stop lines of traffic lights, inside box."""
    from matplotlib.collections import LineCollection, PolyCollection

    x0, y0, x1, y1 = box

    def visible(poly: FloatArray) -> bool:
        return bool(poly[:, 0].max() >= x0 and poly[:, 0].min() <= x1
                    and poly[:, 1].max() >= y0 and poly[:, 1].min() <= y1)

    buildings = [b.outline for b in geometry.buildings if visible(b.outline)]
    ax.add_collection(PolyCollection(buildings, facecolors="#c8c0b8", edgecolors="none"))
    walks = [p for p in geometry.sidewalks if len(p) >= 3 and visible(p)]
    ax.add_collection(PolyCollection(walks, facecolors="#e4e4e4", edgecolors="none"))
    lanes = [lane for lane in geometry.lanes if visible(lane.centreline)]
    ax.add_collection(LineCollection([lane.centreline for lane in lanes], colors="#8f8f8f",
                                     linewidths=[max(lane.width_m, 2.0) * m_to_pt
                                                 for lane in lanes], capstyle="butt"))
    junctions = [j.polygon for j in geometry.junctions if len(j.polygon) >= 3
                 and visible(j.polygon)]
    ax.add_collection(PolyCollection(junctions, facecolors="#8f8f8f", edgecolors="none"))
    line_pt = max(0.3, 0.15 * m_to_pt)
    for kind, style in ((MarkingKind.SOLID, "solid"), (MarkingKind.DASHED, (0, (4, 4))),
                        (MarkingKind.STOP, "solid")):
        lines = [m.polyline for m in geometry.markings if m.kind == kind and visible(m.polyline)]
        if lines:
            ax.add_collection(LineCollection(
                lines, colors="white", linestyles=style,
                linewidths=line_pt * (2.5 if kind == MarkingKind.STOP else 1.0)))
    lights = [link.stop_line for link in geometry.signal_links if visible(link.stop_line)]
    if lights:
        ax.add_collection(LineCollection(lights, colors="#c0392b",
                                         linewidths=max(1.0, 0.4 * m_to_pt), zorder=2.5))
        ax.plot([], [], color="#c0392b", lw=2, label="traffic-light stop line")


def render_route_png(geometry: MapGeometry, route: DenseRoute, outcome: RouteOutcome,
                     path: Path, title: str = "") -> None:
    """Top-down PNG: the map with lane markings and traffic-light stop lines, the planned
    route (a wide blue band) under the driven path (green; magenta where outside lanes),
    numbered infraction markers (legend), start and end; below it, up to MAX_INSETS
    infractions up close with the ego and the actors around it at that tick (from the
    record's scenes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from networks.render import save_figure

    box = _view_box(route, outcome.path)
    width_m, height_m = box[2] - box[0], box[3] - box[1]
    size_in = 8.0  # the longer side; the other follows the view's aspect (at least 4 in)
    map_w = size_in if width_m >= height_m else max(4.0, size_in * width_m / height_m)
    map_h = size_in if height_m > width_m else max(4.0, size_in * height_m / width_m)
    scenes = {scene["event"]: scene for scene in outcome.scenes}
    close = [i for i in scenes if i < len(outcome.events)][:MAX_INSETS]
    inset_h = 2.6 if close else 0.0
    fig = plt.figure(figsize=(max(map_w + 2.2, 2.4 * len(close)), map_h + inset_h), dpi=110)
    grid = fig.add_gridspec(2 if close else 1, max(1, len(close)),
                            height_ratios=[map_h, inset_h] if close else [1])
    ax = fig.add_subplot(grid[0, :])
    m_to_pt = 0.8 * size_in * 72.0 / max(width_m, height_m)
    _draw_map(ax, geometry, box, m_to_pt)
    ax.plot(route.points[:, 0], route.points[:, 1], color="#1f77b4", alpha=0.35,
            lw=max(2.0, ROUTE_BAND_M * m_to_pt), solid_capstyle="butt", label="planned route")
    _draw_path(ax, outcome)
    ax.plot(*route.points[0], marker="^", color="#1f77b4", ms=10, ls="none", label="start")
    ax.plot(*route.points[-1], marker="h", color="#1f77b4", ms=10, ls="none", label="end")
    _draw_events(ax, outcome.events, close)
    ax.set_xlim(box[0], box[2])
    ax.set_ylim(box[1], box[3])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or f"route {outcome.route_id}", fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0.0)
    for k, index in enumerate(close):
        _draw_inset(fig.add_subplot(grid[1, k]), geometry, outcome, outcome.events[index],
                    scenes[index], k + 1)
    fig.tight_layout()
    save_figure(fig, path)


def _draw_path(ax, outcome: RouteOutcome) -> None:
    p = outcome.path
    if len(p) < 2:
        return
    ax.plot(p[:, 0], p[:, 1], color="#2ca02c", lw=1.6, label="driven")
    out = outcome.path_outside
    if out.any():
        masked = np.where(out[:, None], p, np.nan)
        ax.plot(masked[:, 0], masked[:, 1], color="#e377c2", lw=2.5, label="outside lanes")


INFRACTION_FIRST = frozenset({  # drawn above route-level markers that may share a spot
    InfractionKind.COLLISION_PEDESTRIAN, InfractionKind.COLLISION_VEHICLE,
    InfractionKind.COLLISION_STATIC, InfractionKind.RED_LIGHT, InfractionKind.STOP_SIGN})


def _draw_events(ax, events: tuple[InfractionEvent, ...], close: list[int]) -> None:
    """A marker per event (a legend entry per kind); those drawn up close are numbered."""
    seen: set[InfractionKind] = set()
    for i, event in enumerate(events):
        marker, colour = EVENT_STYLE[event.kind]
        label = None if event.kind in seen else event.kind.value.replace("_", " ")
        seen.add(event.kind)
        ax.plot(*event.position, marker=marker, color=colour, ms=13, mec="white", mew=1.2,
                ls="none", label=label, zorder=5 if event.kind in INFRACTION_FIRST else 4,
                alpha=0.9)
        if i in close:
            ax.annotate(str(close.index(i) + 1), event.position, xytext=(7, 7),
                        textcoords="offset points", fontsize=9, fontweight="bold", zorder=6,
                        bbox={"boxstyle": "circle,pad=0.2", "fc": "white", "ec": colour})


def _box(x: float, y: float, yaw: float, length: float, width: float) -> FloatArray:
    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]) * [length, width]
    return corners @ np.array([[c, s], [-s, c]]) + [x, y]


def _draw_inset(ax, geometry: MapGeometry, outcome: RouteOutcome, event: InfractionEvent,
                scene: dict[str, Any], number: int) -> None:
    """One infraction up close: INSET_HALF_M around the ego, its box (blue, an arrow
    ahead) and the actors' boxes at that tick, the driven path to there."""
    from matplotlib.patches import Circle, Polygon

    x, y, yaw, length, width = scene["ego"]
    box = (x - INSET_HALF_M, y - INSET_HALF_M, x + INSET_HALF_M, y + INSET_HALF_M)
    m_to_pt = 2.2 * 72.0 / (2 * INSET_HALF_M)
    _draw_map(ax, geometry, box, m_to_pt)
    path = outcome.path
    ax.plot(path[:, 0], path[:, 1], color="#2ca02c", lw=1.0)
    for actor_id, kind, ax_x, ax_y, ax_yaw, ax_len, ax_wid in scene["actors"]:
        hit = actor_id == event.other_id  # the actor the ego hit: outlined
        colour = ACTOR_COLOURS.get(kind, "#7f7f7f")
        if kind == "pedestrian":  # a dot big enough to see at this scale
            ax.add_patch(Circle((ax_x, ax_y), 0.7, fc=colour, ec="black" if hit else "white",
                                lw=1.5 if hit else 0.5, zorder=4))
            continue
        ax.add_patch(Polygon(_box(ax_x, ax_y, ax_yaw, max(ax_len, 0.6), max(ax_wid, 0.6)),
                             closed=True, fc=colour, ec="black" if hit else "none", lw=1.5,
                             zorder=4))
    ax.add_patch(Polygon(_box(x, y, yaw, length, width), closed=True, fc="#1f77b4",
                         ec="white", lw=0.8, zorder=5))
    ax.annotate("", (x + 0.6 * length * np.cos(yaw), y + 0.6 * length * np.sin(yaw)), (x, y),
                arrowprops={"arrowstyle": "->", "color": "white", "lw": 1.2}, zorder=6)
    ax.set_xlim(box[0], box[2])
    ax.set_ylim(box[1], box[3])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    _, colour = EVENT_STYLE[event.kind]
    ax.set_title(f"{number}: {event.kind.value.replace('_', ' ')}, t = {event.time_s:.1f} s",
                 fontsize=8, color=colour)


VIDEO_EVERY_TICKS = 2  # 10 fps video of the 20 Hz simulation
VIDEO_FPS = 10.0
VIDEO_PANEL_PX = 256
OVERLAY_PX = 64  # text band under the pictures (frame sides stay multiples of 16 for H.264)
EVENT_SHOWN_S = 3.0  # an infraction's name stays on screen this long


class VideoObserver:
    """A TickObserver that writes an H.264 MP4 (yuv420p, browsers play it; the encoder is
    imageio-ffmpeg's ffmpeg) of the front camera beside the top-down view, every
    VIDEO_EVERY_TICKS ticks, with a band of text: time, speed, control, the command and
    target point the learned agent would get (drawn as a dot in the top-down view) and each
    infraction as it happens (from the route monitor). It never ends a route."""

    def __init__(self, path: Path, monitor: Any = None) -> None:
        self.path = path
        self.monitor = monitor
        self._writer: Any = None

    def on_start(self, route: DenseRoute, geometry: MapGeometry, first: Snapshot) -> None:
        from sensors.config import CameraConfig, TopDownConfig
        from sensors.rig import RouteTarget

        self._geometry = geometry
        self._route = route
        self._labels = RouteTarget(route)
        self._camera = CameraConfig(output_px=VIDEO_PANEL_PX)
        self._topdown = TopDownConfig(pixels=VIDEO_PANEL_PX)
        self._start_s = first.time_s
        self._frame(first, Control())

    def on_tick(self, snapshot: Snapshot, control: Control) -> str | None:
        if snapshot.ego is not None:
            self._labels.update(snapshot.ego.position)
        if snapshot.tick % VIDEO_EVERY_TICKS == 0:
            self._frame(snapshot, control)
        return None

    def _frame(self, snapshot: Snapshot, control: Control) -> None:
        from networks.frames import world_to_ego
        from sensors.camera import render_camera
        from sensors.topdown import ego_to_pixels, render_topdown

        ego = snapshot.ego
        if ego is None:
            return
        camera = render_camera(snapshot, self._geometry, self._camera)
        top = render_topdown(snapshot, self._geometry, self._topdown, route=self._route).copy()
        target = world_to_ego(np.asarray(self._labels.target_point_world)[None], ego.position,
                              ego.yaw_rad)[0]
        import cv2

        cfg = self._topdown
        col, row = ego_to_pixels(target[None], cfg)[0]
        if 0 <= col < cfg.pixels and 0 <= row < cfg.pixels:
            cv2.circle(top, (int(col), int(row)), 5, (255, 0, 255), -1, cv2.LINE_AA)
        band = np.full((OVERLAY_PX, 2 * VIDEO_PANEL_PX, 3), 24, np.uint8)
        elapsed = snapshot.time_s - self._start_s
        lines = [f"t {elapsed:6.1f} s   {ego.speed_mps * 3.6:5.1f} km/h   steer "
                 f"{control.steer:+.2f}  throttle {control.throttle:.2f}  brake "
                 f"{control.brake:.2f}",
                 f"command {self._labels.command.name.lower()}   target "
                 f"({target[0]:.1f}, {target[1]:.1f}) m"]
        for k, text in enumerate(lines):
            cv2.putText(band, text, (8, 20 + 18 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                        (235, 235, 235), 1, cv2.LINE_AA)
        recent = [e for e in (self.monitor.events if self.monitor is not None else ())
                  if 0.0 <= snapshot.time_s - e.time_s < EVENT_SHOWN_S]
        if recent:
            names = ", ".join(dict.fromkeys(e.kind.value.replace("_", " ") for e in recent))
            cv2.putText(band, names.upper(), (8, 58), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (255, 70, 60), 1, cv2.LINE_AA)
        frame = np.ascontiguousarray(np.concatenate([np.concatenate([camera, top], axis=1),
                                                     band]))
        if self._writer is None:
            import imageio_ffmpeg

            self.path.parent.mkdir(parents=True, exist_ok=True)
            h, w = frame.shape[:2]
            self._writer = imageio_ffmpeg.write_frames(
                str(self.path), (w, h), fps=VIDEO_FPS, codec="libx264", pix_fmt_in="rgb24",
                pix_fmt_out="yuv420p", macro_block_size=16, quality=7,
                output_params=["-movflags", "+faststart"], ffmpeg_log_level="error")
            self._writer.send(None)  # start the encoder
        self._writer.send(frame)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
