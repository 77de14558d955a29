"""replan-bench simulators: YAML task scenes compiled into PyBullet and ManiSkill3/SAPIEN.

    env = sims.make("pusher_1", sim="pybullet", obs_mode="rgb")
    env = sims.make("path/to/my_task.yaml", sim="sapien")
    env = gymnasium.make("replan_bench/pusher_1-v0", sim="sapien")
    envs = sims.make_vector("pusher_1", sim="sapien", num_envs=4)   # a gymnasium VectorEnv

This package knows nothing of learning; learning code sees only the GoalEnv it returns.
"""

from __future__ import annotations

from sims.choices import SIMULATORS
from sims.goal_env import OBS_MODES, ReplanGoalEnv
from sims.scene import Scene, SceneError
from sims.tasks import UnknownTaskError, load_task, task_names
from sims.vector import make_vector


def make(task: str, sim: str = "pybullet", obs_mode: str = "rgb", **kwargs) -> ReplanGoalEnv:
    """Build the GoalEnv of ``task`` (a name from ``tasks/`` or a path to a YAML) in ``sim``.

    Keyword arguments: ``image_size`` (64 default, 128 the paper's), ``render_sim`` (hybrid mode:
    physics in ``sim``, rendering in ``render_sim``), ``robot_variant`` ('light' or 'full'),
    ``sim_backend`` (SAPIEN only: 'physx_cpu' or 'physx_cuda').
    """
    scene = task if isinstance(task, Scene) else load_task(task)
    return ReplanGoalEnv(scene, sim=sim, obs_mode=obs_mode, **kwargs)


__all__ = ["OBS_MODES", "SIMULATORS", "ReplanGoalEnv", "Scene", "SceneError", "UnknownTaskError", "make", "make_vector", "task_names"]

import sims.registration  # noqa: E402,F401  (registers replan_bench/<task>-v0 with gymnasium)
