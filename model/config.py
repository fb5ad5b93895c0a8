"""Model configuration: a frozen :class:`ModelConfig` loaded from a YAML preset.

Presets live in ``model/presets/<name>.yaml``. ``paper`` has TransFuser's exact sizes
(../shared/REFERENCE.md, Model); ``small`` is the same structure narrowed so that it trains
on a 2-core CPU. A preset also names the sensor resolution it expects, so the collector
and the closed-loop rollout render at it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from networks.files import load_yaml
from sensors.config import check_sensor_sizes

LEARNING_RATE = 1e-4  # TransFuser paper
WEIGHT_DECAY = 0.01  # TransFuser paper
# ours: share of standing expert frames trained on (sensors.shards.still_frames);
# the paper keeps them all (1.0), which teaches the student to stay standing
STANDING_KEEP = 0.2
CHECKPOINT_DIR = "checkpoints"  # RUN/checkpoints/epoch_NNN.pt
SELECTION_CRITERIA = ("val-ds", "val-loss", "last")

PRESET_DIR = Path(__file__).resolve().parent / "presets"
RESNET_DEPTHS = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3)}  # BasicBlock ResNets (He et al. 2016)
NUM_WAYPOINTS = 4  # TransFuser predicts 4 waypoints, 0.5 s apart (the datasets label 4)
MAX_COUNT = 64  # ours: most blocks per stage, fusion layers, heads or head layers a config may ask
MAX_HEAD_DIM = 8192  # ours: widest layer of the head after the fused feature


def scaled_widths(width: float) -> tuple[int, int, int, int]:
    """ResNet stage widths 64/128/256/512 times ``width``, at least 8 channels each."""
    a, b, c, d = (max(8, int(round(base * width))) for base in (64, 128, 256, 512))
    return a, b, c, d


@dataclass(frozen=True, slots=True)
class SensorResolution:
    """Sensor output sizes a preset expects: camera_px (square RGB crop side) [px] and
    bev_px (square LiDAR BEV side) [px]; the BEV always covers 32 m ahead x 32 m wide."""

    camera_px: int
    bev_px: int

    def __post_init__(self) -> None:
        check_sensor_sizes(self.camera_px, self.bev_px, minimum_px=32)


@dataclass(frozen=True, slots=True)
class ModelConfig:
    """TransFuser sizes.

    image_depth / lidar_depth: ResNet depth (18 or 34) of each encoder; stage_layers
    overrides the block counts per stage (e.g. (1, 1, 1, 1) for a shallow preset);
    width: channel multiplier on the ResNet widths 64/128/256/512; anchors: side of the
    pooled token grid per stream (8 -> 64 tokens each); n_layer, n_head, mlp_ratio,
    dropout: the GPT fusion blocks; head_dims: the MLP after the summed feature (its last
    entry is the GRU hidden size); lidar_channels: BEV channels; speed_input: whether the
    ego speed enters the fusion as TransFuser's velocity embedding (the paper: yes; off,
    the network must read how fast to go from the scene, not from how fast it goes).
    """

    name: str
    sensors: SensorResolution
    image_depth: int = 34
    lidar_depth: int = 18
    image_stage_layers: tuple[int, int, int, int] | None = None
    lidar_stage_layers: tuple[int, int, int, int] | None = None
    width: float = 1.0
    anchors: int = 8
    n_layer: int = 8
    n_head: int = 4
    mlp_ratio: int = 4
    dropout: float = 0.1
    head_dims: tuple[int, ...] = (256, 128, 64)
    lidar_channels: int = 2
    num_waypoints: int = NUM_WAYPOINTS
    speed_input: bool = True

    def __post_init__(self) -> None:
        self._check_types()
        for depth in (self.image_depth, self.lidar_depth):
            if depth not in RESNET_DEPTHS:
                raise ValueError(f"ResNet depth {depth} not in {sorted(RESNET_DEPTHS)}")
        for layers in (self.image_stage_layers, self.lidar_stage_layers):
            if layers is not None and len(layers) != 4:
                raise ValueError(f"stage layers {layers} must be 4 counts >= 1")
        if not 0.0 < self.width <= 4.0:
            raise ValueError(f"width {self.width} outside (0, 4]")
        for channels in self.stage_channels:
            if channels % self.n_head:
                raise ValueError(f"stage width {channels} not divisible by {self.n_head} heads")
        smallest_map = min(self.sensors.camera_px, self.sensors.bev_px) // 32
        if self.anchors < 1 or self.anchors > smallest_map:
            raise ValueError(
                f"anchors {self.anchors} must lie in 1..{smallest_map} (the last stage's map "
                f"side at {min(self.sensors.camera_px, self.sensors.bev_px)} px input)"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout {self.dropout} outside [0, 1)")
        if not self.head_dims or min(self.head_dims) < 2:
            raise ValueError(f"head_dims {self.head_dims} must be non-empty, entries >= 2")

    def _check_types(self) -> None:
        """Whole numbers where the network needs counts, within bounds no CPU or GPU could
        exceed by much (a typo of 1e7 layers would try to allocate terabytes), finite
        widths and rates; ValueError naming the field."""
        counts = {"image_depth": (self.image_depth, 152), "lidar_depth": (self.lidar_depth, 152),
                  "anchors": (self.anchors, 64), "n_layer": (self.n_layer, MAX_COUNT),
                  "n_head": (self.n_head, MAX_COUNT), "mlp_ratio": (self.mlp_ratio, 16),
                  "lidar_channels": (self.lidar_channels, 16),
                  "num_waypoints": (self.num_waypoints, NUM_WAYPOINTS)}
        for key in ("image_stage_layers", "lidar_stage_layers"):
            for i, value in enumerate(getattr(self, key) or ()):
                counts[f"{key}[{i}]"] = (value, MAX_COUNT)
        for i, value in enumerate(self.head_dims):
            counts[f"head_dims[{i}]"] = (value, MAX_HEAD_DIM)
        for key, (value, most) in counts.items():
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise ValueError(f"model config {key} must be a whole number, got {value!r}")
            if not 1 <= value <= most:
                raise ValueError(f"model config {key} {value} outside 1..{most}")
        if len(self.head_dims) > MAX_COUNT:
            raise ValueError(f"model config head_dims has {len(self.head_dims)} entries, at "
                             f"most {MAX_COUNT}")
        for key in ("width", "dropout"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int | float) or \
                    not math.isfinite(value):
                raise ValueError(f"model config {key} must be a number, got {value!r}")
        if not isinstance(self.name, str) or not isinstance(self.speed_input, bool):
            raise ValueError("model config name must be a string and speed_input true or false")
        if self.num_waypoints != NUM_WAYPOINTS:
            raise ValueError(f"model config num_waypoints must be {NUM_WAYPOINTS}, as many as "
                             f"the datasets label, got {self.num_waypoints}")

    @property
    def stage_channels(self) -> tuple[int, int, int, int]:
        """Channels after each of the 4 ResNet stages (64/128/256/512 times width)."""
        return scaled_widths(self.width)

    def layers(self, stream: str) -> tuple[int, int, int, int]:
        """Blocks per stage of the ``"image"`` or ``"lidar"`` encoder."""
        override = self.image_stage_layers if stream == "image" else self.lidar_stage_layers
        depth = self.image_depth if stream == "image" else self.lidar_depth
        return override if override is not None else RESNET_DEPTHS[depth]

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (str/int/float/list only), safe for ``torch.load(weights_only=True)``."""
        out = dataclasses.asdict(self)
        for key, value in out.items():
            if isinstance(value, tuple):
                out[key] = list(value)
        return out

    @staticmethod
    def from_dict(data: Mapping[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError."""
        known = {f.name for f in dataclasses.fields(ModelConfig)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown model config keys: {sorted(unknown)}")
        if "name" not in data or "sensors" not in data:
            raise ValueError("model config needs 'name' and 'sensors'")
        kwargs = dict(data)
        sensors = kwargs.pop("sensors")
        if not isinstance(sensors, Mapping):
            raise ValueError("model config 'sensors' must map camera_px and bev_px")
        for key in ("image_stage_layers", "lidar_stage_layers", "head_dims"):
            if kwargs.get(key) is not None:
                if not isinstance(kwargs[key], list | tuple):
                    raise ValueError(f"model config {key} must be a list of whole numbers")
                kwargs[key] = tuple(kwargs[key])
        return ModelConfig(sensors=SensorResolution(**sensors), **kwargs)


def preset_names() -> tuple[str, ...]:
    """Names of the presets shipped in ``model/presets``."""
    return tuple(sorted(p.stem for p in PRESET_DIR.glob("*.yaml")))


def load_preset(name_or_path: str | Path) -> ModelConfig:
    """A shipped preset by name (``"paper"``, ``"small"``) or a YAML file by path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = PRESET_DIR / f"{name_or_path}.yaml"
        if not path.is_file():
            raise ValueError(f"unknown model preset '{name_or_path}' (have {preset_names()})")
    if not path.is_file():
        raise FileNotFoundError(f"model config {path} not found")
    data = load_yaml(path)  # bounded: no aliases, no deep nesting, at most 1 MB
    if not isinstance(data, Mapping):
        raise ValueError(f"model config {path} must be a mapping")
    data = dict(data)
    data.setdefault("name", path.stem)
    try:
        return ModelConfig.from_dict(data)
    except TypeError as exc:
        raise ValueError(f"model config {path}: {exc}") from None
