"""Rendered env steps per second against the peers' push tasks, in the same run.

    .venv/bin/python -m pytest benchmarks/test_peer_speed.py -n 0 --benchmark-enable \
        --benchmark-group-by=param:sim --benchmark-columns=mean,ops

One benchmark call is one environment step with a 64 x 64 RGB image, random actions, episodes
reset when they end, one environment, CPU physics and rendering:
- ``ours``: ``sims.make("push", sim=SIM, obs_mode="rgb")`` at the task's defaults (``light`` robot,
  25 physics substeps at 500 Hz);
- ``peer``: for SAPIEN, ManiSkill3's ``PushCube-v1`` (``obs_mode="rgb"``, ``pd_ee_delta_pos``, its
  camera at 64 x 64, ``physx_cpu``); for PyBullet, panda-gym's ``PandaPush-v3`` (``step`` then
  ``render`` at 64 x 64 with its TinyRenderer; panda-gym is the ``bench`` extra and the PyBullet
  pair is skipped without it).

Read: peer mean / ours mean within each group is how many times faster our step is. The tasks
differ in their physics (ours 25 substeps a step, PushCube 5, panda-gym 20) and scene; the point
is what a user of either gets per rendered step.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sims

SIZE = 64


def _ours(sim):
    env = sims.make("push", sim=sim, obs_mode="rgb")
    env.reset(seed=0)
    return env, env.step


def _pushcube():
    import mani_skill.envs  # noqa: F401  (registers PushCube-v1)

    env = gym.make("PushCube-v1", obs_mode="rgb", control_mode="pd_ee_delta_pos", num_envs=1,
                   sensor_configs=dict(width=SIZE, height=SIZE), sim_backend="physx_cpu")
    env.reset(seed=0)

    def step(action):
        obs, reward, terminated, truncated, info = env.step(action)
        return obs, reward, bool(terminated), bool(truncated), info

    return env, step


def _panda_push():
    pytest.importorskip("panda_gym", reason="panda-gym is the bench extra: pip install -e '.[bench]'")
    env = gym.make("PandaPush-v3", render_mode="rgb_array", render_width=SIZE, render_height=SIZE)
    env.reset(seed=0)

    def step(action):
        result = env.step(action)
        env.render()
        return result

    return env, step


PEERS = {"sapien": ("PushCube-v1", _pushcube), "pybullet": ("PandaPush-v3", _panda_push)}


@pytest.mark.parametrize("who", ["ours", "peer"])
@pytest.mark.parametrize("sim", ["sapien", "pybullet"])
def test_rendered_step_against_peer(benchmark, sim, who):
    name, make_peer = PEERS[sim]
    env, step = _ours(sim) if who == "ours" else make_peer()
    rng = np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high

    def one():
        _, _, terminated, truncated, _ = step(rng.uniform(low, high).astype(np.float32))
        if terminated or truncated:
            env.reset()

    for _ in range(5):  # the first frames compile shaders
        one()
    benchmark.extra_info["what"] = f"ours: push on {sim}" if who == "ours" else name
    benchmark(one)
    env.close()
