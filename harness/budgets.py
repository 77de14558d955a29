"""The budgets a run can be given, by name; the CLI, the config and the report read them here.

A budget fixes how much a run trains and measures; everything else about a run is its config.

- ``smoke``: the whole pipeline in about a minute on 2 CPU cores (the end-to-end tests use it),
  evaluated once, after its second and last epoch;
- ``quick``: 200,000 RL environment steps (the exploration episodes come on top), 0.4 policy
  updates per env step, 30 evaluation goals every 20,000 steps: a run of hours on 2 CPU cores;
- ``long``: the same for 1,000,000 environment steps, an evaluation every 50,000;
- ``paper``: the paper's protocol (Sec. IV): 500-step episodes, 5 episodes per epoch, 1500
  epochs (2000 for ``pusher_2`` and ``pick_place``, its tasks 2 and 3), 30 evaluation goals,
  128x128 images; for a GPU or a cluster.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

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
    # a budget defined by environment steps (quick, long): ``for_horizon`` turns these into the
    # epochs, updates, evaluations and warm-up above for a task's episode length
    env_steps: int | None = None  # RL environment steps, the warm-up's included
    updates_per_env_step: float | None = None
    eval_every_env_steps: int | None = None
    random_env_steps: int | None = None  # the warm-up's uniformly random steps

    def for_horizon(self, horizon: int) -> Budget:
        """This budget with ``epochs``, ``policy_updates_per_epoch``, ``eval_every`` and
        ``random_epochs`` counted for ``horizon``-step episodes (``episodes_per_epoch`` an epoch),
        where it is defined by environment steps; unchanged otherwise."""
        if self.env_steps is None:
            return self
        per_epoch = self.episodes_per_epoch * (self.horizon or horizon)
        return replace(self, epochs=math.ceil(self.env_steps / per_epoch),
                       policy_updates_per_epoch=max(1, round((self.updates_per_env_step or 0.0) * per_epoch)),
                       eval_every=max(1, round((self.eval_every_env_steps or self.env_steps) / per_epoch)),
                       random_epochs=math.ceil((self.random_env_steps or 0) / per_epoch))


BUDGETS: dict[str, Budget] = {
    "smoke": Budget("smoke", exploration_episodes=2, representation_steps=10, representation_batch=8,
                    epochs=2, episodes_per_epoch=1, random_epochs=1, policy_updates_per_epoch=20,
                    rem_steps_per_epoch=10, batch_size=64, eval_goals=2, eval_every=2, horizon=40,
                    diagnose_episodes=2, diagnose_grid=4),
    # epochs, random_epochs, policy_updates_per_epoch and eval_every of quick and long are
    # for_horizon's: what is written here is push's (100-step episodes)
    "quick": Budget("quick", exploration_episodes=40, representation_steps=3000, representation_batch=16,
                    epochs=1000, episodes_per_epoch=2, random_epochs=5, policy_updates_per_epoch=80,
                    rem_steps_per_epoch=100, batch_size=256, eval_goals=30, eval_every=100,
                    env_steps=200_000, updates_per_env_step=0.4, eval_every_env_steps=20_000, random_env_steps=1_000),
    "long": Budget("long", exploration_episodes=40, representation_steps=3000, representation_batch=16,
                   epochs=5000, episodes_per_epoch=2, random_epochs=5, policy_updates_per_epoch=80,
                   rem_steps_per_epoch=100, batch_size=256, eval_goals=30, eval_every=250,
                   env_steps=1_000_000, updates_per_env_step=0.4, eval_every_env_steps=50_000, random_env_steps=1_000),
    "paper": Budget("paper", exploration_episodes=200, representation_steps=100_000, representation_batch=16,
                    epochs=1500, episodes_per_epoch=5, random_epochs=10, policy_updates_per_epoch=1000,
                    rem_steps_per_epoch=500, batch_size=256, eval_goals=30, eval_every=50, horizon=500,
                    image_size=128, epochs_long_tasks=2000),
}
