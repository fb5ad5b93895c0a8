"""TransFuser's forward pass for driving: fixed-shape graphs whose rows never mix.

Driving runs the network on one sample (one route) or on a batch of samples from routes
driven side by side (pipeline.evaluation.lockstep). On a CPU the result of a convolution
can depend, in its last bits, on the batch size it ran at (torch picks its kernels by
shape), and in closed loop those bits grow into another drive. At one fixed shape it does
not: a row's result is the same whatever the other rows hold and wherever it sits
(checked by tests/test_inference.py). So a forward runs on exactly FORWARD_ROWS rows,
padded with zeros, and a route drives the same alone or in any batch.

ONNX Runtime's CPU kernels give each row the same bits at every batch size (on this
project's CPU: 1, 2, 3, 4, 5, 8 and 16 rows, both presets). Where they do, a batch runs as
FORWARD_ROWS-row forwards and the rows left over as 1-row forwards, so that a route alone
pays for one row, not four (small preset: 3.7 ms against 13.8 for the padded forward, one
thread). Whether they do is checked at the first forward, on its own samples, before any
waypoint leaves: the padded forward and the 1-row forward of each sample must agree to the
bit, else every forward stays padded (the TorchScript fallback always is).

The graph is built at the first forward, from the model in eval mode, and run by ONNX
Runtime (``onnxruntime``): exported with torch's TorchScript-based ONNX exporter (about
1 s; the anchor pooling as the plain average pooling it is when the stage maps divide
into the anchors), with ONNX Runtime's graph optimisations (batch norm folded into the
convolutions, its blocked-layout CPU kernels), one thread. On this project's 2-core CPU,
the ``small`` preset, one thread, the same hour: a 4-row forward takes 11.2 ms in ONNX
Runtime against 15.2 ms for torch's frozen channels-last TorchScript graph (eager: ~20).
The ``paper`` preset runs as fast in either (1.2-1.3 s a 4-row forward, one thread); its
first forward, with the export, takes 9 s and 1.8 GB at the peak (TorchScript: 4.4 s,
1.1 GB), once per process and checkpoint.
Where ONNX Runtime is missing or the export fails, the frozen TorchScript graph runs
instead (as deterministic; its waypoints differ from ONNX Runtime's in the last bits, so
one installation drives one way).
"""

from __future__ import annotations

import contextlib
import copy
import io
import logging
import warnings
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F
from torch import nn

from model.agents import NetInput, check_input
from model.config import ModelConfig
from model.inputs import camera_to_input
from model.transfuser import TransFuser

log = logging.getLogger(__name__)

FORWARD_ROWS = 4  # rows of a driving forward pass (a batch is split to it; see above)
INPUT_NAMES = ("image", "lidar", "target_point", "speed")

Arrays = tuple[npt.NDArray[np.float32], ...]
Graph = Callable[[Arrays], npt.NDArray[np.float32]]  # packed inputs -> (rows, 4, 2)


class WaypointNet:
    """Waypoints (num_waypoints, 2) [m] ego frame for any number of :class:`NetInput`,
    in forwards of FORWARD_ROWS rows (and of 1 row where the runtime's rows never mix).
    The graphs are built at the first call; ``runtime`` then names what runs them
    ("onnxruntime" or "torchscript") and ``single_rows`` whether 1-row forwards are used."""

    def __init__(self, model: TransFuser) -> None:
        self.config: ModelConfig = model.config
        self._model = model
        self._graph: Graph | None = None  # FORWARD_ROWS rows
        self._single: Graph | None = None  # 1 row, where its rows match the padded graph's
        self.runtime: str | None = None

    @property
    def single_rows(self) -> bool | None:
        """Whether rows left over run one by one (None before the first forward)."""
        return None if self._graph is None else self._single is not None

    def predict(self, samples: Sequence[NetInput]) -> list[npt.NDArray[np.float64]]:
        for sample in samples:
            check_input(sample, self.config)
        out: list[npt.NDArray[np.float32]] = []
        for start in range(0, len(samples), FORWARD_ROWS):
            chunk = samples[start:start + FORWARD_ROWS]
            if self._graph is None:
                out.extend(self._first_forward(chunk))
            elif len(chunk) < FORWARD_ROWS and self._single is not None:
                out.extend(self._single(_pack([s], self.config, 1))[0] for s in chunk)
            else:
                rows = self._graph(_pack(chunk, self.config, FORWARD_ROWS))
                out.extend(rows[i] for i in range(len(chunk)))
        return [row.astype(np.float64) for row in out]

    def _first_forward(self, chunk: Sequence[NetInput]) -> list[npt.NDArray[np.float32]]:
        """Build the padded graph and run ``chunk`` on it; where it runs in ONNX Runtime,
        also build the 1-row graph and keep it if it gives every sample of ``chunk`` the
        same bits."""
        inputs = _pack(chunk, self.config, FORWARD_ROWS)
        self._graph, self.runtime = build_graph(self._model, inputs)
        rows = self._graph(inputs)
        if self.runtime == "onnxruntime":
            single = _onnx_graph(self._model, _pack(chunk[:1], self.config, 1))
            if all(np.array_equal(single(_pack([s], self.config, 1))[0], rows[i])
                   for i, s in enumerate(chunk)):
                self._single = single
            else:
                log.info("1-row forwards differ from padded ones here: every forward is "
                         "padded to %d rows", FORWARD_ROWS)
        return [rows[i] for i in range(len(chunk))]


def build_graph(model: TransFuser, example: Arrays) -> tuple[Graph, str]:
    """The model's eval-mode forward at the example's shape: ONNX Runtime's session where
    it can be had, else the frozen TorchScript graph; and which of the two it is."""
    try:
        return _onnx_graph(model, example), "onnxruntime"
    except ImportError:
        reason = "onnxruntime is not installed"
    except Exception as exc:  # noqa: BLE001 - any export failure falls back, named
        reason = f"{type(exc).__name__}: {exc}"
    log.warning("driving network on TorchScript, not ONNX Runtime (%s)", reason)
    return _torchscript_graph(model, example), "torchscript"


class _AnchorPool(nn.Module):
    """Adaptive average pooling to anchors x anchors where the map divides into them:
    the plain average pooling it then is, which the ONNX exporter writes with fixed
    windows (it cannot write the adaptive one from a trace)."""

    def __init__(self, anchors: int) -> None:
        super().__init__()
        self.anchors = anchors

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        height, width = int(x.shape[-2]), int(x.shape[-1])
        if height % self.anchors or width % self.anchors:
            raise ValueError(f"a {height}x{width} map does not divide into "
                             f"{self.anchors}x{self.anchors} anchors")
        kernel = (height // self.anchors, width // self.anchors)
        return F.avg_pool2d(x, kernel, kernel)


def _onnx_graph(model: TransFuser, example: Arrays) -> Graph:
    import onnxruntime as ort

    net = copy.deepcopy(model).eval()
    net.encoder.anchor_pool = _AnchorPool(model.config.anchors)  # type: ignore[assignment]
    tensors = tuple(torch.from_numpy(a) for a in example)
    buffer = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings(), \
            contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")  # tracer and deprecation notes: fixed shapes by design
        # the TorchScript exporter writes to a file object too (its hint names paths only)
        torch.onnx.export(net, tensors, buffer, input_names=list(INPUT_NAMES),  # type: ignore[arg-type]
                          output_names=["waypoints"], dynamo=False)
    options = ort.SessionOptions()
    options.intra_op_num_threads = torch.get_num_threads()
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.log_severity_level = 3  # errors only
    session = ort.InferenceSession(buffer.getvalue(), options,
                                   providers=["CPUExecutionProvider"])
    used = [INPUT_NAMES.index(i.name) for i in session.get_inputs()]  # unused ones drop out

    def run(inputs: Arrays) -> npt.NDArray[np.float32]:
        feed = {INPUT_NAMES[k]: inputs[k] for k in used}
        return np.asarray(session.run(None, feed)[0])

    return run


def _torchscript_graph(model: TransFuser, example: Arrays) -> Graph:
    """The model's eval-mode graph, channels-last, traced and frozen (batch norm folded,
    oneDNN's fused kernels; 0.5 s); where TorchScript is gone, the channels-last eager
    model (about 30 % slower, as deterministic)."""
    net = copy.deepcopy(model).eval().to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    graph: Callable[..., torch.Tensor] = net
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # fixed shapes by design
        warnings.simplefilter("ignore", DeprecationWarning)
        try:
            graph = torch.jit.freeze(torch.jit.trace(net, _tensors(example), check_trace=False))
        except (AttributeError, RuntimeError, NotImplementedError):
            pass

    def run(inputs: Arrays) -> npt.NDArray[np.float32]:
        with torch.inference_mode():
            return graph(*_tensors(inputs)).numpy()

    return run


def _tensors(inputs: Arrays) -> tuple[torch.Tensor, ...]:
    image, lidar, target, speed = (torch.from_numpy(a) for a in inputs)
    channels_last = torch.channels_last
    return (image.contiguous(memory_format=channels_last),
            lidar.contiguous(memory_format=channels_last), target, speed)


def _pack(chunk: Sequence[NetInput], config: ModelConfig, rows: int) -> Arrays:
    """Up to ``rows`` samples as a forward's four arrays of ``rows`` rows, zero rows after
    them."""
    res = config.sensors
    image = np.zeros((rows, 3, res.camera_px, res.camera_px), np.float32)
    lidar = np.zeros((rows, config.lidar_channels, res.bev_px, res.bev_px), np.float32)
    target = np.zeros((rows, 2), np.float32)
    speed = np.zeros(rows, np.float32)
    for i, sample in enumerate(chunk):
        camera_to_input(sample.camera, out=image[i])
        lidar[i] = sample.lidar_bev
        target[i] = sample.target_point
        speed[i] = sample.speed_mps
    return image, lidar, target, speed
