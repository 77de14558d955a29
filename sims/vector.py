"""Several copies of one task stepped together: ``sims.make_vector(task, sim, num_envs)``.

Returns a Gymnasium ``VectorEnv`` of :class:`~sims.goal_env.ReplanGoalEnv` (autoreset disabled:
every episode is reset by the caller, as goal-conditioned training does):

- PyBullet: ``num_envs`` environments in worker processes (``AsyncVectorEnv``), one in-process
  for ``num_envs = 1``.
- SAPIEN on a GPU (``sim_backend="physx_cuda"``): :class:`SapienVectorEnv`, every copy in one
  ManiSkill environment (GPU-parallel simulation, one batched render for all cameras).
- SAPIEN on a CPU (``physx_cpu``): ManiSkill simulates one copy per process, so ``num_envs > 1``
  are worker processes; ``num_envs = 1`` is a one-row :class:`SapienVectorEnv`, the same class a
  GPU runs with N rows, so the CPU tests exercise the batched code.

``sim_backend="auto"`` picks ``physx_cuda`` when torch sees a CUDA GPU. Reproducibility: on CPU
backends a fixed seed and ``num_envs`` give identical episodes; PhysX's GPU solver is not bitwise
deterministic (its contact ordering depends on the GPU's scheduling), so GPU runs repeat only
statistically.
"""

from __future__ import annotations

import functools
from copy import deepcopy

import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import concatenate, iterate

from sims.choices import check_sim_backend, check_simulator
from sims.goal_env import ReplanGoalEnv
from sims.scene import Scene
from sims.tasks import load_task


def resolve_sim_backend(sim_backend: str | None) -> str:
    """``auto``/None -> ``physx_cuda`` when a CUDA GPU is visible, else ``physx_cpu``."""
    if sim_backend in (None, "auto"):
        import torch

        return "physx_cuda" if torch.cuda.is_available() else "physx_cpu"
    return check_sim_backend(sim_backend)


def make_vector(task: str | Scene, sim: str = "pybullet", num_envs: int = 1, obs_mode: str = "rgb", *,
                sim_backend: str | None = "auto", **kwargs):
    """``num_envs`` environments of ``task`` in ``sim`` as one VectorEnv (see the module docstring).

    Keyword arguments are those of :func:`sims.make` (``image_size``, ``robot_variant``, ...);
    ``sim_backend`` applies to SAPIEN only.
    """
    check_simulator(sim)
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}")
    scene = task if isinstance(task, Scene) else load_task(task)
    if sim == "sapien":
        backend = resolve_sim_backend(sim_backend)
        hybrid = kwargs.get("render_sim") not in (None, "sapien")
        if hybrid and backend == "physx_cuda":
            raise ValueError("hybrid mode (render_sim) copies each state between two simulators one "
                             "environment at a time: use sim_backend='physx_cpu'")
        if not hybrid and (backend == "physx_cuda" or num_envs == 1):
            kwargs.pop("render_sim", None)
            return SapienVectorEnv(scene, num_envs, obs_mode, sim_backend=backend, **kwargs)
        kwargs["sim_backend"] = backend
    from sims import make

    factory = functools.partial(make, scene, sim=sim, obs_mode=obs_mode, **kwargs)
    if num_envs == 1:
        return SyncVectorEnv([factory], autoreset_mode=AutoresetMode.DISABLED)
    return AsyncVectorEnv([factory] * num_envs, context="spawn", autoreset_mode=AutoresetMode.DISABLED)


class SapienVectorEnv(SyncVectorEnv):
    """``num_envs`` SAPIEN GoalEnvs sharing one ManiSkill environment (``sims.sapien_backend.SapienScenes``).

    Each sub-environment is an ordinary :class:`ReplanGoalEnv` over one row of the batch
    (``.envs[i]``, as in ``SyncVectorEnv``), so goals, rewards and observations are computed by the
    same code as everywhere else. ``step`` runs the GoalEnv's phases across all rows: every row's
    action becomes joint targets, the batch takes one physics step, then every row observes (one
    batched render). ``reset`` likewise renders all goal images at once and all first frames at
    once. Autoreset is disabled; ``options={"reset_mask": ...}`` resets some rows only.
    """

    def __init__(self, scene: Scene, num_envs: int, obs_mode: str = "rgb", *, sim_backend: str = "physx_cuda",
                 image_size=None, robot_variant: str | None = None, render_mode: str | None = "rgb_array"):
        from sims.sapien_backend import SapienScenes  # imported here: PyBullet-only users never load SAPIEN

        if isinstance(image_size, int):
            image_size = (image_size, image_size)
        width, height = image_size or (scene.camera.width, scene.camera.height)
        self.scenes = SapienScenes(scene, (width, height), robot_variant, sim_backend, num_envs)
        views = self.scenes.views()
        fns = [functools.partial(ReplanGoalEnv, scene, sim="sapien", obs_mode=obs_mode, backend=view,
                                 render_mode=render_mode, robot_variant=robot_variant) for view in views]
        try:
            super().__init__(fns, autoreset_mode=AutoresetMode.DISABLED)
        except Exception:
            self.scenes.close()
            raise
        self.substeps = scene.physics.substeps

    def _goal_envs(self) -> list[ReplanGoalEnv]:
        return [env.unwrapped for env in self.envs]

    def reset(self, *, seed=None, options=None):
        if seed is None or isinstance(seed, int):
            seed = [None if seed is None else seed + i for i in range(self.num_envs)]
        if len(seed) != self.num_envs:
            raise ValueError(f"got {len(seed)} seeds for {self.num_envs} environments")
        options = dict(options or {})
        mask = np.asarray(options.pop("reset_mask", np.ones(self.num_envs, dtype=bool)), dtype=bool)
        if mask.shape != (self.num_envs,) or not mask.any():
            raise ValueError(f"options['reset_mask'] must be {self.num_envs} booleans, at least one true")
        rows = [i for i in range(self.num_envs) if mask[i]]
        envs = self._goal_envs()
        for i in rows:
            envs[i]._begin_reset(seed[i], options)
        for i in rows:
            envs[i]._take_goal_image()
        for i in rows:
            envs[i]._set_start()
        infos = {}
        for i in rows:
            self._env_obs[i], info = envs[i]._reset_observation()
            infos = self._add_info(infos, info, i)
        self._terminations[mask] = False
        self._truncations[mask] = False
        self._observations = concatenate(self.single_observation_space, self._env_obs, self._observations)
        return self._copy(self._observations), infos

    def step(self, actions):
        envs = self._goal_envs()
        for env, action in zip(envs, iterate(self.action_space, actions), strict=True):
            env._apply_action(action)
        self.scenes.step(self.substeps)
        infos = {}
        for i, env in enumerate(envs):
            (self._env_obs[i], self._rewards[i], self._terminations[i], self._truncations[i], info) = env._finish_step()
            infos = self._add_info(infos, info, i)
        self._observations = concatenate(self.single_observation_space, self._env_obs, self._observations)
        return (self._copy(self._observations), np.copy(self._rewards), np.copy(self._terminations),
                np.copy(self._truncations), infos)

    def _copy(self, observations):
        return deepcopy(observations) if self.copy else observations

    def close_extras(self, **kwargs):
        super().close_extras(**kwargs)
        self.scenes.close()
