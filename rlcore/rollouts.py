"""The episode loop every method is driven through: N environments of a gymnasium VectorEnv, one
batch of episodes at a time, each step encoded by the method, acted on and stored as latents.

``run_episodes`` is Algorithm 1's inner loop (lines 5-14): the method encodes each image (after
a step with ``encode_step``, which may carry over what the frame cannot show), picks
an action and the goal it pursues (a subgoal for the planning methods), and computes its
intrinsic bonus, and hears when the episodes end (``end_episodes``); with ``explore`` the run's
random actions replace a share of the policy's (``rlcore/exploration.py``: epsilon-random as
HER, or held for several steps), and
``random_actions`` replaces all of them (the warm-up epochs); ``reset_options`` go to the
GoalEnv's reset (where the objects start: ``sims/goal_env.py``). Its stages are timed on the
method's ``timer`` (``env_reset``, ``env_step`` less the env's own ``render``, read from the
GoalEnv's ``render_seconds`` counter once per batch of episodes, ``encode``, ``act``, ``curiosity``).
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from rlcore.exploration import PolicyRandomActions
from rlcore.method import Method


@dataclass
class Episodes:
    latents: np.ndarray  # N, T+1, D
    actions: np.ndarray  # N, T, A
    goals: np.ndarray  # N, T, D (what the policy was conditioned on)
    bonus: np.ndarray  # N, T
    success: np.ndarray  # N (planar object-goal distance < radius at the last step)
    final_distance: np.ndarray  # N
    start_distance: np.ndarray  # N (the same distance right after reset)
    achieved: np.ndarray  # N, T+1, G the env's achieved goals (true positions: for logging only, never learned from)
    frames: list | None = None  # camera | goal images of env 0, when recorded


def run_episodes(envs, method: Method, seeds: list[int], horizon: int, *, explore: bool, random_actions: bool,
                 random_action_p: float, rng: np.random.Generator, record: bool = False,
                 random_action_scheme: str = "epsilon", random_action_hold: tuple[int, int] = (5, 14),
                 reset_options: dict | None = None) -> Episodes:
    timer = method.timer
    rendered = render_seconds(envs)
    with timer.stage("env_reset"):
        obs, reset_info = envs.reset(seed=seeds, options=reset_options)
        goal_observations = np.stack(envs.get_attr("goal_observation"))  # the goal image, or the goal's state
    rendered, before = render_seconds(envs), rendered
    timer.move("env_reset", "render", rendered - before)
    with timer.stage("encode"):
        z, z_goal = method.encode(obs["observation"]), method.encode(goal_observations)
    with timer.stage("act"):
        method.start_episodes(z, z_goal, explore)
    latents, actions, goals, bonus, achieved = [z], [], [], [], [obs["achieved_goal"]]
    randomise = PolicyRandomActions(random_action_scheme, random_action_p if explore else 0.0, len(seeds), rng,
                                    random_action_hold)
    record = record and goal_observations.ndim == 4  # frames need camera images
    frames = [np.concatenate([obs["observation"][0], goal_observations[0]], axis=1)] if record else None
    info = {}
    for t in range(horizon):
        with timer.stage("act"):
            action, goal = method.act(z, t, explore, rng)
            if random_actions:
                action = rng.uniform(-1, 1, size=action.shape).astype(np.float32)
            else:
                action = randomise(action)
        with timer.stage("env_step"):
            obs, _, _, _, info = envs.step(action)
        achieved.append(obs["achieved_goal"])
        with timer.stage("encode"):
            z = method.encode_step(obs["observation"], z)
        with timer.stage("curiosity"):
            bonus.append(method.bonus(z) if explore else np.zeros(len(z), dtype=np.float32))
        latents.append(z)
        actions.append(action)
        goals.append(goal)
        if record:
            frames.append(np.concatenate([obs["observation"][0], goal_observations[0]], axis=1))
    with timer.stage("act"):
        method.end_episodes(z, explore)
    timer.move("env_step", "render", render_seconds(envs) - rendered)
    return Episodes(
        latents=np.stack(latents, 1), actions=np.stack(actions, 1).astype(np.float32), goals=np.stack(goals, 1),
        bonus=np.stack(bonus, 1), success=np.asarray(info["is_success"], dtype=bool),
        final_distance=np.asarray(info["object_goal_distance"], dtype=np.float64),
        start_distance=np.asarray(reset_info["object_goal_distance"], dtype=np.float64),
        achieved=np.stack(achieved, 1).astype(np.float32), frames=frames,
    )


def render_seconds(envs) -> float:
    """The seconds the main process has waited on rendering (the GoalEnvs' ``render_seconds``): all
    rows' in one process (``SyncVectorEnv``), one row's worth with the rows in parallel workers."""
    seconds = np.asarray(envs.get_attr("render_seconds"), dtype=np.float64)
    return float(seconds.sum() if isinstance(envs, gym.vector.SyncVectorEnv) else seconds.mean())
