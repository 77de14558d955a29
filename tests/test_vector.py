"""``sims.make_vector``: N environments stepped together, and SAPIEN's batched path (issue 6).

On this CPU machine the batched SAPIEN class runs with one row (ManiSkill's CPU backend holds one
scene per process), which is the code a GPU runs with N rows; the GPU-only test at the end says
why it is skipped here.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import sims
from harness.config import ConfigError, build_config
from harness.run_folder import provenance
from sims.sapien_backend import SapienScenes
from sims.tasks import load_task, resolve_task
from sims.vector import SapienVectorEnv, resolve_sim_backend

STEPS = 25


def _rollout(envs, actions, seed=5):
    obs, _ = envs.reset(seed=[seed] * envs.num_envs)
    frames = [(obs["observation"].copy(), obs["achieved_goal"].copy(), np.stack(envs.get_attr("goal_image")))]
    for action in actions:
        obs, reward, terminated, truncated, info = envs.step(action)
        frames.append((obs["observation"].copy(), obs["achieved_goal"].copy(), reward.copy(),
                       info["object_goal_distance"].copy(), terminated.copy(), truncated.copy()))
    return frames


def test_a_one_row_sapien_batch_is_exactly_the_single_environment():
    """The batched class's phases (all rows act, one physics step, one render) give, with one row,
    the very episode ``sims.make`` gives: images, goals, rewards and infos bit for bit."""
    actions = np.random.default_rng(0).uniform(-1, 1, size=(STEPS, 1, 2)).astype(np.float32)
    batched = sims.make_vector("push", sim="sapien", num_envs=1, image_size=48, sim_backend="physx_cpu")
    assert isinstance(batched, SapienVectorEnv)
    try:
        ours = _rollout(batched, actions)
    finally:
        batched.close()
    single = SyncVectorEnv([lambda: sims.make("push", sim="sapien", image_size=48)], autoreset_mode=AutoresetMode.DISABLED)
    try:
        reference = _rollout(single, actions)
    finally:
        single.close()
    assert len(ours) == len(reference) == STEPS + 1
    for step, (a, b) in enumerate(zip(ours, reference)):
        for x, y in zip(a, b):
            assert np.array_equal(x, y), f"step {step} differs"
    assert ours[0][0].shape == (1, 48, 48, 3)
    assert not np.array_equal(ours[0][0], ours[-1][0])  # the arm moved in the image


def test_a_state_set_on_a_batch_row_is_what_it_renders_next():
    """Reads are cached until the state changes: a teleport must show in the next image and position."""
    envs = sims.make_vector("push", sim="sapien", num_envs=1, image_size=48, sim_backend="physx_cpu")
    try:
        envs.reset(seed=[1])
        env = envs.envs[0]
        before = env.render_rgb()
        puck = env.scene.movable_objects[0].name
        moved = env.state_with(ee_xyz=[0.05, 0.10, env.scene.robot.ee_height], objects={puck: [-0.10, -0.12, 0.02]})
        env.set_state(moved)
        after = env.render_rgb()
        assert not np.array_equal(before, after)
        assert np.allclose(env.object_position(puck)[:2], [-0.10, -0.12], atol=1e-5)
        assert np.allclose(env.ee_position()[:2], [0.05, 0.10], atol=2e-3)
        fresh = sims.make("push", sim="sapien", image_size=48)
        try:
            fresh.reset(seed=1)
            fresh.set_state(moved)
            assert np.array_equal(after, fresh.render_rgb())
        finally:
            fresh.close()
    finally:
        envs.close()


def test_sapien_batches_refuse_what_their_backend_cannot_do():
    scene = load_task("push")
    with pytest.raises(ValueError, match="one environment per process"):
        SapienScenes(scene, (32, 32), sim_backend="physx_cpu", num_envs=2)
    with pytest.raises(ValueError, match="unknown SAPIEN sim_backend"):
        SapienScenes(scene, (32, 32), sim_backend="physx_gpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="needs a CUDA GPU"):
            SapienScenes(scene, (32, 32), sim_backend="physx_cuda", num_envs=4)
    with pytest.raises(ValueError, match="unknown sim_backend"):
        sims.make_vector("push", sim="sapien", num_envs=2, sim_backend="cuda")
    with pytest.raises(ValueError, match="num_envs must be at least 1"):
        sims.make_vector("push", sim="pybullet", num_envs=0)


def test_auto_picks_the_gpu_only_where_there_is_one():
    assert resolve_sim_backend("auto") == ("physx_cuda" if torch.cuda.is_available() else "physx_cpu")
    assert resolve_sim_backend("physx_cpu") == "physx_cpu"


def test_a_run_records_which_sapien_backend_it_used():
    config = build_config("replan", "push", "sapien", 0, "smoke", overrides={"sim_backend": "physx_cpu"})
    scene = load_task("push")
    record = provenance(resolve_task("push"), scene, 0, "sapien", config.sim_backend)
    assert record["sim_backend"] == "physx_cpu"
    assert provenance(resolve_task("push"), scene, 0, "pybullet", "auto")["sim_backend"] is None
    with pytest.raises(ConfigError, match="sim_backend must be one of"):
        build_config("replan", "push", "sapien", 0, "smoke", overrides={"sim_backend": "gpu"})


@pytest.mark.skipif(not torch.cuda.is_available(),
                    reason="ManiSkill's physx_cuda backend needs a CUDA GPU; this machine has none "
                           "(the batched code runs here with one row, tests above)")
def test_gpu_batch_rows_are_independent_episodes():
    """Four rows on the GPU: rows reset with the same seed start alike, rows given different actions
    end apart, and each row's reward follows its own achieved goal."""
    envs = sims.make_vector("push", sim="sapien", num_envs=4, image_size=48, sim_backend="physx_cuda")
    try:
        obs, _ = envs.reset(seed=[3, 3, 4, 4])
        assert np.allclose(obs["achieved_goal"][0], obs["achieved_goal"][1], atol=1e-4)
        assert np.array_equal(obs["desired_goal"][0], obs["desired_goal"][1])
        assert not np.array_equal(obs["desired_goal"][0], obs["desired_goal"][2])
        start_ee = np.stack([env.ee_position() for env in envs.envs])
        actions = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float32)
        for _ in range(10):
            obs, reward, _, _, info = envs.step(actions)
        moved = np.stack([env.ee_position() for env in envs.envs]) - start_ee
        assert np.all(np.sign(moved[[0, 1], 0]) == [1, -1]) and np.all(np.sign(moved[[2, 3], 1]) == [1, -1])
        assert obs["observation"].shape == (4, 48, 48, 3)
        assert not np.array_equal(obs["observation"][0], obs["observation"][1])
        expected = envs.envs[0].compute_reward(obs["achieved_goal"], obs["desired_goal"], {})
        assert np.array_equal(reward, expected)
        with pytest.raises(RuntimeError, match="step them all at once"):
            envs.envs[0].step(actions[0])
    finally:
        envs.close()


def test_hybrid_mode_goes_through_ordinary_environments():
    """Physics in SAPIEN, images from PyBullet: one environment per process, not the batch."""
    envs = sims.make_vector("push", sim="sapien", num_envs=1, image_size=32, render_sim="pybullet",
                            sim_backend="physx_cpu")
    try:
        assert not isinstance(envs, SapienVectorEnv)
        assert envs.envs[0].render_sim == "pybullet"
        obs, _ = envs.reset(seed=[0])
        assert obs["observation"].shape == (1, 32, 32, 3)
    finally:
        envs.close()
    with pytest.raises(ValueError, match="hybrid mode"):
        sims.make_vector("push", sim="sapien", num_envs=2, render_sim="pybullet", sim_backend="physx_cuda")
