"""Episode sampling's ``object_starts`` option: where exploration and training episodes may start their objects."""

from __future__ import annotations

import json

import numpy as np
import pytest

import sims
from sims.sampling import sample_episode
from sims.tasks import load_task

SEEDS = range(200)


def _inside(xy, sampler) -> bool:
    lo, hi = np.array(sampler.uniform.low), np.array(sampler.uniform.high)
    return bool(np.all(xy >= lo - 1e-9) and np.all(xy <= hi + 1e-9))


def test_start_or_goal_moves_pusher_1s_puck_into_its_goal_region_half_the_time():
    scene = load_task("pusher_1")
    puck = scene.object("puck")
    goal_region = scene.goal.placements[0].sample
    moved = 0
    for seed in SEEDS:
        task = sample_episode(scene, seed)
        ours = sample_episode(scene, seed, object_starts="start_or_goal")
        assert np.array_equal(ours.goal, task.goal)  # the goal stays the task's
        xy = np.array(ours.objects["puck"].position[:2])
        if _inside(xy, goal_region):
            moved += 1
            assert not any(o.contains_xy(*xy, puck.footprint_radius) for o in scene.obstacles)
        else:
            assert ours.objects["puck"] == task.objects["puck"]
            assert _inside(xy, puck.init)
    assert 0.35 * len(SEEDS) < moved < 0.65 * len(SEEDS)


def test_a_higher_goal_start_probability_moves_more_pucks_and_keeps_the_ones_already_moved():
    scene = load_task("pusher_1")
    goal_region = scene.goal.placements[0].sample
    moved = {}
    for probability in (0.0, 0.5, 0.75, 1.0):
        episodes = [sample_episode(scene, seed, "start_or_goal", probability) for seed in SEEDS]
        moved[probability] = {e.seed: e.objects["puck"] for e in episodes
                              if _inside(np.array(e.objects["puck"].position[:2]), goal_region)}
    assert moved[0.0] == {} and len(moved[1.0]) == len(SEEDS)
    assert 0.6 * len(SEEDS) < len(moved[0.75]) < 0.9 * len(SEEDS)
    for lower, higher in ((0.5, 0.75), (0.75, 1.0)):  # same puck spots: only the share changes
        assert all(moved[higher][seed] == pose for seed, pose in moved[lower].items())
    with pytest.raises(ValueError, match="goal_start_probability must be in"):
        sample_episode(scene, 0, "start_or_goal", 1.5)


def test_anywhere_moves_pusher_1s_puck_to_free_workspace_points_around_the_u_half_the_time():
    scene = load_task("pusher_1")
    puck = scene.object("puck")
    low, high = scene.robot.workspace.low, scene.robot.workspace.high
    u_low, u_high = scene.obstacle_bounds()
    moved, outside_u = 0, 0
    for seed in SEEDS:
        task = sample_episode(scene, seed)
        ours = sample_episode(scene, seed, object_starts="anywhere")
        assert np.array_equal(ours.goal, task.goal)  # still asked to reach the task's goal
        if ours.objects["puck"] == task.objects["puck"]:
            continue
        moved += 1
        x, y = ours.objects["puck"].position[:2]
        r = puck.footprint_radius
        assert low[0] + r <= x <= high[0] - r and low[1] + r <= y <= high[1] - r
        assert not any(o.contains_xy(x, y, r) for o in scene.obstacles)
        outside_u += not (u_low[0] <= x <= u_high[0] and u_low[1] <= y <= u_high[1])
    assert 0.35 * len(SEEDS) < moved < 0.65 * len(SEEDS)
    assert outside_u > 0.7 * moved, "most of the workspace lies around the U, not in it"
    assert all(sample_episode(scene, seed, "anywhere", 0.0).objects == sample_episode(scene, seed).objects
               for seed in range(20))


def test_the_default_is_the_task_distribution_and_unknown_values_are_refused():
    scene = load_task("push")
    for seed in range(20):
        a, b = sample_episode(scene, seed), sample_episode(scene, seed, object_starts="task")
        assert a.objects == b.objects and np.array_equal(a.goal, b.goal)
    with pytest.raises(ValueError, match="unknown object_starts"):
        sample_episode(scene, 0, object_starts="nowhere")


def test_the_goal_env_takes_object_starts_as_a_reset_option():
    env = sims.make("pusher_1", sim="pybullet", obs_mode="state")
    try:
        region = env.scene.goal.placements[0].sample
        starts = []
        for seed in range(12):
            env.reset(seed=seed, options={"object_starts": "start_or_goal"})
            starts.append(_inside(env.object_position("puck")[:2], region))
        assert any(starts) and not all(starts)
    finally:
        env.close()


def test_a_runs_exploration_episodes_start_where_its_config_says():
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    from harness.config import ConfigError, build_config
    from harness.train import explore_images

    with pytest.raises(ConfigError, match="exploration_object_starts must be one of"):
        build_config("replan", "pusher_1", "pybullet", 0, "smoke", overrides={"exploration_object_starts": "goal"})
    envs = SyncVectorEnv([lambda: sims.make("pusher_1", sim="pybullet", image_size=32)],
                         autoreset_mode=AutoresetMode.DISABLED)
    try:
        region = envs.envs[0].scene.goal.placements[0].sample
        starts = {}
        for mode in ("task", "start_or_goal"):
            rng = np.random.default_rng(0)
            starts[mode] = []
            for seed in range(8):
                explore_images(envs, [seed], 1, rng, mode)
                starts[mode].append(_inside(np.array(envs.envs[0].episode.objects["puck"].position[:2]), region))
        assert not any(starts["task"]) and any(starts["start_or_goal"])
        rng = np.random.default_rng(0)
        for seed in range(4):  # the run's probability reaches the environments' resets
            explore_images(envs, [seed], 1, rng, "start_or_goal", goal_start_probability=1.0)
            assert _inside(np.array(envs.envs[0].episode.objects["puck"].position[:2]), region)
    finally:
        envs.close()
    with pytest.raises(ConfigError, match="exploration_goal_start_probability must be between 0 and 1"):
        build_config("replan", "pusher_1", "pybullet", 0, "smoke", overrides={"exploration_goal_start_probability": 2})


def test_a_runs_training_episodes_start_where_its_config_says_and_its_evaluation_at_the_tasks(tmp_path):
    from cli.main import main
    from harness.config import ConfigError, build_config
    from harness.train import load_trained, stored_latents
    from sims.goal_env import start_distances, state_goal_indices

    with pytest.raises(ConfigError, match="training_object_starts must be one of"):
        build_config("td3-her", "pusher_1", "pybullet", 0, "smoke", overrides={"training_object_starts": "goal"})
    with pytest.raises(ConfigError, match="training_start_probability must be between 0 and 1"):
        build_config("td3-her", "pusher_1", "pybullet", 0, "smoke", overrides={"training_start_probability": -1})
    (tmp_path / "anywhere.yaml").write_text("training_object_starts: anywhere\ntraining_start_probability: 1.0\n")
    out = tmp_path / "run"
    assert main(["train", "--task", "pusher_1", "--method", "td3-her", "--budget", "smoke", "--out", str(out),
                 "--config", str(tmp_path / "anywhere.yaml"), "--no-progress"]) == 0
    config, scene, trained = load_trained(str(out))
    starts = stored_latents(str(out), config, scene, trained)[:, 0, state_goal_indices(scene)]
    assert len(starts) == config.budget.epochs * config.budget.episodes_per_epoch
    assert not any(_inside(xy, scene.object("puck").init) for xy in starts), "every training puck was moved"
    evaluation = json.loads((out / "eval.json").read_text())  # evaluation keeps the task's starts
    np.testing.assert_allclose(evaluation["start_distances"], start_distances(scene, evaluation["seeds"]), atol=1e-6)
