"""Flat TD3 + HER on the true state (baselines/td3_her.py) and the run option that selects the
true state instead of images (``representation: state``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import sims
from cli.main import main
from harness.config import ConfigError, build_config
from harness.train import env_spec, make_method, task_scene
from sims.goal_env import state_goal_indices, state_latent_indices


@pytest.mark.parametrize("task", ["reach", "push", "pick_place"])
def test_the_state_vector_holds_the_achieved_goal_and_the_goal_state_the_desired_one(task):
    env = sims.make(task, sim="pybullet", obs_mode="state")
    try:
        obs, _ = env.reset(seed=3)
        indices = state_goal_indices(env.unwrapped.scene)
        np.testing.assert_allclose(obs["observation"][indices], obs["achieved_goal"])
        np.testing.assert_allclose(env.unwrapped.goal_observation[indices], obs["desired_goal"], atol=1e-4)
        obs, *_ = env.step(env.action_space.sample())
        np.testing.assert_allclose(obs["observation"][indices], obs["achieved_goal"])
    finally:
        env.close()


def test_the_goal_observation_of_an_image_env_is_its_goal_image():
    env = sims.make("push", sim="pybullet", obs_mode="rgb")
    try:
        env.reset(seed=0)
        assert env.unwrapped.goal_observation is env.unwrapped.goal_image and env.unwrapped.goal_state is None
    finally:
        env.close()


def test_td3_her_rewards_what_the_env_calls_success():
    config = build_config("td3-her", "push", "pybullet", 0, "smoke")
    scene = task_scene(config)
    method = make_method(config, env_spec(scene, config))
    env = sims.make("push", sim="pybullet", obs_mode="state")
    try:
        obs, _ = env.reset(seed=1)
        goal = env.unwrapped.goal_observation
        states = np.stack([obs["observation"], goal])  # the start, and the goal configuration itself
        rewards = method.latent_reward(states, np.stack([goal, goal]))
        expected = env.unwrapped.compute_reward(states[:, state_goal_indices(scene)],
                                                np.stack([obs["desired_goal"]] * 2), None)
        np.testing.assert_array_equal(rewards, expected)
        assert rewards.tolist() == [-1.0, 0.0]
    finally:
        env.close()
    assert method.td3.config.target_clip == (-1.0 / (1.0 - config.td3.gamma), 0.0)  # sparse returns are bounded
    assert (config.her.future_p, config.her.generated_p) == (0.8, 0.0)  # HER's future strategy, k = 4


def test_td3_her_smoke_run_needs_no_images_and_resumes(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "--task", "push", "--method", "td3-her", "--budget", "smoke", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    assert not (out / "exploration.npz").exists(), "no exploration episodes: the state needs no representation"
    result = json.loads((out / "eval.json").read_text())
    assert result["method"] == "td3-her" and 0.0 <= result["success_rate"] <= 1.0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["env_steps"] == 2 * 40 and "losses/qf1_loss" in rows[-1]
    assert main([*argv, "--resume"]) == 0  # a finished run resumes to the same result
    assert main(["diagnose", str(out)]) == 0 and main(["report", str(out)]) == 0
    assert "| td3-her | push |" in capsys.readouterr().out


@pytest.mark.parametrize("method, representation, message", [
    ("rig", "state", "rig learns from images only, not from state; --representation state runs replan, leap, ris, "
                     "td3-her"),
    ("td3-her", "images", "td3-her learns from state only, not from images"),
])
def test_a_method_refuses_a_representation_it_cannot_learn_from(method, representation, message):
    with pytest.raises(ConfigError, match=message):
        build_config(method, "push", "pybullet", 0, "smoke", overrides={"representation": representation})


def test_the_cli_refuses_a_representation_with_one_line_and_exit_2(capsys):
    assert main(["train", "--task", "push", "--method", "dr-grl", "--representation", "state",
                 "--budget", "smoke"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "dr-grl learns from images only" in err[0]


def test_transfer_refuses_a_run_on_the_true_state_before_training(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["transfer", "--task", "push", "--methods", "td3-her", "--budget", "smoke"]) == 2
    assert "td3-her learns from the true state, not from images" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists(), "refused before anything was trained"


@pytest.mark.parametrize("sim", ["pybullet", "sapien"])
def test_the_state_vector_holds_offsets_and_velocities_and_its_latent_picks_the_positions(sim):
    from sims.experts import expert_for
    from sims.goal_env import state_dim

    env = sims.make("push", sim=sim, obs_mode="state")
    try:
        obs, _ = env.reset(seed=0)
        base = env.unwrapped
        assert obs["observation"].shape == (state_dim(base.scene),) == (4 + 13,)
        np.testing.assert_allclose(obs["observation"][11:14], base.object_position("puck") - base.ee_position(),
                                   atol=1e-6)
        np.testing.assert_array_equal(obs["observation"][14:17], 0.0)  # at rest after a reset
        # the true-state latent (rlcore/true_state.py) picks the end effector, finger and puck positions
        picked = obs["observation"][state_latent_indices(base.scene)]
        np.testing.assert_allclose(picked[:3], base.ee_position(), atol=1e-6)
        np.testing.assert_allclose(picked[4:], base.object_position("puck"), atol=1e-6)
        expert, speeds = expert_for(env), []
        for _ in range(40):
            obs, *_ = env.step(expert(obs))
            speeds.append(np.linalg.norm(obs["observation"][14:17]))
        assert max(speeds) > 0.05, "the pushed puck's velocity shows in the state"
    finally:
        env.close()
