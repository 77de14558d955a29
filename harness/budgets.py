"""The budgets a run can be given, by name; the CLI, the config and the report read them here.

A budget fixes how much a run trains and measures; everything else about a run is its config.

- ``smoke``: the whole pipeline in about a minute on 2 CPU cores (the end-to-end tests use it);
- ``quick``: a laptop-sized run on 2 CPU cores;
- ``paper``: the paper's protocol (Sec. IV): 500-step episodes, 5 episodes per epoch, 1500
  epochs (2000 for ``pusher_2`` and ``pick_place``, its tasks 2 and 3), 30 evaluation goals,
  128x128 images; for a GPU or a cluster.
"""

from __future__ import annotations

from dataclasses import dataclass

LONG_TASKS = ("pusher_2", "pick_place")  # the paper's tasks 2 and 3: epochs_long_tasks applies


@dataclass(frozen=True)
class Budget:
    name: str
    exploration_episodes: int  # random-policy episodes whose images train the representation
    representation_steps: int  # DRM (or VAE) training steps on those images
    representation_batch: int
    epochs: int
    episodes_per_epoch: int
    random_epochs: int  # epochs whose actions are uniformly random (TD3's warm-up)
    policy_updates_per_epoch: int
    rem_steps_per_epoch: int
    batch_size: int
    eval_goals: int
    eval_every: int  # epochs between evaluations (the last epoch is always evaluated)
    horizon: int | None = None  # None: the task file's horizon
    image_size: int = 64
    epochs_long_tasks: int | None = None  # pusher_2 / pick_place in the paper budget
    diagnose_episodes: int = 16  # held-out exploration episodes for the diagnostics (studies/diagnose.py)
    diagnose_grid: int = 10  # n x n grid of the object and robot sweeps (rlcore/consistency.py)


BUDGETS: dict[str, Budget] = {
    "smoke": Budget("smoke", exploration_episodes=2, representation_steps=20, representation_batch=8,
                    epochs=2, episodes_per_epoch=1, random_epochs=1, policy_updates_per_epoch=20,
                    rem_steps_per_epoch=10, batch_size=64, eval_goals=2, eval_every=1, horizon=40,
                    diagnose_episodes=2, diagnose_grid=4),
    "quick": Budget("quick", exploration_episodes=40, representation_steps=3000, representation_batch=16,
                    epochs=150, episodes_per_epoch=2, random_epochs=3, policy_updates_per_epoch=200,
                    rem_steps_per_epoch=100, batch_size=256, eval_goals=10, eval_every=25),
    "paper": Budget("paper", exploration_episodes=200, representation_steps=100_000, representation_batch=16,
                    epochs=1500, episodes_per_epoch=5, random_epochs=10, policy_updates_per_epoch=1000,
                    rem_steps_per_epoch=500, batch_size=256, eval_goals=30, eval_every=50, horizon=500,
                    image_size=128, epochs_long_tasks=2000),
}
