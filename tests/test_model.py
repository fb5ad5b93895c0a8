"""TransFuser presets: shape, finiteness, backward pass, config validation, normalisation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from model.config import ModelConfig, SensorResolution, load_preset, preset_names
from model.inputs import bev_counts_to_input, camera_to_input
from model.resnet import resnet18, resnet34
from model.transfuser import Dropout, SelfAttention, build_model, count_parameters


@pytest.mark.parametrize("name", preset_names())
def test_preset_forward_backward(name: str) -> None:
    cfg = load_preset(name)
    torch.manual_seed(0)
    model = build_model(cfg)
    batch = 1 if name == "paper" else 3
    cam, bev = cfg.sensors.camera_px, cfg.sensors.bev_px
    image = torch.randn(batch, 3, cam, cam)
    lidar = torch.rand(batch, cfg.lidar_channels, bev, bev)
    out = model(image, lidar, torch.tensor([[12.0, -3.0]] * batch), torch.full((batch,), 4.0))
    assert out.shape == (batch, 4, 2)
    assert torch.isfinite(out).all()
    out.abs().mean().backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    # the first image conv and the GRU both receive gradient: the whole graph is connected
    assert model.encoder.image_encoder.conv1.weight.grad.abs().sum() > 0
    assert model.encoder.lidar_encoder.conv1.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("speed_input", [True, False])
def test_speed_reaches_the_waypoints_only_with_speed_input(speed_input: bool) -> None:
    cfg = dataclasses.replace(load_preset("small"), speed_input=speed_input)
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    px = cfg.sensors.camera_px
    image, lidar = torch.randn(2, 3, px, px), torch.rand(2, 2, px, px)
    target = torch.tensor([[12.0, -3.0]] * 2)
    with torch.no_grad():
        slow = model(image, lidar, target, torch.zeros(2))
        fast = model(image, lidar, target, torch.full((2,), 8.0))
    assert torch.equal(slow, fast) != speed_input
    assert not load_preset("small").speed_input and load_preset("paper").speed_input


def test_presets_shipped() -> None:
    assert {"paper", "small"} <= set(preset_names())
    paper = load_preset("paper")
    assert paper.sensors == SensorResolution(256, 256)
    assert paper.stage_channels == (64, 128, 256, 512)
    assert (paper.anchors, paper.n_layer, paper.n_head) == (8, 8, 4)
    assert load_preset("small").sensors.camera_px < 256


def test_paper_sizes() -> None:
    """ResNet-34/18 bodies have 21.28M / 11.17M parameters without the classifier (the
    torchvision models have 21.80M / 11.69M including the 513K-parameter fc layer); a
    2-channel stem has 3136 fewer weights than an RGB one."""
    assert count_parameters(resnet34()) == 21_797_672 - 513_000
    assert count_parameters(resnet18(in_chans=2)) == 11_689_512 - 513_000 - 3136
    # each fusion block: 12 C^2 + 13 C weights, 8 blocks per stage, plus embeddings
    model = build_model(load_preset("paper"))
    gpt = sum(count_parameters(f) for f in model.encoder.fusions)
    expected = sum(8 * (12 * c * c + 13 * c) + 128 * c + 2 * c + 2 * c for c in (64, 128, 256, 512))
    assert gpt == expected


def test_stage_shapes_at_256() -> None:
    net = resnet34()
    x = net.stem(torch.zeros(1, 3, 256, 256))
    sizes = []
    for stage in net.stages():
        x = stage(x)
        sizes.append(tuple(x.shape[1:]))
    assert sizes == [(64, 64, 64), (128, 32, 32), (256, 16, 16), (512, 8, 8)]


def test_config_validation() -> None:
    small = load_preset("small")
    with pytest.raises(ValueError, match="anchors"):
        dataclasses.replace(small, anchors=8)  # last stage is 4 x 4 at 128 px
    with pytest.raises(ValueError, match="depth"):
        dataclasses.replace(small, image_depth=50)
    with pytest.raises(ValueError, match="heads"):
        dataclasses.replace(small, n_head=3)
    with pytest.raises(ValueError, match="unknown model preset"):
        load_preset("huge")
    assert ModelConfig.from_dict(small.to_dict()) == small


def test_imagenet_normalisation_on_unit_range() -> None:
    """A pixel equal to the ImageNet mean (0.485, 0.456, 0.406) * 255 becomes ~0; white
    becomes (1 - mean) / std = 2.249, 2.429, 2.640."""
    mean_px = np.array([[[124, 116, 104]]], np.uint8)  # round(mean * 255)
    assert np.allclose(camera_to_input(mean_px)[:, 0, 0], 0.0, atol=0.01)
    white = camera_to_input(np.full((2, 2, 3), 255, np.uint8))
    assert white.shape == (3, 2, 2)
    assert np.allclose(white[:, 0, 0], [2.2489, 2.4286, 2.6400], atol=1e-3)
    counts = np.array([0, 1, 5, 9], np.uint8)
    assert np.allclose(bev_counts_to_input(counts), [0.0, 0.2, 1.0, 1.0])


def test_the_camera_lookup_gives_the_float_steps_numbers_exactly() -> None:
    """The per-byte lookup is the same float32 arithmetic as normalising the whole image,
    for a batch too: data recorded before it trains to the same weights."""
    camera = np.random.default_rng(0).integers(0, 256, (2, 5, 7, 3), dtype=np.uint8)
    chw = np.moveaxis(camera, -1, -3).astype(np.float32) / 255.0
    mean = np.asarray([0.485, 0.456, 0.406], np.float32).reshape(3, 1, 1)
    std = np.asarray([0.229, 0.224, 0.225], np.float32).reshape(3, 1, 1)
    expected = ((chw - mean) / std).astype(np.float32)
    got = camera_to_input(camera)
    assert got.dtype == np.float32 and got.shape == (2, 3, 5, 7)
    assert np.array_equal(got, expected)


def test_dropout_drops_at_its_rate_scales_the_rest_and_follows_torch_seed() -> None:
    drop = Dropout(0.1)
    x = torch.ones(1000, 1000)
    torch.manual_seed(3)
    y = drop(x)
    dropped = (y == 0).float().mean().item()
    assert abs(dropped - 0.1) < 0.002  # 1M draws: the standard error is 0.0003
    assert torch.allclose(y[y != 0], torch.tensor(1 / 0.9))
    torch.manual_seed(3)
    assert torch.equal(drop(x), y)  # the epoch's seed fixes every mask
    assert not torch.equal(drop(x), y)  # the next mask is another one
    assert torch.equal(drop.eval()(x), x)
    # a mask's units are independent: neighbours drop together at p^2, not at p
    mask = (y == 0).float()
    assert abs((mask[:, 1:] * mask[:, :-1]).mean().item() - 0.01) < 0.001


def test_attention_dropout_drops_weights_only_in_training() -> None:
    torch.manual_seed(0)
    attention = SelfAttention(16, 4, dropout=0.5)
    x = torch.randn(2, 8, 16)
    plain = attention.eval()(x)
    attention.train()
    attention.resid_drop.p = 0.0  # the weights' dropout alone
    torch.manual_seed(1)
    dropped = attention(x)
    assert not torch.allclose(dropped, plain)
    attention.attn_drop.p = 0.0  # no dropout: the written-out path is not taken
    assert torch.allclose(attention(x), plain, atol=1e-6)
    # averaged over many masks, dropping weights at 0.5 and scaling by 2 is the attention
    attention.attn_drop.p = 0.5
    mean = torch.stack([attention(x) for _ in range(2000)]).mean(0)
    assert torch.allclose(mean, plain, atol=0.02)
