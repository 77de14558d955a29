"""The random actions that replace the policy's while it explores (rlcore/exploration.py)."""

from __future__ import annotations

import numpy as np
import pytest

from rlcore.exploration import PolicyRandomActions


def _policy(n: int = 3, dim: int = 2) -> np.ndarray:
    return np.full((n, dim), 0.5, dtype=np.float32)  # a policy that always asks for the same action


def test_epsilon_replaces_each_action_alone_with_probability_p():
    randomise = PolicyRandomActions("epsilon", 0.3, 1000, np.random.default_rng(0))
    actions = randomise(_policy(1000))
    replaced = np.any(actions != 0.5, axis=1)
    assert 0.25 < replaced.mean() < 0.35
    assert np.all(np.abs(actions) <= 1.0)


def test_sticky_holds_one_random_action_for_a_number_of_steps_in_its_range():
    randomise = PolicyRandomActions("sticky", 1.0, 1, np.random.default_rng(1), hold=(4, 4))
    steps = [randomise(_policy(1)).copy() for _ in range(8)]
    first, second = steps[0], steps[4]
    assert all(np.array_equal(s, first) for s in steps[:4]), "the same random action for 4 steps"
    assert not np.array_equal(first, _policy(1)) and not np.array_equal(second, first), "then a new one"


def test_sticky_at_its_defaults_makes_about_a_third_of_the_actions_random():
    randomise = PolicyRandomActions("sticky", 0.06, 200, np.random.default_rng(2), hold=(5, 14))
    random = [np.any(randomise(_policy(200)) != 0.5, axis=1) for _ in range(100)]
    assert 0.25 < np.mean(random) < 0.45


def test_no_random_actions_when_p_is_zero_or_the_scheme_is_unknown():
    rng = np.random.default_rng(3)
    state = rng.bit_generator.state
    assert np.array_equal(PolicyRandomActions("sticky", 0.0, 3, rng)(_policy()), _policy())
    assert rng.bit_generator.state == state, "p = 0 draws nothing: training's draws are unchanged"
    with pytest.raises(ValueError, match="unknown random-action scheme 'ou'"):
        PolicyRandomActions("ou", 0.1, 3, rng)
