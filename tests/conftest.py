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


def pytest_configure(config):
    # third-party noise, not the project's: ManiSkill's tensors on NumPy 2, and gymnasium's checker
    # pointing out that unbounded goal spaces (Gymnasium-Robotics style) are unbounded
    config.addinivalue_line("filterwarnings", "ignore:.*__array_wrap__ must accept context:DeprecationWarning")
    config.addinivalue_line("filterwarnings", "ignore:.*Box observation space m(in|ax)imum value is:UserWarning")
