"""Shared test fixtures."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
CARLA_MAPS = SHARED / "carla" / "maps"
CARLA_ROUTES = SHARED / "carla" / "routes"


@pytest.fixture(autouse=True, scope="session")
def _isolated_user_dirs(tmp_path_factory: pytest.TempPathFactory) -> None:
    """User towns go to a per-session temporary home; built towns keep a shared cache."""
    os.environ["SUMODRIVE_HOME"] = str(tmp_path_factory.mktemp("sumodrive_home"))
    # Tests call SUMO's executables (sumo, netgenerate, netconvert) directly: find them
    # like the library does even when the venv is not activated (as in .ci/run).
    from networks.netconvert import sumo_bin_dirs

    os.environ["PATH"] = os.pathsep.join([*sumo_bin_dirs(), os.environ.get("PATH", "")])
    os.environ.setdefault("SUMODRIVE_CACHE", str(REPO / ".cache"))


needs_shared = pytest.mark.skipif(not CARLA_MAPS.is_dir(), reason="../shared/carla is absent")


# A TransFuser small enough to drive in tests: 64 px sensors, one block per stage.
TINY = {"name": "tiny", "sensors": {"camera_px": 64, "bev_px": 64}, "width": 0.125,
        "image_stage_layers": [1, 1, 1, 1], "lidar_stage_layers": [1, 1, 1, 1],
        "anchors": 2, "n_layer": 1, "head_dims": [32, 32]}


def tiny_checkpoint(path: Path) -> Path:
    """An untrained TINY model (seed 0), saved where ``evaluate --agent`` can load it."""
    import torch

    from model.checkpoint import save_checkpoint
    from model.config import ModelConfig
    from model.transfuser import build_model

    torch.manual_seed(0)
    model = build_model(ModelConfig.from_dict(TINY))
    save_checkpoint(path, {"model_config": model.config.to_dict(), "model": model.state_dict(),
                           "epoch": 1})
    return path


def shard_arrays(root: Path) -> dict[str, dict[str, np.ndarray]]:
    """Every shard of the dataset at ``root``: file name -> key -> array."""
    out = {}
    for path in sorted((root / "shards").glob("*.npz")):
        with np.load(path) as data:
            out[path.name] = {k: data[k] for k in data.files}
    return out


def netgenerate_grid(out: Path, lanes: int, walkers: bool = True) -> Path:
    """A 4 x 4 netgenerate grid of 150 m blocks with ``lanes`` lanes per direction and
    traffic lights, written to ``out``: with sidewalks and crossings, or (``walkers``
    False) with none and roads that walkers may not use, like an imported CARLA town."""
    walk = ["--sidewalks.guess", "--crossings.guess"] if walkers else \
        ["--default.disallow", "pedestrian"]
    subprocess.run(
        ["netgenerate", "--grid", "--grid.number", "4", "--grid.length", "150", "-L",
         str(lanes), "--tls.guess", *walk, "--seed", "1", "-o", str(out)],
        check=True, capture_output=True)
    return out


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists and has not ended (a zombie has), from /proc."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"
