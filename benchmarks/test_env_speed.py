"""Rendered env steps per second (rgb 64x64) against the raw simulator, in the same run.

    .venv/bin/python -m pytest benchmarks/ -n 0 --benchmark-enable --benchmark-group-by=param:env \
        --benchmark-columns=mean,ops

For each simulator and robot variant, three numbers on the same scene (``push``):
- ``env``: one ``ReplanGoalEnv.step`` (IK, PD targets, physics substeps, render, goal bookkeeping);
- ``raw``: the raw simulator's own calls for the same work, without our code in between: the
  same joint targets the env sends (recorded from it beforehand), ``substeps`` physics steps and
  one camera image. (A raw loop that never moves the arm would flatter the simulator: a resting
  arm is cheaper to solve.)
- the ratio env/raw is the wrapper's overhead (target <= 1.15x); pytest-benchmark's ``ops`` column
  is steps per second. Nothing here is asserted: speed is measured, not tested.
"""

from __future__ import annotations

import itertools

import numpy as np
import pybullet
import pytest

import sims
from sims.backend import JOINT_NAMES
from sims.sapien_backend import CAMERA_UID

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


@pytest.fixture(scope="module")
def joint_targets(env):
    """The joint targets the env sends for one episode of the benchmark's actions."""
    env.reset(seed=0)
    targets = []
    for action in _actions(env.scene.horizon):
        env.step(action)
        targets.append(env.physics.get_state().joint_targets)
    env.reset(seed=0)
    return targets


def _actions(n=10_000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)


def test_env_step(benchmark, env):
    actions = iter(_actions())

    def step():
        obs, _, _, truncated, _ = env.step(next(actions))
        if truncated:
            env.reset()

    benchmark.extra_info["what"] = "env.step (rgb 64x64)"
    benchmark(step)


def test_raw_simulator_step_and_render(benchmark, env, joint_targets):
    backend = env.physics
    targets = itertools.cycle(joint_targets)
    substeps = env.scene.physics.substeps
    benchmark.extra_info["what"] = f"raw: {substeps} physics steps + one camera image"
    if env.sim == "pybullet":
        client, cam = backend._client, backend.camera
        robot, joint_ids, forces = backend.bodies["robot"], backend._joint_ids, backend._forces

        def raw():
            client.setJointMotorControlArray(robot, joint_ids, pybullet.POSITION_CONTROL,
                                             targetPositions=next(targets).tolist(), forces=forces)
            for _ in range(substeps):
                client.stepSimulation()
            client.getCameraImage(cam.width, cam.height, backend._view, backend._proj,
                                  renderer=pybullet.ER_TINY_RENDERER, flags=pybullet.ER_NO_SEGMENTATION_MASK,
                                  **backend._light)
    else:
        ms_env = backend.maniskill_env
        camera = ms_env.scene.sensors[CAMERA_UID].camera
        (articulation,) = ms_env.scene.sub_scenes[0].get_all_articulations()
        active = articulation.get_active_joints()  # SAPIEN's own joints, named <scene>-<robot>_<joint>
        joints = [next(j for j in active if j.name.endswith("_" + name)) for name in JOINT_NAMES]

        def raw():
            for joint, target in zip(joints, next(targets)):
                joint.set_drive_target(float(target))
            for _ in range(substeps):
                ms_env.scene.step()
            ms_env.scene.update_render(update_sensors=True, update_human_render_cameras=False)
            camera.take_picture()
            camera.get_picture(["Color"])

    benchmark(raw)
