"""TransFuser's forward pass for driving: a frozen graph that always runs on FORWARD_ROWS rows.

Driving runs the network on one sample (one route) or on a batch of samples from routes
driven side by side (pipeline.evaluation.lockstep). On a CPU the result of a convolution
depends, in its last bits, on the batch size it ran at (oneDNN picks its kernels by shape),
and in closed loop those bits grow into another drive. At one fixed shape it does not:
a row's result is the same whatever the other rows hold and wherever it sits (checked by
tests/test_inference.py). So every forward here runs on exactly FORWARD_ROWS rows, padded
with zeros, and a route drives the same alone or in any batch.

The graph is traced at the first forward (``torch.jit.trace`` + ``freeze``: batch norm
folded into the convolutions, oneDNN's fused kernels; 0.5 s) in channels-last layout. On
this project's 2-core CPU, one thread, the ``small`` preset: eager 10.9 ms for one row and
42.9 ms for 8; frozen channels-last 6.5 ms for 1 row, 9.1 for 2, 14.0 for 4 (3.5 ms a
row), 25.0 for 8 (3.1 ms a row). Four rows keep nearly all of the batching gain while a
lone route pays 14 ms, not 25.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt
import torch

from model.agents import NetInput, check_input
from model.config import ModelConfig
from model.inputs import camera_to_input
from model.transfuser import TransFuser

FORWARD_ROWS = 4  # rows of every driving forward pass (a batch is split or padded to it)


class WaypointNet:
    """Waypoints (num_waypoints, 2) [m] ego frame for any number of :class:`NetInput`,
    FORWARD_ROWS rows per forward pass. The graph is built at the first call."""

    def __init__(self, model: TransFuser) -> None:
        self.config: ModelConfig = model.config
        self._model = model
        self._graph: Callable[..., torch.Tensor] | None = None

    def predict(self, samples: Sequence[NetInput]) -> list[npt.NDArray[np.float64]]:
        for sample in samples:
            check_input(sample, self.config)
        out: list[npt.NDArray[np.float64]] = []
        for start in range(0, len(samples), FORWARD_ROWS):
            chunk = samples[start:start + FORWARD_ROWS]
            rows = self._forward(*_pack(chunk, self.config))
            out.extend(rows[i].numpy().astype(np.float64) for i in range(len(chunk)))
        return out

    def _forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        if self._graph is None:
            self._graph = _freeze(self._model, inputs)
        with torch.inference_mode():
            return self._graph(*inputs)


def _freeze(model: TransFuser, example: tuple[torch.Tensor, ...]) -> Callable[..., torch.Tensor]:
    """The model's eval-mode graph at FORWARD_ROWS rows, channels-last, frozen. torch 2.13
    marks TorchScript deprecated in favour of torch.compile, which takes about a minute
    per process here (each evaluation worker would pay it); where TorchScript is gone the
    channels-last eager model runs instead (about 30 % slower, as deterministic)."""
    net = copy.deepcopy(model).eval().to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # fixed shapes by design
        warnings.simplefilter("ignore", DeprecationWarning)
        try:
            return torch.jit.freeze(torch.jit.trace(net, example, check_trace=False))
        except (AttributeError, RuntimeError, NotImplementedError):
            return net


def _pack(chunk: Sequence[NetInput], config: ModelConfig) -> tuple[torch.Tensor, ...]:
    """Up to FORWARD_ROWS samples as the forward's four tensors, zero rows after them."""
    res = config.sensors
    image = np.zeros((FORWARD_ROWS, 3, res.camera_px, res.camera_px), np.float32)
    lidar = np.zeros((FORWARD_ROWS, config.lidar_channels, res.bev_px, res.bev_px), np.float32)
    target = np.zeros((FORWARD_ROWS, 2), np.float32)
    speed = np.zeros(FORWARD_ROWS, np.float32)
    for i, sample in enumerate(chunk):
        image[i] = camera_to_input(sample.camera)
        lidar[i] = sample.lidar_bev
        target[i] = sample.target_point
        speed[i] = sample.speed_mps
    channels_last = torch.channels_last
    return (torch.from_numpy(image).contiguous(memory_format=channels_last),
            torch.from_numpy(lidar).contiguous(memory_format=channels_last),
            torch.from_numpy(target), torch.from_numpy(speed))
