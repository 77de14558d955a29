"""Does the representation follow the physical state? Sweeps for the paper's Fig. 5 and Fig. 6.

The simulator places things on a grid (evaluation only; DRM never sees these states while it trains):

- object sweep: the robot at its start pose, the first goal object at rest on a grid over the
  robot's workspace (points inside an obstacle or under the gripper left out);
- robot sweep: the objects moved out of view, the end effector on a grid over the workspace at
  the task's end-effector height.

Fig. 5: DRM's object latents (z^{obj,where}) over the object sweep and its robot latents
(z^{ro,m}) over the robot sweep, embedded in 2-D by t-SNE and coloured by position; and how
monotone latent distance is in physical distance: Spearman's rank correlation between the
pairwise latent and the pairwise planar distances (1: the latent orders states exactly as space).

Fig. 6: REM's reachability R(z_now, z) from an episode's start state to the object sweep's states
(robot at its start pose in both), drawn over the table with the obstacles.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import pdist
from scipy.stats import spearmanr

OUT_OF_VIEW = np.array([5.0, 5.0, -2.0])  # where objects go for the robot sweep (below the floor, far away)


def grid(low, high, n: int) -> np.ndarray:
    """An n x n grid of planar points over [low, high] (x varies fastest)."""
    xs, ys = np.linspace(low[0], high[0], n), np.linspace(low[1], high[1], n)
    return np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)


def object_sweep(env, seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Images (M,H,W,3) of the first goal object at rest on an n x n workspace grid, and its (M,2) positions."""
    base = env.unwrapped
    scene = base.scene
    env.reset(seed=seed)
    name = next(t for t in scene.goal_targets if t != "ee")
    obj = scene.object(name)
    low, high = scene.robot.workspace.low, scene.robot.workspace.high
    ee = base.ee_position()
    margin = obj.footprint_radius + 0.005
    points = [p for p in grid(low, high, n)
              if not any(o.contains_xy(*p, margin=margin) for o in scene.obstacles)
              and np.hypot(*(p - ee[:2])) > margin + 0.03]
    images = []
    for x, y in points:
        base.set_state(base.state_with(objects={name: [x, y, obj.half_height]}))
        images.append(base.render_rgb())
    return np.stack(images), np.asarray(points)


def robot_sweep(env, seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Images of the end effector on an n x n workspace grid with every object out of view, and the (M,2) targets."""
    base = env.unwrapped
    scene = base.scene
    env.reset(seed=seed)
    away = {name: OUT_OF_VIEW + [i, 0, 0] for i, name in enumerate(base.get_state().objects)}
    points = grid(scene.robot.workspace.low, scene.robot.workspace.high, n)
    images = []
    for x, y in points:
        base.set_state(base.state_with(ee_xyz=[x, y, scene.robot.ee_height], objects=away))
        images.append(base.render_rgb())
    return np.stack(images), points


def distance_rank_correlation(latents: np.ndarray, positions: np.ndarray) -> float:
    """Spearman's rho between pairwise latent (Euclidean) and pairwise planar distances."""
    return float(spearmanr(pdist(latents), pdist(positions)).statistic)


def embed_2d(latents: np.ndarray, seed: int = 0) -> np.ndarray:
    """t-SNE of the latents to 2-D (perplexity scaled to the number of points)."""
    from sklearn.manifold import TSNE

    perplexity = float(min(30.0, max(5.0, (len(latents) - 1) / 4)))
    return TSNE(2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(latents)

