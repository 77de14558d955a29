"""Helpers shared by the tests: the session's environment cache, seeded actions, RSS, images."""

from __future__ import annotations

import os

import numpy as np
import pytest
from scipy.spatial import ConvexHull

import sims
from sims.camera import CameraModel
from sims.choices import SIMULATORS
from sims.goal_env import ReplanGoalEnv

TASKS = sims.task_names()

_CACHE: dict[tuple, ReplanGoalEnv] = {}


def cached_env(task: str, sim: str, obs_mode: str = "state", **kwargs) -> ReplanGoalEnv:
    """The session's one environment for these arguments, built on first use.

    A cached environment carries whatever the previous test left in it: reset before use.
    """
    key = (task, sim, obs_mode, tuple(sorted(kwargs.items())))
    env = _CACHE.get(key)
    if env is None or env._closed:
        env = _CACHE[key] = sims.make(task, sim=sim, obs_mode=obs_mode, **kwargs)
    return env


def close_cached_envs() -> None:
    for env in _CACHE.values():
        env.close()
    _CACHE.clear()


def seeded_actions(env: ReplanGoalEnv, n: int, seed: int) -> np.ndarray:
    """A fixed, seeded action sequence in the task's action space."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, size=(n, *env.action_space.shape)).astype(np.float32)


def rss_bytes() -> int:
    """Resident set size of this process now (not the peak), in bytes."""
    try:
        import psutil
    except ImportError:  # psutil is not a project dependency; Linux has /proc
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    return psutil.Process().memory_info().rss


def task_sim_params(obs_modes=("state",), tasks=None, simulators=SIMULATORS):
    """pytest params for every (task, sim, obs_mode), with readable ids."""
    return [
        pytest.param(task, sim, mode, id=f"{task}-{sim}-{mode}")
        for task in (TASKS if tasks is None else tasks)
        for sim in simulators
        for mode in obs_modes
    ]


# --- images -----------------------------------------------------------------------------------
def label_centroid(seg: np.ndarray, label: int) -> tuple[np.ndarray, int]:
    """(u, v) centroid of the pixels carrying ``label`` and their count."""
    vs, us = np.nonzero(seg == label)
    if len(us) == 0:
        return np.array([np.nan, np.nan]), 0
    return np.array([us.mean(), vs.mean()]), len(us)


def _rotation(q_wxyz) -> np.ndarray:
    w, x, y, z = q_wxyz
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def surface_points(body, position, q_wxyz, n: int = 48) -> np.ndarray:
    """Points on the surface of a box / cylinder / sphere (scene body) at a pose, world frame."""
    if body.shape == "box":
        hx, hy, hz = body.half_size
        local = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    elif body.shape == "cylinder":
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        ring = np.stack([body.radius * np.cos(a), body.radius * np.sin(a)], axis=1)
        h = body.height / 2
        local = np.concatenate([np.c_[ring, np.full(n, h)], np.c_[ring, np.full(n, -h)]])
    else:
        u = np.linspace(0, np.pi, n // 2)
        v = np.linspace(0, 2 * np.pi, n, endpoint=False)
        uu, vv = np.meshgrid(u, v)
        r = body.radius
        local = np.stack([r * np.sin(uu) * np.cos(vv), r * np.sin(uu) * np.sin(vv), r * np.cos(uu)], -1).reshape(-1, 3)
    return np.asarray(position) + local @ _rotation(q_wxyz).T


def silhouette(camera: CameraModel, body, position, q_wxyz) -> tuple[np.ndarray, float]:
    """Centroid (u, v) and area (px^2) of the body's projected outline (the convex hull of its
    projected surface), computed from :meth:`CameraModel.project` alone.

    For a flat upright puck under the top-down task camera this lies within ~0.1 px of the
    projection of the *top face's* centre (what the camera sees), not of the body's centre: the
    visible side band towards the image centre is thin. For taller boxes the hull accounts for it.
    """
    uv = camera.project(surface_points(body, position, q_wxyz))
    hull = ConvexHull(uv)
    poly = uv[hull.vertices]
    x, y = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2
    cx = ((x + x1) * cross).sum() / (6 * area)
    cy = ((y + y1) * cross).sum() / (6 * area)
    return np.array([cx, cy]), abs(area)


def top_face_point(body, position) -> np.ndarray:
    """Centre of an upright body's top face (the sphere's centre for a sphere)."""
    p = np.asarray(position, dtype=np.float64).copy()
    if body.shape != "sphere":
        p[2] += body.half_height
    return p
