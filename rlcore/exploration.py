"""The random exploration that feeds the representation (Algorithm 1, line 1: "randomly explored samples").

Uniform random actions drawn afresh every step barely move the end effector (a random walk of
T steps travels ~sqrt(T) steps), so the robot would sit near its start pose in almost every
image and the background could absorb it. Here each environment repeats a uniformly random
action for a random 5-20 steps before drawing the next: still no knowledge of the state, but the
end effector crosses the workspace (and pushes objects) within an episode.
"""

from __future__ import annotations

import numpy as np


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
