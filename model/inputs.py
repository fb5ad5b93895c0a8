"""Turning recorded or rendered sensor arrays into network inputs, in one place for the
dataset and the driving agent.

ImageNet normalisation is applied to RGB values scaled to 0..1, as the statistics were
computed. TransFuser's cvpr2021 code applies mean/std to raw 0..255 values
(``normalize_imagenet``), which shifts the inputs by ~0.5 and scales by ~255; we do it
right. The LiDAR BEV is stored as point counts clipped to 0..5 and fed as count / 5.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import torch

IMAGENET_MEAN = (0.485, 0.456, 0.406)  # torchvision ImageNet statistics, RGB on 0..1
IMAGENET_STD = (0.229, 0.224, 0.225)
BEV_COUNT_CLIP = 5.0  # TransFuser: per-cell point count clipped at 5, divided by 5

_MEAN = np.asarray(IMAGENET_MEAN, np.float32).reshape(3, 1, 1)
_STD = np.asarray(IMAGENET_STD, np.float32).reshape(3, 1, 1)
# The normalised value of every byte per channel, by the same float32 steps as
# (v / 255 - mean) / std on a whole image: a lookup gives the very same numbers, 2.5x
# faster for one 128 px image and 6x for a batch (no float passes over the image).
_CAMERA_LUT = ((np.arange(256, dtype=np.float32)[None, :] / 255.0 - _MEAN.reshape(3, 1))
               / _STD.reshape(3, 1)).astype(np.float32)


def camera_to_input(camera: npt.NDArray[np.uint8],
                    out: npt.NDArray[np.float32] | None = None) -> npt.NDArray[np.float32]:
    """(..., H, W, 3) uint8 RGB -> (..., 3, H, W) float32, ImageNet-normalised on 0..1
    (written into ``out`` when given)."""
    if camera.dtype != np.uint8 or camera.shape[-1] != 3:
        raise ValueError(f"camera must be (..., H, W, 3) uint8, got {camera.shape} {camera.dtype}")
    if out is None:
        out = np.empty((*camera.shape[:-3], 3, *camera.shape[-3:-1]), np.float32)
    for channel in range(3):
        np.take(_CAMERA_LUT[channel], camera[..., channel], out=out[..., channel, :, :])
    return out


def bev_counts_to_input(counts: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
    """(..., 2, H, W) uint8 clipped point counts 0..5 -> float32 in [0, 1]."""
    clipped = np.minimum(counts.astype(np.float32), np.float32(BEV_COUNT_CLIP))
    return (clipped / np.float32(BEV_COUNT_CLIP)).astype(np.float32, copy=False)


def batch_inputs(
    camera: npt.NDArray[np.float32],
    lidar: npt.NDArray[np.float32],
    target_point: npt.NDArray[np.floating],
    speed_mps: npt.NDArray[np.floating] | float,
) -> dict[str, torch.Tensor]:
    """One sample (no batch axis) of prepared arrays -> a batch of one as tensors."""
    return {
        "image": torch.from_numpy(np.ascontiguousarray(camera, np.float32))[None],
        "lidar": torch.from_numpy(np.ascontiguousarray(lidar, np.float32))[None],
        "target_point": torch.tensor(np.asarray(target_point, np.float32))[None],
        "speed": torch.tensor([float(speed_mps)], dtype=torch.float32),
    }
