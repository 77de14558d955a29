"""REPlan's subgoal planner: the cross-entropy method over N subgoal latents (Sec. III-B/C).

A plan z_sg1..z_sgN is a chain of N + 1 hops, z_sg0 = z_s0 (the current latent) to z_sgN+1 = z_g
(the goal), each scored by the reachability R(z_sg_n, z_sg_n+1) in [0, 1] (REM's, Eq. 7). The
paper scores the chain by the episodic reachability of Eq. 8, the sum of its hops'
reachabilities, and CEM minimises Eq. 9, L = -||R->||_2.

Read literally, that sum can be gamed: piling every subgoal on the start (or on the goal) makes
N hops of length zero, each as reachable as a hop can be, and one impossible hop, for a score of
about N; a real chain beats it only if every hop scores above N/(N+1). The default objective is
therefore the **log of the chain's reachability product**, sum_n log R(z_sg_n, z_sg_n+1) (each R
floored at ``LOG_FLOOR``): the chain is completed only if every hop is, and one impossible hop
makes a plan as bad as a plan can be, wherever the other subgoals lie. ``objective`` (a field of
PlannerConfig) selects it (``log_product``), the paper's literal ``sum``, or the ``weakest`` hop
(the minimum, LEAP's form).

Other choices where the paper is silent (docs/references.md, hazard 4), each a field of PlannerConfig:
- candidates are sampled around the current mean and then **projected onto the data manifold**
  (``project``: REPlan snaps each subgoal to its nearest latent among states seen in the replay
  buffer, so subgoals stay valid; None leaves them free);
- the elite standard deviation is floored at ``min_std`` so the search never collapses early;
- the current mean is always among the candidates, so a good initial plan is never lost;
- the plan is warm-started from the previous plan shifted by one subgoal (Algorithm 1 replans the
  remaining subgoals every t_n steps).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rlcore.errors import ConfigError
from rlcore.registry import config_section


def nearest(latents: np.ndarray, pool: np.ndarray) -> np.ndarray:
    """Each row of ``latents`` replaced by its nearest row of ``pool`` (Euclidean): the projection
    onto the data manifold. argmin_b ||a - b||^2 = argmin_b (||b||^2 - 2 a.b), and one float32 matrix
    product of [-2a, 1] and [b, ||b||^2] gives that score for every pair, so only the argmin passes
    over the P x M scores (the broadcast difference would allocate P x M x D floats)."""
    pool = np.asarray(pool, dtype=np.float32)
    latents = np.asarray(latents, dtype=np.float32)
    queries = np.empty((len(latents), pool.shape[1] + 1), np.float32)
    np.multiply(latents, -2.0, out=queries[:, :-1])
    queries[:, -1] = 1.0
    keys = np.empty((len(pool), pool.shape[1] + 1), np.float32)
    keys[:, :-1] = pool
    keys[:, -1] = np.einsum("ij,ij->i", pool, pool)
    return pool[(queries @ keys.T).argmin(axis=1)]


@config_section("planner")
@dataclass(frozen=True)
class PlannerConfig:
    n_subgoals: int = 3
    population: int = 256
    elites: int = 25
    iterations: int = 10
    init_std: float = 1.0
    min_std: float = 0.05
    objective: str = "log_product"  # one of OBJECTIVES (the module docstring)
    # acting: move to the next subgoal once the current one is reached, not only after t_n steps
    # (rlcore.method.PursuesSubgoals); off: every subgoal is pursued for its whole segment
    advance_on_reach: bool = False
    # training episodes only: the share whose goal is replaced by the seen state whose objects lie
    # where the seen states are sparsest (``replan/agent.py``, after MEGA); 0: every episode
    # pursues the task's goal, as in the paper
    frontier_goal_p: float = 0.0

    def __post_init__(self):  # checked when build_config applies an override, before a run folder is written
        if self.objective not in OBJECTIVES:
            raise ConfigError(f"planner.objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        if isinstance(self.frontier_goal_p, bool) or not isinstance(self.frontier_goal_p, (int, float)) \
                or not 0.0 <= self.frontier_goal_p <= 1.0:
            raise ConfigError(f"planner.frontier_goal_p must be a probability in [0, 1], got {self.frontier_goal_p!r}")


OBJECTIVES = ("log_product", "sum", "weakest")
LOG_FLOOR = 1e-6  # log_product: a hop's reachability is floored here, so an impossible hop costs log(1e-6)


class CEMPlanner:
    def __init__(
        self,
        reachability: Callable[[np.ndarray, np.ndarray], np.ndarray],
        latent_dim: int,
        config: PlannerConfig = PlannerConfig(),
        project: Callable[[np.ndarray], np.ndarray] | None = None,
        seed: int = 0,
    ):
        """``reachability(z_from, z_to) -> (B,)`` for batched latents of shape (B, latent_dim)."""
        self.reachability, self.latent_dim, self.config, self.project = reachability, latent_dim, config, project
        self.rng = np.random.default_rng(seed)
        self._previous: np.ndarray | None = None

    def reset(self) -> None:
        self._previous = None

    def hops(self, z_start: np.ndarray, plans: np.ndarray, z_goal: np.ndarray) -> np.ndarray:
        """The reachability of each of the N + 1 hops of each plan; plans: (P, N, D) -> (P, N + 1)."""
        P, N, D = plans.shape
        chain = np.concatenate(
            [np.broadcast_to(z_start, (P, 1, D)), plans, np.broadcast_to(z_goal, (P, 1, D))], axis=1
        )
        return self.reachability(chain[:, :-1].reshape(-1, D), chain[:, 1:].reshape(-1, D)).reshape(P, N + 1)

    def score(self, z_start: np.ndarray, plans: np.ndarray, z_goal: np.ndarray) -> np.ndarray:
        """Each plan's score under ``config.objective`` (higher is better); plans: (P, N, D) -> (P,)."""
        hops = self.hops(z_start, plans, z_goal)
        if self.config.objective == "log_product":
            return np.log(np.clip(hops, LOG_FLOOR, None)).sum(axis=1)
        return hops.min(axis=1) if self.config.objective == "weakest" else hops.sum(axis=1)

    def plan(self, z_start: np.ndarray, z_goal: np.ndarray, n_subgoals: int | None = None) -> np.ndarray:
        """The best (N, D) plan found; N defaults to config.n_subgoals."""
        c = self.config
        N = n_subgoals or c.n_subgoals
        D = self.latent_dim
        if self._previous is not None and len(self._previous) >= N:
            mean = self._previous[-N:].copy()  # warm start: the remaining subgoals of the last plan
        else:
            # a straight line from start to goal is the natural prior
            mean = z_start + (z_goal - z_start) * (np.arange(1, N + 1)[:, None] / (N + 1))
        std = np.full((N, D), c.init_std)
        best_plan, best_score = mean.copy(), -np.inf
        for _ in range(c.iterations):
            plans = mean + std * self.rng.standard_normal((c.population, N, D))
            plans[0] = mean  # the current mean is always a candidate, so an iteration never loses it
            if self.project is not None:
                plans = self.project(plans.reshape(-1, D)).reshape(c.population, N, D)
            scores = self.score(z_start, plans, z_goal)
            elite = plans[np.argsort(scores)[-c.elites:]]
            mean, std = elite.mean(axis=0), np.maximum(elite.std(axis=0), c.min_std)
            if scores.max() > best_score:
                best_score, best_plan = float(scores.max()), plans[int(np.argmax(scores))].copy()
        self._previous = best_plan
        return best_plan
