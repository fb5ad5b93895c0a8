"""The driving forward pass: a sample's waypoints do not depend on what else is in its
batch, so a route drives the same alone or beside others; the graph computes what the
model does. Both runtimes: ONNX Runtime (the default) and the TorchScript fallback."""

from __future__ import annotations

from typing import NoReturn

import numpy as np
import pytest
import torch

import model.inference
from model.agents import NetInput
from model.config import ModelConfig
from model.inference import FORWARD_ROWS, WaypointNet
from model.inputs import batch_inputs, camera_to_input
from model.transfuser import build_model
from tests.conftest import TINY, tiny_checkpoint


def _samples(n: int, seed: int) -> list[NetInput]:
    rng = np.random.default_rng(seed)
    return [NetInput(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8),
                     rng.random((2, 64, 64), dtype=np.float32),
                     rng.normal(0.0, 10.0, 2), float(rng.uniform(0.0, 8.0)))
            for _ in range(n)]


def _no_onnxruntime(model: object, example: object) -> NoReturn:
    raise ImportError("onnxruntime")


@pytest.fixture(scope="module", params=["onnxruntime", "torchscript"])
def net(request: pytest.FixtureRequest) -> WaypointNet:
    torch.manual_seed(0)
    built = WaypointNet(build_model(ModelConfig.from_dict(TINY)))
    with pytest.MonkeyPatch.context() as patch:
        if request.param == "torchscript":
            patch.setattr(model.inference, "_onnx_graph", _no_onnxruntime)
        built.predict(_samples(1, 9))  # builds the graph
    assert built.runtime == request.param
    return built


def test_a_sample_gets_the_same_waypoints_in_any_batch(net: WaypointNet) -> None:
    probe = _samples(1, 0)[0]
    alone = net.predict([probe])[0]
    others = _samples(2 * FORWARD_ROWS, 1)
    for size in (2, 3, FORWARD_ROWS, FORWARD_ROWS + 3, 2 * FORWARD_ROWS):
        for position in sorted({0, size // 2, size - 1}):
            batch = others[:size - 1]
            batch.insert(position, probe)
            assert np.array_equal(net.predict(batch)[position], alone), (size, position)
    # ONNX Runtime's rows match at every batch size here, so a lone route pays for one row
    assert net.single_rows == (net.runtime == "onnxruntime")


def test_rows_that_differ_alone_keep_every_forward_padded(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Where a 1-row forward gives other bits than the padded one (another CPU's kernels),
    the first forward finds it and every forward stays padded: a route still drives the
    same alone or in a batch."""
    real = model.inference._onnx_graph

    def off_by_a_bit(net: object, example: tuple[np.ndarray, ...]) -> object:
        graph = real(net, example)  # type: ignore[arg-type]
        if len(example[0]) == FORWARD_ROWS:
            return graph
        return lambda inputs: np.nextafter(graph(inputs), np.float32(np.inf))

    monkeypatch.setattr(model.inference, "_onnx_graph", off_by_a_bit)
    torch.manual_seed(0)
    net = WaypointNet(build_model(ModelConfig.from_dict(TINY)))
    probe, others = _samples(1, 0)[0], _samples(3, 1)
    alone = net.predict([probe])[0]
    assert net.runtime == "onnxruntime" and net.single_rows is False
    assert np.array_equal(net.predict([*others, probe])[-1], alone)


def test_the_graph_computes_what_the_model_does(net: WaypointNet) -> None:
    eval_model = net._model.eval()
    for sample in _samples(3, 2):
        with torch.no_grad():
            inputs = batch_inputs(camera_to_input(sample.camera), sample.lidar_bev,
                                  sample.target_point, sample.speed_mps)
            eager = eval_model(inputs["image"], inputs["lidar"], inputs["target_point"],
                               inputs["speed"])[0].numpy()
        graph = net.predict([sample])[0]
        assert graph.shape == (4, 2)
        np.testing.assert_allclose(graph, eager, rtol=0, atol=1e-4)


def test_wrong_sizes_are_named(net: WaypointNet) -> None:
    good = _samples(1, 3)[0]
    with pytest.raises(ValueError, match="camera is"):
        net.predict([NetInput(np.zeros((32, 32, 3), np.uint8), good.lidar_bev,
                              good.target_point, 0.0)])
    with pytest.raises(ValueError, match="lidar_bev is"):
        net.predict([NetInput(good.camera, np.zeros((2, 32, 32), np.float32),
                              good.target_point, 0.0)])


def test_a_checkpoints_network_is_built_once_per_process(tmp_path) -> None:
    """A worker driving group after group of one checkpoint exports its graph once; a
    rewritten file is loaded again."""
    import os

    from model.agent import load_net

    path = tiny_checkpoint(tmp_path / "tiny.pt")
    first = load_net(path)
    assert load_net(str(path)) is first
    stat = path.stat()
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    again = load_net(path)
    assert again is not first
    probe = _samples(1, 5)
    assert np.array_equal(again.predict(probe)[0], first.predict(probe)[0])
