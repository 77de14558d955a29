"""REPlan's curiosity module (CM), Sec. III-B, Eq. 10-11: an episodic-memory novelty bonus.

    b_i = beta - alpha * max_m R(z_i, z_m),  m = 1..M          (Eq. 10; beta = 0.2, alpha = 0.8)

where R is REM's reachability probability. A latent enters the memory when its bonus exceeds the
novelty threshold (b > 0); when the memory is full a new latent replaces a random old one (with
probability ``replace_p``; the paper says "with a random probability" and gives no value, so it
is a config option, 1.0 by default). An empty memory gives the maximal bonus beta.

The memory persists across episodes (``reset_each_episode: false``, the default): a memory that
overflows, as the paper's does, outlives an episode of 100-200 steps that adds a few latents,
and a latent is then new when no state of an earlier episode is reachable from it. With
``reset_each_episode: true`` it is cleared at each episode's start, as in episodic curiosity
(Savinov et al., 2019), and "new" means far in time from this episode's earlier states. Measured
on trained REPlan runs (``experiments/curiosity_signal.py``, docs/results.md "What the curiosity
bonus marks"), neither bonus follows how new the puck's position is (Spearman -0.12 per episode,
+0.08 persistent), so the default follows the paper's description.

Which REM scores R (``positive_steps``, a choice the paper does not discuss: it has one REM, with
k = 80 steps of 500). The planner's REM calls a pair reachable within one planning segment (50
steps on ``pusher_1``), and at that resolution a state with the puck pushed somewhere new is
reachable from a memory of states with the puck where it was before: on a trained run's episodes
7 % of such states were new (max R < 0.25), with a mean bonus of -0.54 against -0.59 for states
seen before; a REM of their own with k = 10 marked 75 % new, +0.08 against -0.31
(``experiments/curiosity_resolution.py``; docs/results.md, "REPlan at ``long``, and why it stays in the U"). With ``positive_steps: k`` the bonus is scored by a
second REM (``replan/rem.py``, the same network and training, positives within k steps); unset,
the planner's REM scores it, as in the paper.

The bonus is computed once, at collection time, and stored with the transition (it depends on the
memory's contents then and cannot be recomputed at relabel time). ``bonuses`` computes it for N
environments, each with its own memory, in one reachability call over all their pairs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rlcore.errors import ConfigError
from rlcore.registry import config_section


@config_section("curiosity")
@dataclass(frozen=True)
class CuriosityConfig:
    beta: float = 0.2
    alpha: float = 0.8
    capacity: int = 200
    novelty_threshold: float = 0.0
    replace_p: float = 1.0
    reset_each_episode: bool = False  # the memory persists across episodes (the module docstring)
    # which REM scores R in Eq. 10: None, the planner's (the paper: one REM for both); k, a REM of
    # its own whose positives lie within k steps, trained on the same episodes (the module docstring)
    positive_steps: int | None = None

    def __post_init__(self):  # checked when build_config applies an override, before a run folder is written
        k = self.positive_steps
        if k is not None and (isinstance(k, bool) or not isinstance(k, int) or k < 1):
            raise ConfigError(f"curiosity.positive_steps must be a whole number of steps >= 1 (or null: the "
                              f"planner's REM), got {self.positive_steps!r}")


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
        scores = self.reachability(z, self.memory[: self.size]) if self.size else None
        return self.bonus_from(z, scores)

    def bonus_from(self, z: np.ndarray, scores: np.ndarray | None) -> float:
        """Eq. 10 for ``z`` given R(z, m) for the memory's entries (None when it is empty), then the
        memory update; returns b."""
        c = self.config
        b = c.beta if scores is None else float(c.beta - c.alpha * np.asarray(scores, dtype=np.float64).max())
        if b > c.novelty_threshold:
            self._remember(z)
        return b

    def _remember(self, z: np.ndarray) -> None:
        if self.size < self.config.capacity:
            self.memory[self.size] = z
            self.size += 1
        elif self.rng.random() < self.config.replace_p:
            self.memory[self.rng.integers(self.config.capacity)] = z


def bonuses(memories: list[EpisodicCuriosity], z: np.ndarray,
            reachability: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
    """Eq. 10 for N environments at once: ``z[i]`` against ``memories[i]``, every (z_i, m) pair
    scored in one ``reachability(z_from, z_to)`` call (batched rows), then each memory updated;
    the same bonuses as ``memories[i].bonus(z[i])`` one at a time."""
    sizes = [memory.size for memory in memories]
    scores = [None] * len(memories)
    if sum(sizes):
        pairs = reachability(np.repeat(z, sizes, axis=0),
                             np.concatenate([memory.memory[: memory.size] for memory in memories]))
        scores = np.split(np.asarray(pairs), np.cumsum(sizes)[:-1])
    return np.array([memory.bonus_from(z_i, score if size else None)
                     for memory, z_i, score, size in zip(memories, z, scores, sizes, strict=True)], dtype=np.float32)
