"""What the training loop (``replan/train.py``) asks of a method; REPlan and every baseline implement it.

A method sees only what the GoalEnv shows: camera images, the goal image, and the action space
(``EnvSpec``). The loop drives it through Algorithm 1's stages:

1. ``fit_representation(images, steps, rng)`` then ``finish_representation``: self-supervised training on random-exploration images (DRM for
   REPlan, a VAE for RIG/LEAP); then the representation is frozen, so latents stored in the
   replay buffer never go stale.
2. Per batch of episodes (one per environment): ``encode`` the observations and goal images,
   ``start_episodes``, then each step ``act`` (the action and the goal the policy was
   conditioned on, e.g. the current subgoal) and ``bonus`` (an intrinsic reward stored with the
   transition; zero for methods without one).
3. ``train_epoch(buffer, trajectories, rng)`` after each epoch's episodes.

``state_dict`` / ``load_state_dict`` make a run resumable; ``latent_reward`` is the reward the
replay buffer recomputes for relabelled goals; ``goal_sampler`` supplies HER's generated goals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EnvSpec:
    image_size: int
    action_dim: int
    horizon: int
    n_objects: int  # objects that have a goal (0 for reach)


class Method:
    name = "method"
    latent_dim: int

    def fit_representation(self, images: np.ndarray, steps: int, rng: np.random.Generator) -> dict[str, float]:
        """``steps`` more self-supervised training steps on the exploration images."""
        raise NotImplementedError

    def finish_representation(self, images: np.ndarray) -> dict[str, float]:
        """Freeze the representation; return its health metrics."""
        raise NotImplementedError

    def encode(self, images: np.ndarray) -> np.ndarray:
        """uint8 (B, H, W, 3) -> float32 (B, latent_dim)."""
        raise NotImplementedError

    def start_episodes(self, z: np.ndarray, z_goal: np.ndarray, explore: bool) -> None:
        raise NotImplementedError

    def act(self, z: np.ndarray, t: int, explore: bool, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(actions (N, A), policy goals (N, D)) for step t of the current episodes."""
        raise NotImplementedError

    def bonus(self, z_next: np.ndarray) -> np.ndarray:
        return np.zeros(len(z_next), dtype=np.float32)

    def latent_reward(self, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def goal_sampler(self, rng: np.random.Generator):
        return None

    def train_epoch(self, buffer, trajectories: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
        raise NotImplementedError

    def figures(self, folder, images: np.ndarray) -> list[str]:
        """Write method-specific figures into ``folder``; return their file names."""
        return []

    def state_dict(self) -> dict:
        raise NotImplementedError

    def load_state_dict(self, state: dict) -> None:
        raise NotImplementedError
