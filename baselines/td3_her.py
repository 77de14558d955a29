"""Flat TD3 + HER on the true state: goal-conditioned RL without a learned representation and
without planning (``--method td3-her``, ``--representation state``).

The upper bound of the image methods and the reference point of the planning ones: what TD3 + HER
(Fujimoto et al., 2018; Andrychowicz et al., 2017) reaches when the state it sees is the
simulator's privileged state vector (``sims.goal_env.state_dim``: end effector, finger opening,
each object's position and quaternion, then each object's offset from the end effector and its
velocity) and the reward is the task's own sparse one. Comparing
REPlan-on-state against it shows what planning gives; comparing the image methods against it,
what representation learning costs.

- State: the observation as it is (``encode`` is the identity); no exploration episodes and no
  representation steps (``learns_representation = False``).
- Goal: the policy is conditioned on the goal coordinates only, ``g = s_goal[goal_indices]`` (the
  goal objects' positions, or the end effector's for ``reach``), as in HER; the replay buffer
  stores the whole goal state, so HER's future goals are achieved states read the same way.
- Reward: the task's sparse reward, 0 when every goal target is within ``success_radius`` of its
  goal and -1 otherwise (``sims.goal_env.task_reward``, what ``info["is_success"]`` says),
  recomputed for every relabelled goal.
- TD target: with rewards in [-1, 0] the return lies in [-1/(1 - gamma), 0]; unless the run's
  ``td3.target_clip`` sets another range, the target is clipped to it, as the HER reference code
  does (docs/references.md, "TD3 + HER").
- Relabelling: HER's ``future`` strategy alone, future_p 0.8 (k = 4), no generated goals: this
  method's registered default, which a ``her:`` override still changes.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
import torch

from rlcore.method import EnvSpec, Method
from rlcore.registry import register_method
from rlcore.td3 import TD3

if TYPE_CHECKING:  # the harness builds the config; a method only reads it
    from harness.config import RunConfig


@register_method("td3-her", representations=("state",), her=(0.8, 0.0))
class TD3HER(Method):
    learns_representation = False
    explores_first = False

    def __init__(self, config: RunConfig, spec: EnvSpec, seed: int):
        if spec.task_reward is None or not spec.goal_indices:
            raise ValueError("td3-her needs the true state's layout and the task reward in its EnvSpec")
        self.config, self.spec = config, spec
        torch.manual_seed(seed)
        self.latent_dim = spec.state_dim
        self.goal_indices = np.asarray(spec.goal_indices, dtype=np.int64)
        td3 = config.td3
        if td3.target_clip is None:
            td3 = dataclasses.replace(td3, target_clip=(-1.0 / (1.0 - td3.gamma), 0.0))
        self.td3 = TD3(self.latent_dim, len(self.goal_indices), spec.action_dim, td3)
        self._goal: np.ndarray | None = None

    # -- the state is the observation -----------------------------------------------------------
    def fit_representation(self, images, steps, rng):
        return {}

    def finish_representation(self, images):
        return {}

    def encode(self, observations: np.ndarray) -> np.ndarray:
        return np.asarray(observations, dtype=np.float32)

    # -- acting ---------------------------------------------------------------------------------
    def start_episodes(self, z, z_goal, explore):
        self._goal = np.asarray(z_goal, dtype=np.float32).copy()

    def act(self, z, t, explore, rng):
        action = self.td3.select_action(z, self._goal[:, self.goal_indices], rng if explore else None)
        return action, self._goal.copy()

    # -- learning -------------------------------------------------------------------------------
    def latent_reward(self, achieved, goal):
        return self.spec.task_reward(achieved[..., self.goal_indices], goal[..., self.goal_indices])

    def train_epoch(self, buffer, trajectories, rng):
        def step(batch):
            return self.td3.train({**batch, "goal": batch["goal"][:, self.goal_indices]})

        return self.relabelled_updates(buffer, rng, step)

    # -- checkpoints ----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"td3": self.td3.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.td3.load_state_dict(state["td3"])
