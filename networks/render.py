"""Top-down map picture of a town's geometry (``python -m networks show``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.artist import Artist  # noqa: E402
from matplotlib.collections import LineCollection, PolyCollection  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from networks.files import replace_into, temporary_sibling  # noqa: E402
from networks.geometry import JunctionKind, MapGeometry, MarkingKind, PropKind  # noqa: E402
from networks.polylines import band_polygon  # noqa: E402

JUNCTION_COLOURS = {
    JunctionKind.TRAFFIC_LIGHT: "#d62728",
    JunctionKind.ALLWAY_STOP: "#ff7f0e",
    JunctionKind.PRIORITY_STOP: "#e377c2",
    JunctionKind.PRIORITY: "#7f7f7f",
    JunctionKind.DEAD_END: "#17becf",
}
PROP_STYLES = {
    PropKind.POLE: ("#444444", "."),
    PropKind.PARKED_CAR: ("#1f77b4", "s"),
    PropKind.TREE: ("#2ca02c", "o"),
    PropKind.STOP_SIGN: ("#ff0000", "8"),
    PropKind.TRAFFIC_LIGHT_POLE: ("#9467bd", "^"),
}
ROAD_COLOUR, WALK_COLOUR, CROSSING_COLOUR = "#3a3a3a", "#c8c0b0", "#6e6e6e"
BUILDING_COLOUR = "#8c6d4f"


def _draw_areas(ax: plt.Axes, geometry: MapGeometry) -> None:
    roads = [band_polygon(lane.centreline, lane.width_m) for lane in geometry.lanes]
    ax.add_collection(PolyCollection(geometry.sidewalks, facecolor=WALK_COLOUR, lw=0, zorder=1))
    ax.add_collection(PolyCollection(roads, facecolor=ROAD_COLOUR, lw=0, zorder=2))
    for kind, colour in JUNCTION_COLOURS.items():
        polys = [j.polygon for j in geometry.junctions if j.kind == kind]
        ax.add_collection(PolyCollection(polys, facecolor=colour, alpha=0.55, lw=0, zorder=3))
    ax.add_collection(PolyCollection(geometry.crossings, facecolor=CROSSING_COLOUR,
                                     edgecolor="#f5f5f5", hatch="||||", lw=0.0, zorder=4))
    ax.add_collection(PolyCollection([b.outline for b in geometry.buildings],
                                     facecolor=BUILDING_COLOUR, edgecolor="#4d3b2a", lw=0.3,
                                     zorder=2))


def _draw_lines(ax: plt.Axes, geometry: MapGeometry, marker_size: float) -> None:
    styles = {MarkingKind.SOLID: ("#f0e68c", "solid", 0.5),
              MarkingKind.DASHED: ("#ffffff", (0, (4, 4)), 0.4),
              MarkingKind.STOP: ("#ffffff", "solid", 1.2)}
    for kind, (colour, dash, lw) in styles.items():
        lines = [m.polyline for m in geometry.markings if m.kind == kind]
        ax.add_collection(LineCollection(lines, colors=colour, linestyles=dash, lw=lw, zorder=5))
    for prop_kind, (colour, marker) in PROP_STYLES.items():
        pts = [p.position for p in geometry.props if p.kind == prop_kind]
        if pts:
            xs, ys = zip(*pts, strict=True)
            ax.scatter(xs, ys, s=marker_size, c=colour, marker=marker, lw=0, zorder=6)


def _legend(ax: plt.Axes, geometry: MapGeometry) -> None:
    counts = {k: sum(j.kind == k for j in geometry.junctions) for k in JunctionKind}
    handles: list[Artist] = [Patch(color=ROAD_COLOUR, label="road lanes"),
               Patch(color=WALK_COLOUR, label="sidewalks / walking areas"),
               Patch(facecolor=CROSSING_COLOUR, edgecolor="#f5f5f5", hatch="||||",
                     label=f"crossings ({len(geometry.crossings)})"),
               Patch(color=BUILDING_COLOUR, label=f"buildings ({len(geometry.buildings)})")]
    handles += [Patch(color=c, alpha=0.55, label=f"{k.name.lower()} ({counts[k]})")
                for k, c in JUNCTION_COLOURS.items() if counts[k]]
    handles += [Line2D([], [], color=c, marker=m, ls="", label=k.name.lower().replace("_", " "))
                for k, (c, m) in PROP_STYLES.items()
                if any(p.kind == k for p in geometry.props)]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7,
              frameon=False)


def image_path(path: str | Path) -> Path:
    """The file an image written to ``path`` lands in, checked before any drawing: a
    directory is an error, and a name without a suffix gets .png (matplotlib would add it
    without saying so)."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a directory; give an image file name, e.g. {path / 'x.png'}")
    return path if path.suffix else path.with_suffix(".png")


def save_figure(fig: Any, path: Path, dpi: float | None = None) -> Path:
    """Write a matplotlib figure to ``path`` atomically (a unique temporary name beside it,
    then a rename: no reader sees half an image, two writers never share a temporary)
    and close it. Returns ``path``."""
    path = Path(path)
    tmp = temporary_sibling(path)
    try:
        fig.savefig(tmp, dpi=dpi)
        replace_into(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path


def render_map(geometry: MapGeometry, out: Path, dpi: int = 200,
               window: tuple[float, float, float, float] | None = None) -> Path:
    """Draw roads, sidewalks, crossings, junction kinds, markings, buildings and props.

    window: (xmin, ymin, xmax, ymax) [m] to draw only part of the town (default: all).
    """
    fig, ax = plt.subplots(figsize=(11, 8.5))
    ax.set_facecolor("#e8efe0")
    _draw_areas(ax, geometry)
    span = (window[2] - window[0]) if window is not None else 1000.0
    _draw_lines(ax, geometry, marker_size=float(min(60.0, 4.0 * 1000.0 / max(span, 1.0))))
    _legend(ax, geometry)
    xmin, ymin, xmax, ymax = window if window is not None else geometry.bounds
    pad = 0.0 if window is not None else 0.03 * max(xmax - xmin, ymax - ymin) + 20.0
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_title(f"{geometry.name}: x east / y north [m]", fontsize=10)
    ax.tick_params(labelsize=7)
    fig.tight_layout()
    return save_figure(fig, out, dpi)
