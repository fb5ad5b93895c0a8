"""Checkpoints: plain dicts of tensors, strings and numbers, written atomically and loadable
with ``torch.load(path, weights_only=True)`` (no pickled classes).

Layout (``sumodrive-checkpoint/1``): format, model_config (ModelConfig.to_dict()), model
(state dict), epoch (1-based), metrics (list of per-epoch dicts); the resumable ``last.pt``
also holds optimizer (state dict) and train_config (plain dict).
"""

from __future__ import annotations

import pickle
import re
from pathlib import Path
from typing import Any

import torch

from model.config import ModelConfig
from model.errors import CheckpointError
from model.transfuser import TransFuser, build_model
from networks.files import replace_into, temporary_sibling

FORMAT = "sumodrive-checkpoint/1"
REQUIRED_KEYS = ("format", "model_config", "model", "epoch")


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """``torch.save`` to a temporary file beside ``path``, then rename it in place. A write
    that fails (a full disk: torch reports it as a RuntimeError of its zip writer) raises
    CheckpointError naming the file; nothing half-written is left behind."""
    tmp = temporary_sibling(path)
    try:
        torch.save({"format": FORMAT, **payload}, tmp)
        replace_into(tmp, path)
    except RuntimeError as exc:
        raise CheckpointError(f"cannot write checkpoint {path}: "
                              f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                              ) from None
    finally:
        tmp.unlink(missing_ok=True)


def _load_failure(exc: Exception) -> str:
    """One line on why torch.load failed: its zip reader's first sentence (a truncated
    file), the global a weights-only load refused, or the error's type (pickle's
    fallback parser on foreign bytes). Never torch's advice to load the file unsafely."""
    text = str(exc).strip()
    if isinstance(exc, pickle.UnpicklingError):
        refused = re.search(r"Unsupported global: GLOBAL (\S+)", text)
        return f"it holds {refused.group(1)}, which a weights-only load refuses" if refused \
            else "not a weights-only torch file"
    if isinstance(exc, RuntimeError) and text:
        return text.splitlines()[0].split(". ")[0]
    return f"not a weights-only torch file ({type(exc).__name__})"


def load_checkpoint(path: Path | str) -> dict[str, Any]:
    """The checkpoint dict; CheckpointError (one line) when missing, corrupt or foreign."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except OSError as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc.strerror or exc}") from None
    except Exception as exc:  # foreign bytes raise whatever torch's or pickle's parser hits
        raise CheckpointError(f"checkpoint {path} is corrupt or not a torch file: "
                              f"{_load_failure(exc)}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path} is not a {FORMAT} checkpoint")
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {missing}")
    return data


def model_from_checkpoint(data: dict[str, Any], path: Path | str) -> TransFuser:
    """Build the network the checkpoint describes and load its weights."""
    try:
        cfg = ModelConfig.from_dict(data["model_config"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path}: bad model config: {exc}") from None
    model = build_model(cfg)
    load_weights(model, data["model"], path)
    return model


def load_weights(model: torch.nn.Module, state: Any, path: Path | str) -> None:
    """Load a state dict, turning key or shape mismatches into one CheckpointError line."""
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {path}: 'model' is not a state dict")
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise CheckpointError(
            f"checkpoint {path} does not match the model: {len(missing)} missing "
            f"(e.g. {missing[:1]}), {len(unexpected)} unexpected (e.g. {unexpected[:1]}) tensors"
        )
    for key, tensor in expected.items():
        if not isinstance(state[key], torch.Tensor):
            raise CheckpointError(f"checkpoint {path}: {key} is a {type(state[key]).__name__}, "
                                  "not a tensor")
        if tuple(state[key].shape) != tuple(tensor.shape):
            raise CheckpointError(
                f"checkpoint {path} does not match the model: {key} is "
                f"{tuple(state[key].shape)}, the model has {tuple(tensor.shape)}"
            )
        if state[key].is_floating_point() and not bool(torch.isfinite(state[key]).all()):
            raise CheckpointError(f"checkpoint {path}: {key} holds NaN or inf (a diverged run?)")
    model.load_state_dict(state)


def load_model(path: Path | str) -> tuple[TransFuser, dict[str, Any]]:
    """(network in eval mode, checkpoint dict) from a checkpoint file."""
    data = load_checkpoint(path)
    model = model_from_checkpoint(data, path)
    model.eval()
    return model, data
