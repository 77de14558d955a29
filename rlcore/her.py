"""Episodic replay buffer with Hindsight Experience Replay (Andrychowicz et al., 2017).

REPlan relabels "with the future and generated goals" (Sec. III-C). Each sampled transition keeps
its stored goal, or with probability ``future_p`` takes an achieved goal from later in the same
episode, or with probability ``generated_p`` a goal from ``goal_generator`` (REPlan: latents of
states the agent has seen, i.e. goals on the representation's data manifold; RIG: the VAE prior).
``future_p = 0.8`` is HER's ``future`` strategy with k = 4 (1 - 1/(1+k)).

Rewards are recomputed at sampling time by ``reward_fn(achieved_next, goal)`` (for REPlan
-||z - z_g||_1, Eq. 12 read as a cost) **plus the intrinsic bonus stored with the transition**:
the curiosity bonus depends on the episodic memory at collection time and cannot be recomputed
at relabel time (docs/references.md, hazard 3).

A goal may carry columns after its target (``goal_dim > achieved_dim``): REPlan's says whether
the goal is the task's final goal, whose reward measures the objects only, or a subgoal, whose
reward measures the whole latent. Relabelling replaces the target, the first ``achieved_dim``
columns, and keeps the rest: a relabelled final goal still measures what a final goal measures.

Episodes are added whole, one per environment, so collection from N environments at once
appends N episodes. Storage is a ring over episodes. Episodes are numbered in the order they were
added (``episodes_added`` counts them); ``episodes(start, stop)`` reads those still stored, and
``add_episodes`` puts them back, so a checkpoint can save only what is new since the last one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

EPISODE_FIELDS = ("obs", "achieved", "goal", "action", "bonus")  # add_episode's argument order


@dataclass(frozen=True)
class HERConfig:
    capacity_episodes: int = 2_000
    future_p: float = 0.8
    generated_p: float = 0.0


class HERReplayBuffer:
    def __init__(self, horizon: int, obs_dim: int, goal_dim: int, action_dim: int, config: HERConfig = HERConfig(),
                 achieved_dim: int | None = None):
        """``achieved_dim``: the width of an achieved goal, the first columns of a goal (None: all of them)."""
        if config.future_p + config.generated_p > 1.0:
            raise ValueError("future_p + generated_p must not exceed 1")
        self.config, self.horizon = config, horizon
        self.achieved_dim = goal_dim if achieved_dim is None else achieved_dim
        if not 0 < self.achieved_dim <= goal_dim:
            raise ValueError(f"achieved_dim must be between 1 and goal_dim ({goal_dim}), got {self.achieved_dim}")
        cap = config.capacity_episodes
        self.obs = np.zeros((cap, horizon + 1, obs_dim), dtype=np.float32)
        self.achieved = np.zeros((cap, horizon + 1, self.achieved_dim), dtype=np.float32)
        self.goal = np.zeros((cap, horizon, goal_dim), dtype=np.float32)
        self.action = np.zeros((cap, horizon, action_dim), dtype=np.float32)
        self.bonus = np.zeros((cap, horizon), dtype=np.float32)
        self.next_index, self.size, self.episodes_added = 0, 0, 0

    def __len__(self) -> int:
        return self.size

    @property
    def transitions(self) -> int:
        return self.size * self.horizon

    def add_episode(self, obs, achieved, goal, action, bonus=None) -> None:
        """obs, achieved: (T+1, .); goal, action: (T, .); bonus: (T,) or None (zeros)."""
        i = self.next_index
        self.obs[i], self.achieved[i], self.goal[i], self.action[i] = obs, achieved, goal, action
        self.bonus[i] = 0.0 if bonus is None else bonus
        self.next_index = (i + 1) % self.config.capacity_episodes
        self.size = min(self.size + 1, self.config.capacity_episodes)
        self.episodes_added += 1

    @property
    def oldest_episode(self) -> int:
        """The number of the oldest episode still stored (episodes are numbered from 0 as added)."""
        return self.episodes_added - self.size

    def episodes(self, start: int, stop: int) -> dict[str, np.ndarray]:
        """Episodes ``start`` to ``stop - 1`` (numbered as added), each field stacked in that order."""
        if not self.oldest_episode <= start <= stop <= self.episodes_added:
            raise ValueError(f"episodes {start}-{stop} are not all stored: the buffer holds "
                             f"{self.oldest_episode}-{self.episodes_added}")
        slots = np.arange(start, stop) % self.config.capacity_episodes
        return {key: getattr(self, key)[slots] for key in EPISODE_FIELDS}

    def add_episodes(self, episodes: dict[str, np.ndarray], first: int | None = None) -> None:
        """Add episodes as ``episodes()`` returns them. ``first``: the number of the first of them, for
        an empty buffer refilled from a later point of a run (so it keeps the run's ring positions)."""
        if first is not None:
            if self.episodes_added:
                raise ValueError("add_episodes(first=...) refills an empty buffer only")
            self.episodes_added, self.next_index = first, first % self.config.capacity_episodes
        for i in range(len(episodes["obs"])):
            self.add_episode(*(episodes[key][i] for key in EPISODE_FIELDS))

    def latest_observations(self, n: int) -> np.ndarray:
        """The observation sequences (n, T+1, .) of the ``n`` most recently added episodes."""
        n = min(n, self.size)
        newest_first = (self.next_index - 1 - np.arange(n)) % self.config.capacity_episodes
        return self.obs[newest_first[::-1]]

    def sample_observations(self, n: int, rng: np.random.Generator) -> torch.Tensor:
        """``n`` stored observations drawn uniformly over every stored step (RIS's subgoal candidates)."""
        if self.size == 0:
            raise RuntimeError("the replay buffer is empty")
        ep, t = rng.integers(0, self.size, size=n), rng.integers(0, self.horizon + 1, size=n)
        return torch.as_tensor(self.obs[ep, t], dtype=torch.float32)

    def sample(
        self,
        batch_size: int,
        reward_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
        rng: np.random.Generator,
        goal_generator: Callable[[int], np.ndarray] | None = None,
    ) -> dict[str, torch.Tensor]:
        if self.size == 0:
            raise RuntimeError("the replay buffer is empty")
        ep = rng.integers(0, self.size, size=batch_size)
        t = rng.integers(0, self.horizon, size=batch_size)
        goal = self.goal[ep, t].copy()
        u = rng.random(batch_size)
        future = u < self.config.future_p
        future_t = t + 1 + (rng.random(batch_size) * (self.horizon - t)).astype(np.int64)
        future_t = np.minimum(future_t, self.horizon)
        target = slice(0, self.achieved_dim)  # relabelling replaces the target and keeps any further columns
        goal[future, target] = self.achieved[ep[future], future_t[future]]
        generated = (~future) & (u < self.config.future_p + self.config.generated_p)
        if generated.any():
            if goal_generator is None:
                raise ValueError("generated_p > 0 needs a goal_generator")
            goal[generated, target] = goal_generator(int(generated.sum()))
        achieved_next = self.achieved[ep, t + 1]
        reward = reward_fn(achieved_next, goal).astype(np.float32) + self.bonus[ep, t]
        as_t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
        return {
            "obs": as_t(self.obs[ep, t]), "action": as_t(self.action[ep, t]), "reward": as_t(reward),
            "next_obs": as_t(self.obs[ep, t + 1]), "goal": as_t(goal),
        }

    def load_state_dict(self, state: dict) -> None:
        """Refill from a whole-buffer state (the checkpoints of runs from before the replay files)."""
        n = int(state["size"])
        for key in EPISODE_FIELDS:
            getattr(self, key)[:n] = state[key]
        self.size, self.next_index = n, int(state["next_index"])
        self.episodes_added = n if n < self.config.capacity_episodes else n + self.next_index
