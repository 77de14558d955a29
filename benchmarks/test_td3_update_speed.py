"""One TD3 update (batch 256, 3 x 256 MLPs, the recipe's TD3Config) against the textbook update and
against its floor, the matrix products alone.

    .venv/bin/python -m pytest benchmarks/test_td3_update_speed.py -n 0 --benchmark-enable \
        --benchmark-columns=mean,ops

One round is one cycle of ``policy_delay`` updates (that many critic steps, one actor step and one
target averaging), on the sizes of ``td3-her`` on ``push`` from the true state (17 state
numbers, a 3-number goal, 2 actions), one torch thread, as in a run:
- ``ours``: ``rlcore.td3.TD3.train`` (fused Adam, the actor's step through Q1 alone, foreach
  target averaging);
- ``textbook``: the same update written plainly (``tests/td3_reference.py``), on copies of the same
  networks and batch; results agree up to float rounding (tests/test_replan_components.py);
- ``gemm_floor``: the matrix products such a cycle must compute, with nothing else: target actor,
  target critics, critics forward and backward, and the actor's step (actor forward and backward,
  Q1 forward and its input gradient). No update of these networks can be faster without computing
  less, so ours / gemm_floor is what is left to gain.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rlcore.td3 import TD3, TD3Config
from tests.td3_reference import TextbookTD3

BATCH, OBS, GOAL, ACTION = 256, 17, 3, 2
CONFIG = TD3Config(target_clip=(-50.0, 0.0))


def _batch(rng: np.random.Generator) -> dict[str, torch.Tensor]:
    batch = {k: torch.as_tensor(rng.normal(size=(BATCH, d)).astype(np.float32))
             for k, d in (("obs", OBS), ("next_obs", OBS), ("goal", GOAL))}
    batch["action"] = torch.as_tensor(rng.uniform(-1, 1, size=(BATCH, ACTION)).astype(np.float32))
    batch["reward"] = -torch.as_tensor(rng.integers(0, 2, size=BATCH).astype(np.float32))
    return batch


def gemm_shapes(config: TD3Config) -> list[tuple[int, int, int]]:
    """(m, k, n) of every matrix product of one cycle of ``policy_delay`` updates."""
    actor = [OBS + GOAL, *config.hidden, ACTION]
    critic = [OBS + GOAL + ACTION, *config.hidden, 1]

    def forward(widths):
        return [(BATCH, a, b) for a, b in zip(widths[:-1], widths[1:], strict=True)]

    def backward(widths, weights: bool):  # input gradients past the first layer, weight gradients
        layers = list(zip(widths[:-1], widths[1:], strict=True))
        inputs = [(BATCH, b, a) for a, b in layers[1:]]
        return inputs + ([(a, BATCH, b) for a, b in layers] if weights else [])

    critic_step = forward(actor) + 4 * forward(critic) + 2 * backward(critic, weights=True)
    actor_step = (forward(actor) + forward(critic) + backward(critic, weights=False)
                  + [(BATCH, critic[1], critic[0])] + backward(actor, weights=True))
    return config.policy_delay * critic_step + actor_step


@pytest.fixture(scope="module")
def setting():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    agent = TD3(OBS, GOAL, ACTION, CONFIG)
    return agent, TextbookTD3(agent), _batch(np.random.default_rng(0))


@pytest.mark.parametrize("what", ["ours", "textbook", "gemm_floor"])
def test_td3_update_cycle(benchmark, setting, what):
    agent, textbook, batch = setting
    if what == "gemm_floor":
        operands = [(torch.randn(m, k), torch.randn(k, n), torch.empty(m, n)) for m, k, n in gemm_shapes(CONFIG)]

        def cycle():  # into preallocated outputs: the products' arithmetic, not the allocator's page faults
            return [torch.mm(a, b, out=out) for a, b, out in operands]
    else:
        train = agent.train if what == "ours" else textbook.train

        def cycle():
            for _ in range(CONFIG.policy_delay):
                train(batch)
            return True
    benchmark.extra_info["updates_per_round"] = CONFIG.policy_delay
    assert benchmark(cycle)
