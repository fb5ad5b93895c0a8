"""TransFuser (Prakash, Chitta, Geiger, CVPR 2021) as ../shared/REFERENCE.md describes it.

Inputs: image (B, 3, Hc, Wc) ImageNet-normalised RGB (see :mod:`model.inputs`); lidar
(B, 2, Hb, Wb) BEV counts / 5; target_point (B, 2) [m] ego frame (x forward, y left);
speed (B,) [m/s]. Output: waypoints (B, 4, 2) [m] ego frame, 0.5 s apart.

After each of the 4 ResNet stages both feature maps are average-pooled to anchors x
anchors, fused by a GPT over the 2 * anchors^2 tokens, upsampled back and added to each
stream. The final maps are globally pooled, summed, passed through an MLP and decoded
autoregressively by a GRU cell fed with the current waypoint plus the target point.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from model.config import ModelConfig
from model.resnet import BasicBlock, ResNet

LINEAR_INIT_STD = 0.02  # GPT initialisation (minGPT / TransFuser)
_KEEP_SCALE = 2 ** 32  # a mask's random numbers are uint32: keep where u >= p * 2^32


def keep_mask(shape: torch.Size, p: float, dtype: torch.dtype) -> torch.Tensor:
    """Inverted dropout's mask of ``shape`` on the CPU: 1 / (1 - p) where a unit is kept
    (probability 1 - p, to 2^-32), 0 where it drops, in ``dtype``.

    torch draws its CPU random numbers one at a time from one Mersenne Twister, about 8 ns
    a number; a ``small`` training step draws 2.3 M of them for its 28 masks, about 10 % of
    the step. numpy's SFC64 hands out 64 random bits in about 2 ns, two of a mask's numbers.
    Each mask's SFC64 is seeded by one draw from torch's default generator, so
    ``torch.manual_seed`` fixes every mask as it fixed torch's own (a resumed epoch draws
    the same ones; each DDP rank draws its own)."""
    count = math.prod(shape)
    seed = int(torch.randint(0, 2 ** 62, (1,)).item())
    words = np.random.SFC64(seed).random_raw(-(-count // 2))  # (count / 2,) uint64
    threshold = np.uint32(min(round(p * _KEEP_SCALE), _KEEP_SCALE - 1))
    kept = (words.view(np.uint32)[:count] >= threshold).reshape(tuple(shape))
    return torch.from_numpy(kept).to(dtype).mul_(1.0 / (1.0 - p))


class Dropout(nn.Module):
    """``nn.Dropout`` (inverted, identity in eval mode) whose masks on the CPU come from
    :func:`keep_mask`; on other devices torch's own."""

    def __init__(self, p: float) -> None:
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        if x.device.type != "cpu":
            return F.dropout(x, self.p, True)
        return x * keep_mask(x.shape, self.p, x.dtype)

    def extra_repr(self) -> str:
        return f"p={self.p}"


class SelfAttention(nn.Module):
    """Multi-head self-attention over (B, T, C) tokens with attention and residual dropout."""

    def __init__(self, channels: int, n_head: int, dropout: float) -> None:
        super().__init__()
        self.n_head = n_head
        self.qkv = nn.Linear(channels, 3 * channels)
        self.proj = nn.Linear(channels, channels)
        self.attn_drop = Dropout(dropout)  # of the attention's weights
        self.resid_drop = Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, tokens, channels = x.shape
        qkv = self.qkv(x).view(batch, tokens, 3, self.n_head, channels // self.n_head)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each (B, heads, T, C / heads)
        if self.training and self.attn_drop.p > 0.0:  # written out, to drop the weights
            weights = (q @ k.transpose(-2, -1)).mul_(1.0 / math.sqrt(q.shape[-1])).softmax(-1)
            y = self.attn_drop(weights) @ v
        else:  # eval: the driving graph as exported
            y = F.scaled_dot_product_attention(q, k, v)
        y = y.transpose(1, 2).reshape(batch, tokens, channels)
        return self.resid_drop(self.proj(y))


class Block(nn.Module):
    """Pre-norm transformer block: x + attn(ln(x)), then x + mlp(ln(x))."""

    def __init__(self, channels: int, n_head: int, mlp_ratio: int, dropout: float) -> None:
        super().__init__()
        self.ln1 = nn.LayerNorm(channels)
        self.attn = SelfAttention(channels, n_head, dropout)
        self.ln2 = nn.LayerNorm(channels)
        self.mlp = nn.Sequential(
            nn.Linear(channels, mlp_ratio * channels),
            nn.ReLU(inplace=True),
            nn.Linear(mlp_ratio * channels, channels),
            Dropout(dropout),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.ln1(x))
        return x + self.mlp(self.ln2(x))


class GPTFusion(nn.Module):
    """Fuses pooled image and LiDAR maps (B, C, A, A) each into maps of the same shape.

    128 tokens at A = 8 (64 per stream), learned positional embedding, velocity embedding
    Linear(1, C) added to every token (unless the preset turns speed_input off), n_layer
    blocks, final LayerNorm.
    """

    def __init__(self, channels: int, anchors: int, cfg: ModelConfig) -> None:
        super().__init__()
        self.pos_emb = nn.Parameter(torch.zeros(1, 2 * anchors * anchors, channels))
        self.vel_emb = nn.Linear(1, channels) if cfg.speed_input else None
        self.drop = Dropout(cfg.dropout)
        self.blocks = nn.Sequential(
            *(Block(channels, cfg.n_head, cfg.mlp_ratio, cfg.dropout) for _ in range(cfg.n_layer))
        )
        self.ln_f = nn.LayerNorm(channels)
        self.apply(_init_gpt_weights)

    def forward(
        self, image: torch.Tensor, lidar: torch.Tensor, speed: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        batch, channels, height, width = image.shape
        tokens = torch.cat([image.flatten(2), lidar.flatten(2)], dim=2).transpose(1, 2)
        x = self.pos_emb + tokens
        if self.vel_emb is not None:
            x = x + self.vel_emb(speed.view(batch, 1)).unsqueeze(1)  # (B, 1, C) to all
        x = self.drop(x)
        x = self.ln_f(self.blocks(x))
        x = x.transpose(1, 2)  # (B, C, 2 * A * A)
        per_stream = height * width
        image_out = x[:, :, :per_stream].reshape(batch, channels, height, width)
        lidar_out = x[:, :, per_stream:].reshape(batch, channels, height, width)
        return image_out, lidar_out


def _init_gpt_weights(module: nn.Module) -> None:
    if isinstance(module, nn.Linear):
        nn.init.normal_(module.weight, mean=0.0, std=LINEAR_INIT_STD)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)


class FusionEncoder(nn.Module):
    """Image and LiDAR ResNets fused after every stage; returns the summed (B, C4) feature."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        widths = cfg.stage_channels
        self.image_encoder = ResNet(BasicBlock, cfg.layers("image"), widths, in_chans=3)
        self.lidar_encoder = ResNet(BasicBlock, cfg.layers("lidar"), widths, cfg.lidar_channels)
        self.anchor_pool = nn.AdaptiveAvgPool2d((cfg.anchors, cfg.anchors))
        self.fusions = nn.ModuleList(GPTFusion(c, cfg.anchors, cfg) for c in widths)

    def forward(
        self, image: torch.Tensor, lidar: torch.Tensor, speed: torch.Tensor
    ) -> torch.Tensor:
        image_x = self.image_encoder.stem(image)
        lidar_x = self.lidar_encoder.stem(lidar)
        stages = zip(
            self.image_encoder.stages(), self.lidar_encoder.stages(), self.fusions, strict=True
        )
        for image_stage, lidar_stage, fusion in stages:
            image_x, lidar_x = image_stage(image_x), lidar_stage(lidar_x)
            image_f, lidar_f = fusion(self.anchor_pool(image_x), self.anchor_pool(lidar_x), speed)
            image_x = image_x + _upsample(image_f, image_x)
            lidar_x = lidar_x + _upsample(lidar_f, lidar_x)
        return image_x.mean(dim=(2, 3)) + lidar_x.mean(dim=(2, 3))


def _upsample(fused: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """Bilinear upsampling of (B, C, A, A) to the spatial size of ``like``."""
    return F.interpolate(fused, size=like.shape[-2:], mode="bilinear", align_corners=False)


class TransFuser(nn.Module):
    """The whole network: fusion encoder, MLP head and GRU waypoint decoder."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.config = cfg
        self.encoder = FusionEncoder(cfg)
        dims = (cfg.stage_channels[3], *cfg.head_dims)
        layers: list[nn.Module] = []
        for d_in, d_out in zip(dims[:-1], dims[1:], strict=True):
            layers += [nn.Linear(d_in, d_out), nn.ReLU(inplace=True)]
        self.join = nn.Sequential(*layers)
        self.decoder = nn.GRUCell(input_size=2, hidden_size=dims[-1])
        self.output = nn.Linear(dims[-1], 2)

    def forward(
        self,
        image: torch.Tensor,
        lidar: torch.Tensor,
        target_point: torch.Tensor,
        speed: torch.Tensor,
    ) -> torch.Tensor:
        """Shapes in the module docstring; returns (B, num_waypoints, 2) [m]."""
        hidden = self.join(self.encoder(image, lidar, speed))
        x = torch.zeros_like(target_point)
        waypoints = []
        for _ in range(self.config.num_waypoints):
            hidden = self.decoder(x + target_point, hidden)
            x = x + self.output(hidden)
            waypoints.append(x)
        return torch.stack(waypoints, dim=1)


def build_model(cfg: ModelConfig) -> TransFuser:
    return TransFuser(cfg)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
