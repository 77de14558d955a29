"""Latency of one REPlan replanning call (CEM over subgoals scored by REM), against its floor.

    .venv/bin/python -m pytest benchmarks/test_planner_latency.py -n 0 --benchmark-enable \
        --benchmark-columns=mean,ops

Two numbers, same latent size and population as the defaults (PlannerConfig; REPlan's latent at
64 px with one object is 8 + 2 = 10 dimensions):
- ``plan``: ``CEMPlanner.plan`` with the remaining 3 subgoals, each candidate projected onto the
  nearest of 4,096 seen latents (what ``replan/agent.py`` does every t_n steps per environment);
- ``rem_only``: REM's forward pass on the same number of (from, to) pairs as the whole search
  scores, in one batch: the search's irreducible cost. plan / rem_only is the planner's overhead.

And the projection alone, one CEM iteration's candidates (population x subgoals) onto the 4,096
latents: ``nearest`` (one matrix product of [-2a, 1] and [b, ||b||^2]) against ``two_terms``, the
same argmin with ||b||^2 and -2 a.b computed and summed apart. two_terms / nearest is its gain.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from replan.planner import CEMPlanner, PlannerConfig, nearest
from replan.rem import REM

LATENT_DIM, POOL, SUBGOALS = 10, 4_096, 3


@pytest.fixture(scope="module")
def setting():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    rem = REM(LATENT_DIM, horizon=200)
    pool = rng.normal(size=(POOL, LATENT_DIM)).astype(np.float32)

    planner = CEMPlanner(rem.reachability, LATENT_DIM, PlannerConfig(n_subgoals=SUBGOALS),
                         project=lambda latents: nearest(latents, pool), seed=0)
    return rem, planner, pool[0], pool[1]


@pytest.mark.parametrize("what", ["plan", "rem_only"])
def test_replanning_latency(benchmark, setting, what):
    rem, planner, start, goal = setting
    config = planner.config
    if what == "plan":
        def call():
            planner.reset()
            return planner.plan(start, goal, SUBGOALS)
    else:
        pairs = config.iterations * config.population * (SUBGOALS + 1)
        z_from = np.repeat(start[None], pairs, axis=0)
        z_to = np.repeat(goal[None], pairs, axis=0)

        def call():
            return rem.reachability(z_from, z_to)
    result = benchmark(call)
    assert result is not None


def two_terms(latents: np.ndarray, pool: np.ndarray) -> np.ndarray:
    """``nearest`` with the score's two terms computed apart: the reference."""
    scores = (pool**2).sum(1)[None, :] - 2.0 * (latents @ pool.T)
    return pool[scores.argmin(axis=1)]


@pytest.mark.parametrize("what", ["nearest", "two_terms"])
def test_projection_latency(benchmark, setting, what):
    planner = setting[1]
    pool = np.random.default_rng(1).normal(size=(POOL, LATENT_DIM)).astype(np.float32)
    candidates = np.random.default_rng(2).normal(size=(planner.config.population * SUBGOALS, LATENT_DIM))
    candidates = candidates.astype(np.float32)
    project = nearest if what == "nearest" else two_terms
    result = benchmark(project, candidates, pool)
    np.testing.assert_array_equal(result, two_terms(candidates, pool))
