"""Random actions: the exploration that feeds the representation, and the random actions that
replace the policy's while it explores.

Uniform random actions drawn afresh every step barely move the end effector (a random walk of
T steps travels ~sqrt(T) steps), so the robot would sit near its start pose in almost every
image and the background could absorb it. ``StickyRandomActions`` (Algorithm 1, line 1:
"randomly explored samples") has each environment repeat a uniformly random action for a random
5-20 steps before drawing the next: still no knowledge of the state, but the end effector crosses
the workspace (and pushes objects) within an episode.

While the policy collects its episodes, ``PolicyRandomActions`` replaces some of its actions
(the paper is silent on exploration beyond TD3's Gaussian noise):

- ``epsilon`` (HER's scheme): at each step, with probability p, a fresh uniform random action;
- ``sticky``: at each step an environment not already holding one starts, with probability p, a
  uniform random action held for a uniform number of steps in ``hold`` (temporally correlated,
  so an arm far from an object can reach it and move it; with p = 0.06 and hold 5-14 about a
  third of all actions are random).
"""

from __future__ import annotations

import numpy as np

RANDOM_ACTION_SCHEMES = ("epsilon", "sticky")


class StickyRandomActions:
    def __init__(self, n_envs: int, action_dim: int, rng: np.random.Generator, hold: tuple[int, int] = (5, 20)):
        self.rng, self.hold = rng, hold
        self.actions = np.zeros((n_envs, action_dim), dtype=np.float32)
        self.left = np.zeros(n_envs, dtype=np.int64)

    def __call__(self) -> np.ndarray:
        renew = self.left <= 0
        if renew.any():
            self.actions[renew] = self.rng.uniform(-1, 1, size=(int(renew.sum()), self.actions.shape[1]))
            self.left[renew] = self.rng.integers(self.hold[0], self.hold[1] + 1, size=int(renew.sum()))
        self.left -= 1
        return self.actions.copy()


class PolicyRandomActions:
    """Replaces some of the policy's actions with random ones, per ``scheme`` (module docstring),
    for one batch of episodes (one object per batch: sticky actions never outlive an episode)."""

    def __init__(self, scheme: str, p: float, n_envs: int, rng: np.random.Generator, hold: tuple[int, int] = (5, 14)):
        if scheme not in RANDOM_ACTION_SCHEMES:
            raise ValueError(f"unknown random-action scheme {scheme!r}; choose one of {', '.join(RANDOM_ACTION_SCHEMES)}")
        self.scheme, self.p, self.rng, self.hold = scheme, p, rng, hold
        self.held: np.ndarray | None = None
        self.left = np.zeros(n_envs, dtype=np.int64)

    def __call__(self, action: np.ndarray) -> np.ndarray:
        """``action`` (N, A), with this step's random actions in place (modified and returned)."""
        if self.p <= 0:
            return action
        if self.scheme == "epsilon":
            swap = self.rng.random(len(action)) < self.p
            action[swap] = self.rng.uniform(-1, 1, size=action[swap].shape)
            return action
        if self.held is None:
            self.held = np.zeros_like(action)
        start = (self.left <= 0) & (self.rng.random(len(action)) < self.p)
        if start.any():
            self.held[start] = self.rng.uniform(-1, 1, size=(int(start.sum()), action.shape[1]))
            self.left[start] = self.rng.integers(self.hold[0], self.hold[1] + 1, size=int(start.sum()))
        holding = self.left > 0
        action[holding] = self.held[holding]
        self.left[holding] -= 1
        return action
