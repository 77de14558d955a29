"""REPlan's diagnostics: its pieces measured on a trained run against the simulator's ground truth
(``rlcore/probes.py``: evaluation only, DRM never sees these labels while it trains).

DRM, on held-out random-exploration images:

- robot IoU: DRM's robot mask (> 0.5) against the ``robot`` segmentation;
- object IoU: DRM's object mask (> 0.5; the cells its appearance prototypes call objects, see
  ``DRM.fit_object_appearance``) against the union of the task's goal objects;
- object position error: a linear map (with bias) from the objects' z^where centres to their
  planar positions (``rlcore.probes.object_position_scores``), in metres, next to the error of
  a probe that ignores the image;
- object-cell hit rate: how often the cell ``state_latent`` chose has its centre on the object
  (within 2 px of its ground-truth mask), next to the same for the most present cell;
- reconstruction error: mean squared error per pixel, images in [0, 1];
- the decomposition figure (Fig. 4).

Consistency with the physical state (Fig. 5: Spearman's rho of latent against physical distance
over the sweeps of ``rlcore/consistency.py``) and REM's heatmap (Fig. 6).

DRM on the policy's own frames (``policy_frame_scores``): fresh episodes of the policy acting as in
training, every step labelled; the object position read by the random frames' probe, frame by
frame and as REPlan's episodes read it (``drm.hold_unseen_objects``), and the share of frames in
which the object shows. The policy pushes, so its hand covers the object far more often than
random exploration's does.

REM and the planner, on fresh episodes of the trained policy: REM's pair accuracy (positives
within k steps, negatives beyond 2k, as it was trained) and the share of pairs it calls reachable,
the same accuracy on fresh episodes of the policy acting as in training (exploration noise and
random actions: the distribution REM learns from), and the subgoals of one episode (Fig. 3).
"""

from __future__ import annotations

import numpy as np
import torch

from replan.drm import DRM
from rlcore.consistency import distance_rank_correlation, embed_2d, object_sweep, robot_sweep
from rlcore.conv import images_to_tensor
from rlcore.plots import consistency_embeddings, plt, reachability_heatmap, save, subgoal_sequence
from rlcore.probes import (
    DIAGNOSE_SEED,
    POLICY_EPISODES,
    cell_hit_rate,
    collect_labelled,
    collect_labelled_policy,
    iou,
    linear_probe_error,
    object_position_scores,
    policy_rollouts,
)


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
            pres_logit, cell_where, _ = drm.cell_latents(x)
            top = torch.topk(pres_logit, n_objects, dim=1).indices.sort(dim=1).values
            top_present.append(torch.gather(cell_where[..., 2:], 1, top.unsqueeze(-1).expand(-1, -1, 2)).flatten(1))
    robot, objects, latents = np.concatenate(robot), np.concatenate(objects), np.concatenate(latents)
    where = latents[:, latents.shape[1] - 2 * n_objects:]
    scores = {
        "robot_iou": iou(robot, data["robot"]),
        "object_iou": iou(objects, data["objects"]) if n_objects else float("nan"),
        "reconstruction_mse": float(np.concatenate(mse).mean()),
    }
    if n_objects:
        scores.update(object_position_scores(where, data))
        scores["object_cell_hit_rate"] = cell_hit_rate(where, data["objects"])
        scores["object_cell_hit_rate_top_pres"] = cell_hit_rate(torch.cat(top_present).numpy(), data["objects"])
    return scores


def held_object_latents(method, data: dict) -> np.ndarray:
    """The objects' z^where (unscaled) of each episode's frames (``data``: every step, in order,
    ``data["episode"]`` numbering them) read as REPlan's episodes read them: the first frame on its
    own, then each with ``encode_step`` from the one before."""
    columns, latents = method.subgoal_parts()["objects"], []
    for episode in np.unique(data["episode"]):
        images = data["images"][data["episode"] == episode]
        z = method.encode(images[:1])
        latents.append(z)
        for t in range(1, len(images)):
            z = method.encode_step(images[t: t + 1], z)
            latents.append(z)
    return np.concatenate(latents)[:, columns] / method.latent_scale[columns]


def policy_frame_scores(method, envs, config, random: dict, seed: int, episodes: int) -> dict[str, float]:
    """DRM's object position on the frames of fresh episodes of the policy acting as in training,
    through a linear probe fitted on the labelled random frames ``random``: frame by frame
    (``object_position_error_policy_m``), as the episodes read it (``..._policy_held_m``), and the
    share of those frames in which every goal object shows (``object_visible_share_policy``)."""
    policy = collect_labelled_policy(envs, method, episodes, seed, config)
    columns = method.subgoal_parts()["objects"]  # the objects' z^where columns
    frame_by_frame = [method.encode(d["images"])[:, columns] / method.latent_scale[columns] for d in (random, policy)]
    features = np.concatenate([*frame_by_frame, held_object_latents(method, policy)])
    targets = np.concatenate([random["object_xy"], policy["object_xy"], policy["object_xy"]])
    block = np.repeat([0, 1, 2], [len(random["images"]), len(policy["images"]), len(policy["images"])])
    fit, frames, held = block == 0, block == 1, block == 2
    return {"object_position_error_policy_m": linear_probe_error(features, targets, fit, measure=frames),
            "object_position_error_policy_held_m": linear_probe_error(features, targets, fit, measure=held),
            "object_visible_share_policy": float((policy["object_pixels"] > 0).all(1).mean())}


def consistency_scores(method, env, seed: int, n: int, figures, reachability=None, metric: str = "rem") -> dict:
    """Fig. 5: Spearman rank correlation of latent vs physical distance over the object and robot
    sweeps, and their t-SNE embeddings (``drm_consistency.png``); Fig. 6 from the same object sweep:
    the subgoal metric's reachability from the start state (``reachability``, REM's by default;
    ``<metric>_heatmap.png``)."""
    reachability = reachability or method.rem.reachability
    z_dim, mask_dim = method.drm.robot_latent_dim, method.config.drm.z_ro_mask
    sweeps, scores = {}, {}
    robot_images, robot_xy = robot_sweep(env, seed, n)
    robot_latents = method.encode(robot_images)[:, :z_dim]
    sweeps["robot (z^ro,m)" if z_dim == mask_dim else "robot (z^ro,m + keypoint)"] = (robot_latents, robot_xy)
    if z_dim > mask_dim:  # each of the two alone, too
        sweeps["robot_mask (z^ro,m)"] = (robot_latents[:, :mask_dim], robot_xy)
        sweeps["robot_keypoint (mask centroid)"] = (robot_latents[:, mask_dim:], robot_xy)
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


def rem_scores(method, envs, config, seed: int, episodes: int) -> tuple[dict[str, float], list]:
    """REM's pair accuracy on fresh episodes it never saw: of the evaluation-mode policy (which the
    planner serves; a policy that stands still gives pairs no REM can tell apart), with the share
    of pairs REM calls reachable, and of the policy acting as in training (the pairs REM learns
    from). Also returns the evaluation-mode rollouts."""
    rollouts, rng = policy_rollouts(method, envs, seed, episodes)
    heldout = method.rem.pair_scores(np.concatenate([r.latents for r in rollouts]), rng)
    exploring, rng = policy_rollouts(method, envs, seed + episodes, episodes, explore=True,
                                     random_action_p=config.random_action_p,
                                     random_action_scheme=config.random_action_scheme,
                                     random_action_hold=config.random_action_hold)
    scores = {"rem_accuracy_heldout": heldout["accuracy"], "rem_heldout_positive_rate": heldout["positive_rate"],
              "rem_accuracy_heldout_exploring": method.rem.accuracy(np.concatenate([r.latents for r in exploring]), rng)}
    return scores, rollouts


def policy_scores(method, envs, config, seed: int, episodes: int, images: np.ndarray, figures) -> dict[str, float]:
    """On fresh episodes of the current policy: REM's pair accuracies (``rem_scores``; when the
    method has a REM), and the planner's subgoals of the first episode (``subgoals.png``, Fig. 3)."""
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


def replan_diagnostics(method, envs, config, images: np.ndarray, figures, seed: int = DIAGNOSE_SEED,
                       reachability=None, metric: str = "rem") -> dict:
    """Everything above for a trained REPlan (or an ablation that keeps DRM: ``reachability`` and
    ``metric`` name its subgoal metric), on one environment (``envs``: a 1-env vector env)."""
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
    if method.spec.n_objects:
        scores.update(policy_frame_scores(method, envs, config, data, seed + 3,
                                          min(POLICY_EPISODES, budget.diagnose_episodes)))
    scores.update(reward_composition(method.pool, method.drm.robot_latent_dim, np.random.default_rng(seed)))
    return scores


def reward_composition(latents: np.ndarray, robot_dims: int, rng: np.random.Generator, pairs: int = 4096) -> dict:
    """How much of the L1 latent distance (the reward, Eq. 12) between two seen states is the
    robot's part and how much the objects': means over random pairs of seen latents."""
    i, j = rng.integers(0, len(latents), size=(2, pairs))
    gap = np.abs(latents[i] - latents[j])
    robot, objects = gap[:, :robot_dims].sum(1).mean(), gap[:, robot_dims:].sum(1).mean()
    return {"reward_l1_robot_part": float(robot), "reward_l1_object_part": float(objects)}


def drm_decomposition(drm, images: np.ndarray, path, n: int = 4) -> None:
    """Like the paper's Fig. 4: image, reconstruction, robot mask, object mask (the cells that look
    like objects), the other cells (over robot parts the robot mask missed), background, and the
    glimpse of the object cell ``state_latent`` chose."""
    x = images_to_tensor(images[:n])
    with torch.no_grad():
        out = drm.encode(x)
        objects = drm.object_mask(x, out)
        others = (out.mask_objects - objects).clamp(0, 1)
        chosen = drm.object_cells(x, 1)[:, 0]
    columns = ["image", "reconstruction", "robot mask", "object mask", "other cells", "background", "object glimpse"]
    fig, axes = plt.subplots(n, len(columns), figsize=(1.6 * len(columns), 1.6 * n), squeeze=False)
    for i in range(n):
        panels = [
            images[i], out.recon[i].permute(1, 2, 0).clamp(0, 1).numpy(), out.mask_robot[i, 0].numpy(),
            objects[i, 0].numpy(), others[i, 0].numpy(), out.rgb_bg[i].permute(1, 2, 0).clamp(0, 1).numpy(),
            out.glimpses[i, chosen[i]].permute(1, 2, 0).clamp(0, 1).numpy(),
        ]
        for j, (ax, panel) in enumerate(zip(axes[i], panels)):
            ax.imshow(panel, cmap="gray" if panel.ndim == 2 else None, vmin=0, vmax=1 if panel.ndim == 2 else None)
            ax.set_xticks([]), ax.set_yticks([])
            if i == 0:
                ax.set_title(columns[j], fontsize=7)
    save(fig, path)
