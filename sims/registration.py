"""Gymnasium registration: every task file becomes ``replan_bench/<name>-v0`` (``sim=`` argument)."""

from __future__ import annotations

import gymnasium as gym

from sims.tasks import task_names


def _entry(task: str):
    def make_env(**kwargs):
        import sims

        return sims.make(task, **kwargs)

    return make_env


def register_envs() -> None:
    for name in task_names():
        env_id = f"replan_bench/{name}-v0"
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=_entry(name), disable_env_checker=False)


register_envs()
