"""Session-scoped environment fixtures (see tests/helpers.py for the cache and helpers).

Building a SAPIEN environment is the expensive part of this suite: the first one in a process
imports ManiSkill and compiles shaders (several seconds), later ones take a fraction of a second.
Tests therefore take environments from the ``make_env`` fixture, cached per (task, sim, obs_mode,
keyword arguments), and reset them before relying on any state.
"""

from __future__ import annotations

import pytest

import sims
from tests.helpers import cached_env, close_cached_envs


@pytest.fixture(scope="session")
def make_env():
    """``make_env(task, sim, obs_mode="state", **kwargs)`` -> the session's cached environment."""
    yield cached_env
    close_cached_envs()


@pytest.fixture
def fresh_env():
    """``fresh_env(task, sim, obs_mode="state", **kwargs)`` -> a new environment, closed after the test."""
    made = []

    def factory(task, sim, obs_mode="state", **kwargs):
        env = sims.make(task, sim=sim, obs_mode=obs_mode, **kwargs)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()


# The heaviest test files first (their seconds in a `pytest --durations=0` run on 2 cores: 285 s for
# test_ablations.py down to 33 s for test_compare.py), so that pytest-xdist's loadfile scheduling
# (with --no-loadscope-reorder, pyproject.toml: by default it orders files by their number of tests)
# hands them out before the light ones and the two workers finish together. Unlisted files follow.
HEAVY_FIRST = ("test_ablations.py", "test_sweep.py", "test_transfer.py", "test_train.py", "test_leap_ris.py",
               "test_goal_env.py", "test_regression_golden.py", "test_baselines.py", "test_drgrl.py",
               "test_drm_warm_start.py", "test_cli.py", "test_vector.py", "test_true_state.py", "test_compare.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file keeps its own order


def pytest_configure(config):
    # third-party noise, not the project's: ManiSkill's tensors on NumPy 2, and gymnasium's checker
    # pointing out that unbounded goal spaces (Gymnasium-Robotics style) are unbounded
    config.addinivalue_line("filterwarnings", "ignore:.*__array_wrap__ must accept context:DeprecationWarning")
    config.addinivalue_line("filterwarnings", "ignore:.*Box observation space m(in|ax)imum value is:UserWarning")
