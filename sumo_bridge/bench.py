"""``python -m pipeline bench sim``: steps/s through the bridge vs bare libsumo.

Both runs use the same net, seed and demand (the same seeded background vehicles and
walkers, respawned on arrival). The bridge run adds the co-simulated ego and builds a
full snapshot every tick; the bare run only calls ``simulationStep`` and replaces
arrivals. The bare run happens in a subprocess (libsumo allows one simulation per
process). Overhead = bare steps/s / bridge steps/s (target <= 1.5).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import libsumo
import numpy as np
from tqdm import tqdm

from sumo_bridge.session import Session, SessionConfig, resolve_net, sumo_args
from sumo_bridge.snapshot import Control
from sumo_bridge.traffic import Traffic

WARMUP_S = 10.0  # simulated seconds before timing starts (initial insertions)
EGO_CRUISE_MPS = 6.0


def _ticks(seconds: float, step_s: float) -> int:
    return max(1, round(seconds / step_s))


def bridge_steps_per_s(config: SessionConfig, seconds: float) -> tuple[float, int]:
    """Steps/s of Session.step with the ego cruising and a snapshot each tick; actor count."""
    with Session(config) as sim:
        lane = max((ln for ln in sim.geometry.lanes if not ln.internal),
                   key=lambda ln: ln.length_m)
        snap = sim.add_ego(lane.id, 1.0, (lane.edge_id,))
        for _ in range(_ticks(WARMUP_S, config.step_s)):
            snap = sim.step(_cruise(snap.ego.speed_mps if snap.ego else 0.0))
        n = _ticks(seconds, config.step_s)
        start = time.process_time()
        for _ in tqdm(range(n), desc="bridge", unit="step", leave=False):
            snap = sim.step(_cruise(snap.ego.speed_mps if snap.ego else 0.0))
        elapsed = time.process_time() - start
        return n / elapsed, len(snap.actors)


def _cruise(speed_mps: float) -> Control:
    return Control(throttle=0.4) if speed_mps < EGO_CRUISE_MPS else Control(brake=0.1)


def bare_steps_per_s(config: SessionConfig, seconds: float) -> float:
    """Steps/s of plain libsumo with the same demand (run this in its own process)."""
    libsumo.start(sumo_args(resolve_net(config), config))
    try:
        traffic = Traffic(np.random.default_rng(config.seed), config.vehicle_count,
                          config.walker_count)
        n_warm, n = _ticks(WARMUP_S, config.step_s), _ticks(seconds, config.step_s)
        start = 0.0
        for i in range(n_warm + n):
            if i == n_warm:
                start = time.process_time()
            libsumo.simulationStep()
            traffic.replace_arrived(libsumo.simulation.getArrivedIDList(),
                                    libsumo.simulation.getArrivedPersonIDList())
        return n / (time.process_time() - start)
    finally:
        libsumo.close()


def run(args: argparse.Namespace) -> None:
    """Print bridge steps/s, bare libsumo steps/s and their ratio for ``args.town``."""
    config = SessionConfig(town=args.town, seed=args.seed, vehicles=args.vehicles)
    cmd = [sys.executable, "-m", "sumo_bridge.bench", "--town", args.town, "--seed",
           str(args.seed), "--vehicles", str(args.vehicles), "--seconds", str(args.seconds)]
    bare = subprocess.run(cmd, check=True, capture_output=True, text=True)
    bare_sps = json.loads(bare.stdout.strip().splitlines()[-1])["steps_per_s"]
    bridge_sps, actors = bridge_steps_per_s(config, args.seconds)
    sim_s = args.seconds
    print(f"town {args.town}: {config.vehicle_count} vehicles, {config.walker_count} walkers "
          f"requested, {actors} actors in the last snapshot, {sim_s:.0f} s simulated")
    print(f"bridge (ego + snapshot every tick): {bridge_sps:8.1f} steps/s "
          f"(real-time factor {bridge_sps * config.step_s:.1f})")
    print(f"bare libsumo (same net and demand): {bare_sps:8.1f} steps/s "
          f"(real-time factor {bare_sps * config.step_s:.1f})")
    print(f"overhead: {bare_sps / bridge_sps:.2f}x (target <= 1.5x)")


def main() -> None:
    parser = argparse.ArgumentParser(description="bare libsumo steps/s (bench subprocess)")
    parser.add_argument("--town", required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--vehicles", type=int, default=120)
    parser.add_argument("--seconds", type=float, default=30.0)
    a = parser.parse_args()
    config = SessionConfig(town=a.town, seed=a.seed, vehicles=a.vehicles)
    print(json.dumps({"steps_per_s": bare_steps_per_s(config, a.seconds)}))


if __name__ == "__main__":
    main()
