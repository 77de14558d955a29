"""Proof that REPlan's pieces work, measured on a trained run (``replan-bench diagnose RUN``, and at
the end of every training run), against the simulator's ground truth (evaluation only: DRM never
sees these labels while it trains).

DRM, on held-out random-exploration images:

- robot IoU: DRM's robot mask (> 0.5) against the ``robot`` segmentation;
- object IoU: DRM's object mask (> 0.5; the cells its appearance prototypes call objects, see
  ``DRM.fit_object_appearance``) against the union of the task's goal objects;
- object position error: a linear map (with bias) from the objects' z^where centres to their
  planar positions, fitted on the even episodes and measured on the odd ones, in metres (mean
  Euclidean error over all those frames), next to the error of a probe that ignores the image.
  The map is fitted with a Huber loss, so the few frames where the chosen cell is not the object
  (the puck hidden under the gripper) do not bend it; they still count in the error;
- object-cell hit rate: how often the cell ``state_latent`` chose has its centre on the object
  (within 2 px of its ground-truth mask), next to the same for the most present cell;
- reconstruction error: mean squared error per pixel, images in [0, 1];
- the decomposition figure (Fig. 4).

Consistency with the physical state (Fig. 5) and REM's heatmap (Fig. 6): ``replan/consistency.py``.

REM and the planner, on fresh episodes of the trained policy: REM's pair accuracy (positives
within k steps, negatives beyond 2k, as it was trained) and the share of pairs it calls reachable,
the same accuracy on fresh episodes of the policy acting as in training (exploration noise and
random actions: the distribution REM learns from), and the subgoals of one episode (Fig. 3).
"""
from __future__ import annotations

import numpy as np
import torch

from replan.drm import DRM, images_to_tensor
from replan.exploration import StickyRandomActions

POLICY_EPISODES = 4  # fresh episodes of the trained policy for REM's accuracy and the subgoal figure
SCORE_NAMES = {
    "robot_iou": "DRM robot mask vs ground truth (target >= 0.7)",
    "object_iou": "DRM object mask vs ground truth (target >= 0.6)",
    "object_position_error_m": "object position from the latent (REPlan: z^where), linear probe (target <= 0.02 m)",
    "object_position_spread_m": "the same for a probe that ignores the image",
    "object_cell_hit_rate": "frames whose chosen cell is on the object",
    "object_cell_hit_rate_top_pres": "the same had the most present cell been chosen",
    "reconstruction_mse": "per pixel, images in [0, 1]",
    "object_distance_spearman": "latent vs physical distance, object sweep (Fig. 5)",
    "robot_distance_spearman": "latent vs physical distance, robot sweep (Fig. 5)",
    "rem_accuracy_heldout": "REM pair accuracy, fresh policy episodes (target >= 0.85)",
    "rem_heldout_positive_rate": "the share of those pairs REM calls reachable (0 or 1: it tells none apart)",
    "rem_accuracy_heldout_exploring": "REM pair accuracy, fresh episodes of the policy acting as in training",
    "reward_l1_robot_part": "L1 latent distance between seen states: the robot's part",
    "reward_l1_object_part": "... and the objects' part",
}


def collect_labelled(env, episodes: int, seed: int, every: int | None = None) -> dict[str, np.ndarray]:
    """Random-exploration images with their robot/object masks and object positions, every
    ``every`` steps (default: 10 frames an episode), and the episode each frame comes from."""
    labels = env.unwrapped.segmentation_labels
    scene = env.unwrapped.scene
    every = every or max(1, scene.horizon // 10)
    goal_objects = [n for n in scene.goal_targets if n != "ee"]
    policy = StickyRandomActions(1, env.action_space.shape[0], np.random.default_rng(seed))
    images, robot, objects, xy, episode_of = [], [], [], [], []
    for episode in range(episodes):
        env.reset(seed=seed * 10_000 + episode)
        for t in range(scene.horizon):
            if t % every == 0:
                seg = env.unwrapped.render_segmentation()
                images.append(env.unwrapped.render_rgb())
                robot.append(seg == labels["robot"])
                objects.append(np.isin(seg, [labels[n] for n in goal_objects]))
                xy.append([env.unwrapped.object_position(n)[:2] for n in goal_objects])
                episode_of.append(episode)
            env.step(policy()[0])
    return {"images": np.stack(images), "robot": np.stack(robot), "objects": np.stack(objects),
            "object_xy": np.asarray(xy, dtype=np.float64).reshape(len(images), -1),
            "episode": np.asarray(episode_of)}


def object_position_scores(features: np.ndarray, data: dict[str, np.ndarray]) -> dict[str, float]:
    """The objects' planar positions read from ``features`` by a linear map fitted on the even
    episodes and measured on the odd ones (the object barely moves within an episode, so a split
    by episode tests positions the map was not fitted on), next to a probe that ignores the image."""
    fit = data["episode"] % 2 == 0
    return {"object_position_error_m": linear_probe_error(features, data["object_xy"], fit),
            # what the error above must beat to mean anything (pusher_1's puck starts in a narrow strip)
            "object_position_spread_m": linear_probe_error(np.zeros((len(features), 0)), data["object_xy"], fit)}


def _iou(pred: np.ndarray, truth: np.ndarray) -> float:
    union = np.logical_or(pred, truth).sum()
    return float(np.logical_and(pred, truth).sum() / union) if union else 1.0


@torch.no_grad()
def drm_scores(drm: DRM, data: dict[str, np.ndarray], n_objects: int, batch: int = 64) -> dict[str, float]:
    robot, objects, mse, latents, top_present = [], [], [], [], []
    for i in range(0, len(data["images"]), batch):
        x = images_to_tensor(data["images"][i: i + batch])
        out = drm.encode(x)
        robot.append(out.mask_robot[:, 0].numpy() > 0.5)
        objects.append(drm.object_mask(x, out)[:, 0].numpy() > 0.5)
        mse.append(((out.recon - x) ** 2).mean(dim=(1, 2, 3)).numpy())
        latents.append(drm.state_latent(x, n_objects).numpy())
        if n_objects:  # the cells a choice by z^pres alone would take, for comparison
            pres_logit, cell_where, _ = drm._cells(x)
            top = torch.topk(pres_logit, n_objects, dim=1).indices.sort(dim=1).values
            top_present.append(torch.gather(cell_where[..., 2:], 1, top.unsqueeze(-1).expand(-1, -1, 2)).flatten(1))
    robot, objects, latents = np.concatenate(robot), np.concatenate(objects), np.concatenate(latents)
    where = latents[:, latents.shape[1] - 2 * n_objects:]
    scores = {
        "robot_iou": _iou(robot, data["robot"]),
        "object_iou": _iou(objects, data["objects"]) if n_objects else float("nan"),
        "reconstruction_mse": float(np.concatenate(mse).mean()),
    }
    if n_objects:
        scores.update(object_position_scores(where, data))
        scores["object_cell_hit_rate"] = cell_hit_rate(where, data["objects"])
        scores["object_cell_hit_rate_top_pres"] = cell_hit_rate(torch.cat(top_present).numpy(), data["objects"])
    return scores


def linear_probe_error(features: np.ndarray, targets: np.ndarray, fit: np.ndarray | None = None) -> float:
    """Mean Euclidean error (per object) on the frames outside ``fit`` (default: the first half) of a
    linear map fitted on the frames in it: Huber regression per coordinate, or the mean position
    when there are no features."""
    from sklearn.linear_model import HuberRegressor

    if fit is None:
        fit = np.arange(len(features)) < len(features) // 2
    if features.shape[1] == 0:
        predicted = np.broadcast_to(targets[fit].mean(0), targets[~fit].shape)
    else:
        predicted = np.stack([HuberRegressor(alpha=0.0, max_iter=1000).fit(features[fit], targets[fit, j])
                              .predict(features[~fit]) for j in range(targets.shape[1])], axis=1)
    residual = (predicted - targets[~fit]).reshape(int((~fit).sum()), -1, 2)
    return float(np.linalg.norm(residual, axis=-1).mean())


def cell_hit_rate(centres: np.ndarray, object_masks: np.ndarray, tolerance_px: int = 2) -> float:
    """Fraction of frames whose chosen cell centres ((x, y) pairs in [-1, 1]) all lie on the objects'
    ground-truth mask (B,H,W), dilated by ``tolerance_px``."""
    from scipy.ndimage import binary_dilation

    size = object_masks.shape[-1]
    pixels = np.clip(np.round((centres.reshape(len(centres), -1, 2) + 1) / 2 * size - 0.5), 0, size - 1).astype(int)
    structure = np.ones((1, 2 * tolerance_px + 1, 2 * tolerance_px + 1), dtype=bool)
    zone = binary_dilation(object_masks, structure=structure)
    hits = zone[np.arange(len(zone))[:, None], pixels[..., 1], pixels[..., 0]]
    return float(hits.all(axis=1).mean())


def consistency_scores(method, env, seed: int, n: int, figures, reachability=None, metric: str = "rem") -> dict:
    """Fig. 5: Spearman rank correlation of latent vs physical distance over the object and robot
    sweeps, and their t-SNE embeddings (``drm_consistency.png``); Fig. 6 from the same object sweep:
    the subgoal metric's reachability from the start state (``reachability``, REM's by default;
    ``<metric>_heatmap.png``)."""
    from replan.consistency import distance_rank_correlation, embed_2d, object_sweep, robot_sweep
    from replan.figures import consistency_embeddings, reachability_heatmap

    reachability = reachability or method.rem.reachability
    z_dim = method.config.drm.z_ro_mask
    sweeps, scores = {}, {}
    robot_images, robot_xy = robot_sweep(env, seed, n)
    sweeps["robot (z^ro,m)"] = (method.encode(robot_images)[:, :z_dim], robot_xy)
    if method.spec.n_objects:
        object_images, object_xy = object_sweep(env, seed, n)
        object_latents = method.encode(object_images)
        sweeps["object (z^obj,where)"] = (object_latents[:, z_dim: z_dim + 2], object_xy)
        start = method.encode(env.reset(seed=seed)[0]["observation"][None])[0]
        reach = reachability(start, object_latents)
        scores[f"{metric}_reachability_start_mean"] = float(reach.mean())
        scene = env.unwrapped.scene
        start_xy = env.unwrapped.object_position(next(t for t in scene.goal_targets if t != "ee"))[:2]
        reachability_heatmap(scene, object_xy, reach, start_xy, figures / f"{metric}_heatmap.png",
                             metric=metric.upper())
    embeddings = {}
    for name, (latents, xy) in sweeps.items():
        key = name.split()[0]
        scores[f"{key}_distance_spearman"] = distance_rank_correlation(latents, xy)
        embeddings[name] = (embed_2d(latents, seed), xy, scores[f"{key}_distance_spearman"])
    consistency_embeddings(embeddings, figures / "drm_consistency.png")
    return scores


def policy_rollouts(method, envs, seed: int, episodes: int, explore: bool = False, random_action_p: float = 0.0):
    """Fresh episodes of the trained policy on seeds the run never trained or evaluated on, the
    first one recorded; and the generator that drove them. Evaluation mode by default; with
    ``explore`` (and the run's ``random_action_p``) the policy acts as it did while training."""
    from replan.train import run_episodes

    rng = np.random.default_rng(seed)
    horizon = envs.envs[0].unwrapped.scene.horizon
    with method.seeded_acting(seed):
        rollouts = [run_episodes(envs, method, [seed + e], horizon, explore=explore, random_actions=False,
                                 random_action_p=random_action_p, rng=rng, record=e == 0) for e in range(episodes)]
    return rollouts, rng


def rem_scores(method, envs, config, seed: int, episodes: int) -> tuple[dict[str, float], list]:
    """REM's pair accuracy on fresh episodes it never saw: of the evaluation-mode policy (which the
    planner serves; a policy that stands still gives pairs no REM can tell apart), with the share
    of pairs REM calls reachable, and of the policy acting as in training (the pairs REM learns
    from). Also returns the evaluation-mode rollouts."""
    rollouts, rng = policy_rollouts(method, envs, seed, episodes)
    heldout = method.rem.pair_scores(np.concatenate([r.latents for r in rollouts]), rng)
    exploring, rng = policy_rollouts(method, envs, seed + episodes, episodes, explore=True,
                                     random_action_p=config.random_action_p)
    scores = {"rem_accuracy_heldout": heldout["accuracy"], "rem_heldout_positive_rate": heldout["positive_rate"],
              "rem_accuracy_heldout_exploring": method.rem.accuracy(np.concatenate([r.latents for r in exploring]), rng)}
    return scores, rollouts


def policy_scores(method, envs, config, seed: int, episodes: int, images: np.ndarray, figures) -> dict[str, float]:
    """On fresh episodes of the current policy: REM's pair accuracies (``rem_scores``; when the
    method has a REM), and the planner's subgoals of the first episode (``subgoals.png``, Fig. 3)."""
    from replan.figures import subgoal_sequence

    scores = {"policy_episodes": episodes}
    if getattr(method, "rem", None) is not None:
        rem, rollouts = rem_scores(method, envs, config, seed, episodes)
        scores.update(rem)
    else:
        rollouts, _ = policy_rollouts(method, envs, seed, episodes)
    rng = np.random.default_rng(seed)
    sample = images[rng.choice(len(images), size=min(len(images), 2000), replace=False)]
    subgoal_sequence(method, rollouts[0], sample, method.encode(sample), figures / "subgoals.png")
    return scores


def replan_diagnostics(method, envs, config, images: np.ndarray, figures, seed: int = 12345,
                       reachability=None, metric: str = "rem") -> dict:
    """Everything above for a trained REPlan (or an ablation that keeps DRM: ``reachability`` and
    ``metric`` name its subgoal metric), on one environment (``envs``: a 1-env vector env)."""
    from replan.figures import drm_decomposition

    env = envs.envs[0]
    budget = config.budget
    data = collect_labelled(env, budget.diagnose_episodes, seed=seed)
    scores = drm_scores(method.drm, data, method.spec.n_objects)
    scores["heldout_images"] = len(data["images"])
    pick = np.linspace(0, len(data["images"]) - 1, 4).astype(int)
    drm_decomposition(method.drm, data["images"][pick], figures / "drm_decomposition_heldout.png")
    scores.update(consistency_scores(method, env, seed, budget.diagnose_grid, figures, reachability, metric))
    scores.update(policy_scores(method, envs, config, seed + 1, min(POLICY_EPISODES, budget.diagnose_episodes), images,
                                figures))
    scores.update(reward_composition(method.pool, method.config.drm.z_ro_mask, np.random.default_rng(seed)))
    return scores


def reward_composition(latents: np.ndarray, robot_dims: int, rng: np.random.Generator, pairs: int = 4096) -> dict:
    """How much of the L1 latent distance (the reward, Eq. 12) between two seen states is the
    robot's part and how much the objects': means over random pairs of seen latents."""
    i, j = rng.integers(0, len(latents), size=(2, pairs))
    gap = np.abs(latents[i] - latents[j])
    robot, objects = gap[:, :robot_dims].sum(1).mean(), gap[:, robot_dims:].sum(1).mean()
    return {"reward_l1_robot_part": float(robot), "reward_l1_object_part": float(objects)}


def diagnose_run(run: str, episodes: int | None = None, grid: int | None = None) -> dict:
    """Re-measure a run folder's trained model (``replan-bench diagnose RUN``): writes diagnose.json
    and the figures; ``episodes`` / ``grid`` override the budget's diagnose sizes."""
    import dataclasses

    from replan.run_folder import RunFolder
    from replan.train import RunError, load_trained, write_diagnostics

    if episodes is not None and episodes < 2:
        raise RunError(f"--episodes must be at least 2 (the position probe fits on even episodes and "
                       f"measures on odd ones), got {episodes}")
    config, scene, method = load_trained(run)
    budget = dataclasses.replace(config.budget, diagnose_episodes=episodes or config.budget.diagnose_episodes,
                                 diagnose_grid=grid or config.budget.diagnose_grid)
    config = dataclasses.replace(config, budget=budget)
    folder = RunFolder(run)
    images = np.load(folder.path / "exploration.npz")["images"]
    return write_diagnostics(method, config, scene, folder, images)
