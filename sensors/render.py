"""Writing sensor outputs as pictures: a rollout observer and a contact sheet.

:class:`RenderObserver` is a ``pipeline.rollout.TickObserver``: every RECORD_EVERY_TICKS
ticks (2 Hz, the dataset's rate) it writes the camera crop, the LiDAR BEV of the last
revolution and the top-down view as PNGs under ``out/{camera,lidar,topdown}/NNNN.png``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from networks.geometry import MapGeometry
from networks.routing.plan import DenseRoute
from sensors.bev import bev_to_rgb, lidar_bev
from sensors.config import TopDownConfig
from sensors.errors import RenderError
from sensors.rig import SensorRig
from sensors.topdown import render_topdown
from sumo_bridge.snapshot import Control, Snapshot

RECORD_EVERY_TICKS = 10  # 2 Hz at 20 Hz, REFERENCE.md
SHEET_ROWS = 8  # frames on the contact sheet
SHEET_TILE_PX = 256
KINDS = ("camera", "lidar", "topdown")


def _write_png(path: Path, rgb: npt.NDArray[np.uint8]) -> None:
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
        raise RenderError(f"cannot write {path}")


class RenderObserver:
    """Writes sensor PNGs at 2 Hz; ``frames`` lists (time_s, camera, bev, topdown) RGB."""

    def __init__(self, out: Path, rig: SensorRig, topdown: TopDownConfig,
                 rng: np.random.Generator, progress: object | None = None) -> None:
        self.out, self.rig, self.topdown, self.rng = Path(out), rig, topdown, rng
        self.progress = progress
        self.frames: list[tuple[float, npt.NDArray[np.uint8], npt.NDArray[np.uint8],
                                npt.NDArray[np.uint8]]] = []
        try:
            for kind in KINDS:
                (self.out / kind).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RenderError(f"cannot create {self.out}: {exc.strerror}") from None
        self._previous: Snapshot | None = None
        self._geometry: MapGeometry | None = None
        self._route: DenseRoute | None = None

    def on_start(self, route: DenseRoute, geometry: MapGeometry, first: Snapshot) -> None:
        self._route, self._geometry, self._previous = route, geometry, first

    def on_tick(self, snapshot: Snapshot, control: Control) -> str | None:
        previous, self._previous = self._previous, snapshot
        if self.progress is not None:
            self.progress.update(1)  # type: ignore[attr-defined]
        if snapshot.tick % RECORD_EVERY_TICKS or snapshot.ego is None or previous is None:
            return None
        assert self._geometry is not None
        camera = self.rig.camera(snapshot, self._geometry)
        points = self.rig.lidar_points(previous, snapshot, self._geometry, self.rng)
        bev = bev_to_rgb(lidar_bev(points, self.rig.bev_config))
        top = render_topdown(snapshot, self._geometry, self.topdown, self._route)
        k = len(self.frames)
        for kind, img in zip(KINDS, (camera, bev, top), strict=True):
            _write_png(self.out / kind / f"{k:04d}.png", img)
        self.frames.append((snapshot.time_s, camera, bev, top))
        return None

    def write_contact_sheet(self) -> Path:
        """One PNG: up to SHEET_ROWS evenly spaced frames, camera | LiDAR BEV | top-down."""
        if not self.frames:
            raise RenderError("no frame was recorded (the route ended before 0.5 s)")
        path = self.out / "contact_sheet.png"
        _write_png(path, contact_sheet(self.frames))
        return path


def _tile(img: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    tile = cv2.resize(img, (SHEET_TILE_PX, SHEET_TILE_PX), interpolation=cv2.INTER_NEAREST)
    return np.asarray(tile, dtype=np.uint8)


def contact_sheet(frames: list[tuple[float, npt.NDArray[np.uint8], npt.NDArray[np.uint8],
                                     npt.NDArray[np.uint8]]]) -> npt.NDArray[np.uint8]:
    """Rows of camera | BEV | top-down tiles (SHEET_TILE_PX each), time stamped."""
    pick = np.unique(np.linspace(0, len(frames) - 1, min(SHEET_ROWS, len(frames))).astype(int))
    rows = []
    for i in pick:
        t, *imgs = frames[i]
        row = np.concatenate([_tile(im) for im in imgs], axis=1)
        cv2.putText(row, f"t = {t:5.1f} s", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(row)
    return np.concatenate(rows, axis=0).astype(np.uint8, copy=False)
