"""REPlan's curiosity module (CM), Sec. III-B, Eq. 10-11: an episodic-memory novelty bonus.

    b_i = beta - alpha * max_m R(z_i, z_m),  m = 1..M          (Eq. 10; beta = 0.2, alpha = 0.8)

where R is REM's reachability probability. A latent enters the memory when its bonus exceeds the
novelty threshold (b > 0); when the memory is full a new latent replaces a random old one (with
probability ``replace_p``; the paper says "with a random probability" and gives no value, so it
is a config option, 1.0 by default). An empty memory gives the maximal bonus beta. The memory is
reset at the start of every episode, as in episodic curiosity (Savinov et al., 2019); set
``reset_each_episode=False`` to keep it across episodes.

The bonus is computed once, at collection time, and stored with the transition (it depends on the
memory's contents then and cannot be recomputed at relabel time).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rlcore.registry import config_section


@config_section("curiosity")
@dataclass(frozen=True)
class CuriosityConfig:
    beta: float = 0.2
    alpha: float = 0.8
    capacity: int = 200
    novelty_threshold: float = 0.0
    replace_p: float = 1.0
    reset_each_episode: bool = True


class EpisodicCuriosity:
    def __init__(self, reachability: Callable[[np.ndarray, np.ndarray], np.ndarray], latent_dim: int,
                 config: CuriosityConfig = CuriosityConfig(), seed: int = 0):
        """``reachability(z, memory) -> (M,)`` probabilities that ``memory[m]`` is reachable from ``z``."""
        self.reachability, self.config = reachability, config
        self.memory = np.zeros((config.capacity, latent_dim), dtype=np.float32)
        self.size = 0
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        if self.config.reset_each_episode:
            self.size = 0

    def bonus(self, z: np.ndarray) -> float:
        """Eq. 10 for one latent, then the memory update; returns b."""
        c = self.config
        if self.size == 0:
            b = c.beta
        else:
            scores = np.asarray(self.reachability(z, self.memory[: self.size]), dtype=np.float64)
            b = float(c.beta - c.alpha * scores.max())
        if b > c.novelty_threshold:
            self._remember(z)
        return b

    def _remember(self, z: np.ndarray) -> None:
        if self.size < self.config.capacity:
            self.memory[self.size] = z
            self.size += 1
        elif self.rng.random() < self.config.replace_p:
            self.memory[self.rng.integers(self.config.capacity)] = z
