"""``python -m pipeline bench sim``: steps/s through the bridge vs bare libsumo.

Both runs use the same net, seed and demand (the same seeded background vehicles and
walkers, respawned on arrival). The bridge run adds the co-simulated ego and builds a
full snapshot every tick, and then again with a snapshot of the actors within REGION_M
of the ego (what the collector's and evaluator's readers ask for); the bare run only
calls ``simulationStep`` and replaces arrivals. The bare run happens in a subprocess
(libsumo allows one simulation per process). Each kind of run is made twice, and each
figure is the fastest of the same number of timed parts (:func:`measure`). Overhead =
bare steps/s / bridge steps/s (target <= 1.5).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import dataclass

import libsumo
import numpy as np
from tqdm import tqdm

from sumo_bridge.session import Session, SessionConfig, resolve_net, sumo_args
from sumo_bridge.snapshot import ActorRegion, Control, EgoState, Interest
from sumo_bridge.traffic import Traffic

WARMUP_S = 10.0  # simulated seconds before timing starts (initial insertions)
EGO_CRUISE_MPS = 6.0
CHUNKS = 6  # timed parts per run; the fastest counts
REGION_M = 60.0  # the expert's reach at about the bench's cruise speed (pipeline.expert.agent)


def _ticks(seconds: float, step_s: float) -> int:
    return max(1, round(seconds / step_s))


def bridge_steps_per_s(config: SessionConfig, seconds: float, region_m: float | None = None
                       ) -> tuple[float, int]:
    """Steps/s of Session.step with the ego cruising and a snapshot each tick, of every
    actor or (``region_m``) of those within that many metres of the ego; actor count."""
    interest = None if region_m is None else _around_ego(region_m)
    with Session(config) as sim:
        lane = max((ln for ln in sim.geometry.lanes if not ln.internal),
                   key=lambda ln: ln.length_m)
        snap = sim.add_ego(lane.id, 1.0, (lane.edge_id,))
        for _ in range(_ticks(WARMUP_S, config.step_s)):
            snap = sim.step(_cruise(snap.ego.speed_mps if snap.ego else 0.0))
        chunks = []
        with tqdm(total=_ticks(seconds, config.step_s), desc="bridge", unit="step",
                  leave=False) as bar:
            for n in _chunks(_ticks(seconds, config.step_s)):
                start = time.process_time()
                for _ in range(n):
                    snap = sim.step(_cruise(snap.ego.speed_mps if snap.ego else 0.0), interest)
                chunks.append(n / (time.process_time() - start))
                bar.update(n)
        return max(chunks), len(snap.actors)


def _around_ego(radius_m: float) -> Interest:
    def interest(tick: int, ego: EgoState) -> ActorRegion:
        return ActorRegion.disc(ego.position, radius_m)

    return interest


def _chunks(n: int) -> list[int]:
    """Split n ticks into CHUNKS timed parts; the fastest is reported (least disturbed by
    the other processes sharing the CPU)."""
    return [n // CHUNKS + (1 if i < n % CHUNKS else 0) for i in range(CHUNKS)]


_SPEED_UP, _HOLD = Control(throttle=0.4), Control(brake=0.1)


def _cruise(speed_mps: float) -> Control:
    """The bench's driver (made once: its cost is not the bridge's)."""
    return _SPEED_UP if speed_mps < EGO_CRUISE_MPS else _HOLD


def bare_steps_per_s(config: SessionConfig, seconds: float) -> float:
    """Steps/s of plain libsumo with the same demand (run this in its own process)."""
    libsumo.start(sumo_args(resolve_net(config), config))
    try:
        traffic = Traffic(np.random.default_rng(config.seed), config.vehicle_count,
                          config.walker_count)
        chunks = []
        for n in [_ticks(WARMUP_S, config.step_s), *_chunks(_ticks(seconds, config.step_s))]:
            start = time.process_time()
            for _ in range(n):
                libsumo.simulationStep()
                traffic.replace_arrived(libsumo.simulation.getArrivedIDList(),
                                        libsumo.simulation.getArrivedPersonIDList())
            chunks.append(n / (time.process_time() - start))
        return max(chunks[1:])
    finally:
        libsumo.close()


@dataclass(frozen=True, slots=True)
class SimBench:
    """bridge_sps (every actor each tick), region_sps (the actors within REGION_M of the
    ego), bare_sps [steps/s of CPU time]; actors in the bridge's last snapshot."""

    bridge_sps: float
    region_sps: float
    bare_sps: float
    actors: int

    @property
    def overhead(self) -> float:
        return self.bare_sps / self.bridge_sps

    @property
    def region_overhead(self) -> float:
        return self.bare_sps / self.region_sps


def _bare_in_subprocess(config: SessionConfig, seconds: float) -> float:
    cmd = [sys.executable, "-m", "sumo_bridge.bench", "--town", config.town, "--seed",
           str(config.seed), "--vehicles", str(config.vehicle_count), "--seconds", str(seconds)]
    bare = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return float(json.loads(bare.stdout.strip().splitlines()[-1])["steps_per_s"])


def measure(config: SessionConfig, seconds: float) -> SimBench:
    """Each of the three runs twice, same demand, in the order bare, every actor, region,
    region, every actor, bare (bare libsumo in a subprocess, the bridge in this process);
    the faster of a kind's two runs counts. The CPU is shared: a load spike during one run
    must not pass for bridge overhead, nor hide it, and each figure is the fastest of the
    same number of equal timed parts (the fastest of more parts would favour its side)."""
    before = _bare_in_subprocess(config, seconds)
    every = [bridge_steps_per_s(config, seconds)]
    region = [bridge_steps_per_s(config, seconds, REGION_M) for _ in range(2)]
    every.append(bridge_steps_per_s(config, seconds))
    after = _bare_in_subprocess(config, seconds)
    return SimBench(max(sps for sps, _ in every), max(sps for sps, _ in region),
                    max(before, after), every[-1][1])


def run(args: argparse.Namespace) -> dict[str, float]:
    """Print bridge steps/s, bare libsumo steps/s and their ratio for ``args.town``;
    returns them by name."""
    config = SessionConfig(town=args.town, seed=args.seed, vehicles=args.vehicles)
    resolve_net(config)  # an unknown town fails here, not inside the bare run's subprocess
    result = measure(config, args.seconds)
    print(f"town {args.town}: {config.vehicle_count} vehicles, {config.walker_count} walkers "
          f"requested, {result.actors} actors in the last snapshot, {args.seconds:.0f} s "
          "simulated")
    for name, sps in (("bridge (ego + snapshot of every actor every tick)", result.bridge_sps),
                      (f"bridge (ego + snapshot of the actors within {REGION_M:.0f} m)",
                       result.region_sps),
                      ("bare libsumo (same net and demand)", result.bare_sps)):
        print(f"{name}: {sps:8.1f} steps/s (real-time factor {sps * config.step_s:.1f})")
    print(f"overhead: {result.overhead:.2f}x with every actor, {result.region_overhead:.2f}x "
          f"with the actors within {REGION_M:.0f} m (target <= 1.5x); CPU time of the "
          f"simulating process, fastest of {2 * CHUNKS} parts in two runs each")
    print("every actor: direct libsumo getters, 5 per vehicle and 4 per walker at ~0.15-0.4 "
          "us each, ~0.3 ms a tick at 180 actors; subscriptions measured slower "
          "(sumo_bridge/extract.py). Collection and evaluation read regions: each reader "
          "says which actors it looks at (sumo_bridge.snapshot.ActorRegion)")
    return {"bridge_steps_per_s": result.bridge_sps, "region_steps_per_s": result.region_sps,
            "bare_steps_per_s": result.bare_sps, "overhead": result.overhead,
            "region_overhead": result.region_overhead}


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
