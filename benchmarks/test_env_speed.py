"""Rendered env steps per second (rgb 64x64) against the raw simulator, in the same run.

    .venv/bin/python -m pytest benchmarks/ --benchmark-enable --benchmark-columns=mean,ops

For each simulator and robot variant, three numbers on the same scene (``push``):
- ``env``: one ``ReplanGoalEnv.step`` (IK, PD targets, physics substeps, render, goal bookkeeping);
- ``raw``: the raw simulator's own calls for the same work (``substeps`` physics steps + one
  camera image), without our code in between;
- the ratio env/raw is the wrapper's overhead (target <= 1.15x); pytest-benchmark's ``ops`` column
  is steps per second. Nothing here is asserted: speed is measured, not tested.
"""

from __future__ import annotations

import numpy as np
import pybullet
import pytest

import sims

SIMS = ["pybullet", "sapien"]
VARIANTS = ["light", "full"]
TASK = "push"


@pytest.fixture(scope="module", params=[(s, v) for s in SIMS for v in VARIANTS], ids=lambda p: f"{p[0]}-{p[1]}")
def env(request):
    sim, variant = request.param
    env = sims.make(TASK, sim=sim, obs_mode="rgb", robot_variant=variant)
    env.reset(seed=0)
    env.render_rgb()  # SAPIEN compiles its shaders on the first frame
    yield env
    env.close()


def _actions(n=10_000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)


def test_env_step(benchmark, env):
    actions = iter(_actions())

    def step():
        obs, _, _, truncated, _ = env.step(next(actions))
        if truncated:
            env.reset()

    benchmark.group = f"{env.sim}-{env.scene.robot.variant}"
    benchmark.extra_info["what"] = "env.step (rgb 64x64)"
    benchmark(step)


def test_raw_simulator_step_and_render(benchmark, env):
    backend = env.physics
    substeps = env.scene.physics.substeps
    benchmark.group = f"{env.sim}-{env.scene.robot.variant}"
    benchmark.extra_info["what"] = f"raw: {substeps} physics steps + one camera image"
    if env.sim == "pybullet":
        client, cam = backend._client, backend.camera

        def raw():
            for _ in range(substeps):
                client.stepSimulation()
            client.getCameraImage(cam.width, cam.height, backend._view, backend._proj,
                                  renderer=pybullet.ER_TINY_RENDERER, flags=pybullet.ER_NO_SEGMENTATION_MASK,
                                  **backend._light)
    else:
        ms_env = backend.maniskill_env
        camera = backend._sensor.camera

        def raw():
            for _ in range(substeps):
                ms_env.scene.step()
            ms_env.scene.update_render(update_sensors=True, update_human_render_cameras=False)
            camera.take_picture()
            camera.get_picture(["Color"])

    benchmark(raw)
