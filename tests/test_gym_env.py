"""The Gymnasium environment: Gymnasium's own checker passes, reset(seed) replays an
episode bit for bit, the reward and info follow the route monitor, and it runs in
AsyncVectorEnv worker processes."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import REPO

gymnasium = pytest.importorskip("gymnasium")

pytestmark = pytest.mark.sumo


def _steer_to_target(obs) -> np.ndarray:
    tp = obs["target_point"]
    steer = float(np.clip(np.arctan2(tp[1], tp[0]) * 1.5, -1.0, 1.0))
    speed = float(np.asarray(obs["speed"]).reshape(-1)[0])
    return np.array([steer, 0.5 if speed < 5.0 else 0.0, 0.0], np.float32)


def test_the_default_environment_passes_gymnasiums_checker():
    from gymnasium.utils.env_checker import check_env

    import pipeline.gym  # noqa: F401  (registers sumodrive/Route-v0)

    env = gymnasium.make("sumodrive/Route-v0", privileged=True, render_mode="rgb_array")
    check_env(env.unwrapped)
    obs, info = env.reset(seed=3)
    assert set(obs) == {"camera", "lidar_bev", "speed", "target_point", "command", "ego",
                        "actors"}
    assert obs["camera"].shape == (128, 128, 3) and info["route_completion"] == 0.0
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
    env.close()


def test_reset_with_a_seed_replays_the_episode_and_the_reward_is_route_progress():
    from pipeline.gym.env import RouteEnv

    env = RouteEnv(agent_sensors=(), vehicles=0, pedestrians=0, scenario_rate=0.0)

    def episode(seed: int, ticks: int = 300):
        obs, _ = env.reset(seed=seed)
        trace, total = [], 0.0
        for _ in range(ticks):
            obs, reward, terminated, truncated, info = env.step(_steer_to_target(obs))
            total += reward
            trace.append((obs["target_point"].tobytes(), reward))
            if terminated or truncated:
                break
        return trace, total, info

    first, total, info = episode(5)
    again, _, _ = episode(5)
    assert first == again
    length = env._rollout.route.length_m
    # the return is the metres of route completed less those driven outside the route's
    # lanes (where the aim at the target cuts a corner) and the penalties of its events
    done_m = info["route_completion"] / 100.0 * length
    charged = sum(env.penalties.get(e.kind.value, 0.0) for e in env._monitor.events)
    assert total == pytest.approx(done_m - env._monitor.outside_m - charged, rel=1e-6)
    assert info["route_completion"] > 10.0
    env.close()


def test_penalties_are_charged_per_infraction_and_configurable():
    from pipeline.gym.env import DEFAULT_PENALTIES, RouteEnv

    assert DEFAULT_PENALTIES["collision_pedestrian"] == 50.0
    assert DEFAULT_PENALTIES["red_light"] == 30.0
    with pytest.raises(ValueError, match="unknown infraction kind 'speeding'"):
        RouteEnv(penalties={"speeding": 1.0})
    env = RouteEnv(agent_sensors=(), penalties={"route_deviation": 7.0})
    obs, _ = env.reset(seed=0)
    charged = {}
    for _ in range(600):  # full throttle in a wide left curve: off the road, into a wall
        obs, reward, terminated, truncated, info = env.step(np.array([0.1, 1.0, 0.0], np.float32))
        for kind in info["infractions"]:
            charged.setdefault(kind, reward)
        if terminated or truncated:
            break
    assert terminated and not truncated and info["end_reason"] == "route_deviation"
    # off the route's lanes no progress counts: an infraction's tick earns its penalty
    assert charged == {"collision_static": -35.0, "route_deviation": -7.0}
    env.close()


def test_waypoint_actions_drive_through_the_pid_controllers():
    from pipeline.gym.env import RouteEnv

    env = RouteEnv(agent_sensors=("lidar_bev",), action_type="waypoints", vehicles=0,
                   pedestrians=0, scenario_rate=0.0)
    obs, _ = env.reset(seed=1)
    assert "camera" not in obs and obs["lidar_bev"].shape == (2, 128, 128)
    ahead = np.array([[1.5, 0.0], [3.0, 0.0], [4.5, 0.0], [6.0, 0.0]], np.float32)
    for _ in range(60):
        obs, *_ = env.step(ahead)
    assert obs["speed"][0] > 1.5  # asked for 3 m/s
    env.close()


def test_it_runs_in_async_vector_env_workers():
    envs = gymnasium.make_vec("pipeline.gym:sumodrive/Route-v0", num_envs=2,
                              vectorization_mode="async",
                              vector_kwargs={"context": "spawn"}, agent_sensors=())
    try:
        obs, infos = envs.reset(seed=[0, 1])
        assert obs["speed"].shape == (2, 1)
        actions = np.array([[0.0, 0.5, 0.0]] * 2, np.float32)
        for _ in range(20):
            obs, rewards, terminated, truncated, infos = envs.step(actions)
        assert rewards.shape == (2,) and np.all(obs["speed"][:, 0] > 0.0)
    finally:
        envs.close()


def test_the_readme_example_steps_1000_ticks(tmp_path):
    import re
    import subprocess
    import sys

    text = (REPO / "README.md").read_text()
    code = re.search(r"<!-- example-gym -->\n```python\n(.*?)```", text, re.S)
    assert code is not None, "the README lost its Gymnasium example"
    script = tmp_path / "gym_example.py"
    script.write_text(code.group(1))
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          cwd=REPO, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "1000 ticks" in done.stdout
