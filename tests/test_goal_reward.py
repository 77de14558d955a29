"""What REPlan's reward measures: the task's goal on the objects, a subgoal on the whole latent
(``RunConfig.final_goal_reward``, ``replan/agent.py``), and the flag column that carries it
through HER's relabelling (``rlcore/her.py``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from harness.config import ConfigError, build_config, config_from_dict
from harness.train import make_method
from rlcore.her import HERConfig, HERReplayBuffer
from rlcore.rollouts import run_episodes
from tests.method_helpers import SPEC, FakeEnvs, squares

torch.set_num_threads(1)


def _method(name: str = "replan", **overrides):
    method = make_method(build_config(name, "push", "pybullet", 0, "smoke", overrides=overrides), SPEC)
    method.pool = method.encode(squares(16, seed=7))
    return method


def test_her_relabels_the_target_and_keeps_the_goal_flag():
    T = 10
    buffer = HERReplayBuffer(T, 1, 2, 1, HERConfig(capacity_episodes=4, future_p=0.6, generated_p=0.3), achieved_dim=1)
    achieved = np.arange(T + 1, dtype=np.float32)[:, None]
    flags = (np.arange(T) >= 5).astype(np.float32)  # the last five steps pursue the task's goal
    goals = np.stack([np.full(T, -100.0, np.float32), flags], axis=1)
    buffer.add_episode(achieved, achieved, goals, np.zeros((T, 1), np.float32))
    batch = buffer.sample(3000, lambda a, g: -np.abs(a[:, 0] - g[:, 0]) * (1 + g[:, 1]), np.random.default_rng(0),
                          goal_generator=lambda n: np.full((n, 1), 42.0, np.float32))
    t, target, flag = batch["obs"][:, 0].numpy(), batch["goal"][:, 0].numpy(), batch["goal"][:, 1].numpy()
    np.testing.assert_array_equal(flag, (t >= 5).astype(np.float32))  # every goal keeps its step's flag
    relabelled = (target != -100.0) & (target != 42.0)
    assert 0.5 < relabelled.mean() < 0.7 and np.all(target[relabelled] > t[relabelled])  # future achieved goals
    assert 0.2 < (target == 42.0).mean() < 0.4  # generated ones
    np.testing.assert_allclose(batch["reward"].numpy(), -np.abs(t + 1 - target) * (1 + flag))
    with pytest.raises(ValueError, match="achieved_dim must be between 1 and goal_dim"):
        HERReplayBuffer(T, 1, 2, 1, achieved_dim=3)


def test_the_final_goal_is_measured_on_the_objects_and_a_subgoal_on_the_whole_latent():
    method = _method()
    robot, d = method.drm.robot_latent_dim, method.latent_dim  # z^{ro,m} and its keypoint, then the object
    assert method.goal_dim == d + 1
    np.testing.assert_array_equal(method.final_goal_weights, (np.arange(d) >= robot).astype(np.float32))
    achieved = np.zeros((2, d), np.float32)
    target = achieved.copy()
    target[:, 0] = 3.0  # the arm elsewhere ...
    target[1, robot] = 0.5  # ... and, in the second, the puck too
    as_goal = lambda flag: np.concatenate([target, np.full((2, 1), flag, np.float32)], axis=1)  # noqa: E731
    np.testing.assert_allclose(method.latent_reward(achieved, as_goal(1.0)), [0.0, -0.5])  # final: the puck only
    np.testing.assert_allclose(method.latent_reward(achieved, as_goal(0.0)), [-3.0, -3.5])  # subgoal: everything
    np.testing.assert_allclose(method.latent_reward(achieved, target), [-3.0, -3.5])  # a bare latent: everything


@pytest.mark.parametrize("name", ["replan", "replan-no-drm"])
def test_subgoal_robot_weight_scales_the_robot_part_of_a_subgoals_reward_only(name):
    method = _method(name, subgoal_robot_weight=0.25)
    achieved = np.zeros((1, method.latent_dim), np.float32)
    target = np.ones_like(achieved)
    robot = method.subgoal_parts().get("robot", np.arange(0))
    expected = -(method.latent_dim - 0.75 * len(robot))  # 1 per object column, 0.25 per robot column
    np.testing.assert_allclose(method.policy_goals(target, final=False).shape[1], method.goal_dim)
    np.testing.assert_allclose(method.latent_reward(achieved, method.policy_goals(target, final=False)), [expected])
    if method.final_goal_weights is not None:  # the task's goal still measures the objects alone
        assert len(robot) > 0
        np.testing.assert_allclose(method.latent_reward(achieved, method.policy_goals(target, final=True)),
                                   [-(method.latent_dim - len(robot))])
    else:  # the VAE's latent has no robot part: the weight changes nothing
        assert expected == -method.latent_dim
    with pytest.raises(ConfigError, match="subgoal_robot_weight must be between 0 and 1, got -1"):
        build_config(name, "push", "pybullet", 0, "smoke", overrides={"subgoal_robot_weight": -1})


def test_the_policy_is_told_which_goal_it_pursues():
    method = _method()
    envs = FakeEnvs(2, SPEC.horizon)
    ep = run_episodes(envs, method, [0, 1], SPEC.horizon, explore=True, random_actions=False, random_action_p=0.0,
                      rng=np.random.default_rng(0))
    last = method.segment * method.n_subgoals  # the last segment pursues the task's goal
    assert ep.goals.shape == (2, SPEC.horizon, method.goal_dim)
    assert np.all(ep.goals[:, :last, -1] == 0.0) and np.all(ep.goals[:, last:, -1] == 1.0)
    z_goal = method.encode(np.stack(envs.get_attr("goal_observation")))
    np.testing.assert_array_equal(ep.goals[:, last:, :-1], np.broadcast_to(z_goal[:, None], ep.goals[:, last:, :-1].shape))


@pytest.mark.parametrize("name, overrides", [("replan", {"final_goal_reward": "latent"}), ("replan-no-drm", {})])
def test_without_object_parts_every_goal_is_the_whole_latent(name, overrides):
    method = _method(name, **overrides)
    assert method.final_goal_weights is None and method.goal_dim == method.latent_dim
    z = np.zeros((1, method.latent_dim), np.float32)
    assert method.policy_goals(z, final=True).shape == z.shape


def test_old_run_folders_keep_the_whole_latent_and_bad_values_are_refused():
    config = build_config("replan", "push", "pybullet", 0, "smoke")
    assert config.final_goal_reward == "objects"
    data = config.to_dict()
    del data["final_goal_reward"]
    assert config_from_dict(data).final_goal_reward == "latent"  # a folder from before the option
    with pytest.raises(ConfigError, match="final_goal_reward must be one of objects, latent, got 'robot'"):
        build_config("replan", "push", "pybullet", 0, "smoke", overrides={"final_goal_reward": "robot"})
